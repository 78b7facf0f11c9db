import numpy as np
import pytest
import torch
from mmdet3d.structures import Box3DMode, CameraInstance3DBoxes

from dfm.models.lifting import (BEV2CAM, BEVHourglass, StereoVolumeToVoxel,
                                VoxelToBEV, voxel_centers_cam,
                                voxel_grid_shape)

P2 = np.array([[721.5377, 0, 609.5593, 44.85728],
               [0, 721.5377, 172.854, 0.2163791], [0, 0, 1, 0.002745884],
               [0, 0, 0, 1]])


def _scaled_p2(scale):
    cam2img = P2.copy()
    cam2img[:2] *= scale
    return cam2img


def _coordinate_volume(depths, h, w):
    """(1, 3, D, h, w) volume whose channels are the cell's own (u_f, v_f, d):
    trilinear sampling of a linear function is exact, so a sampled voxel
    returns the plane-sweep coordinates it projects to."""
    dd, vv, uu = torch.meshgrid(
        depths.double(),
        torch.arange(h, dtype=torch.float64),
        torch.arange(w, dtype=torch.float64),
        indexing='ij')
    return torch.stack([uu, vv, dd])[None]


def test_paper_grid_shape():
    assert voxel_grid_shape((2.0, -30.4, -3.0, 59.6, 30.4, 1.0),
                            (0.2, 0.2, 0.2)) == (20, 304, 288)
    with pytest.raises(ValueError, match='multiple'):
        voxel_grid_shape((2.0, -30.4, -3.0, 59.7, 30.4, 1.0), (0.2, 0.2, 0.2))
    with pytest.raises(ValueError, match='empty'):
        voxel_grid_shape((2.0, 30.4, -3.0, 59.6, -30.4, 1.0), (0.2, 0.2, 0.2))


def test_bev_frame_is_the_box_conversion_frame():
    """A camera box converted to the BEV frame (as the 3D head will use it)
    has its centre at the voxel whose camera-frame centre it occupies."""
    bev2cam = torch.tensor(BEV2CAM, dtype=torch.float64)
    assert torch.linalg.det(bev2cam[:3, :3]) == pytest.approx(1.0)
    cam_box = CameraInstance3DBoxes(
        torch.tensor([[3.1, 1.5, 20.1, 3.9, 1.5, 1.6, 0.3]]))
    bev_box = cam_box.convert_to(Box3DMode.LIDAR,
                                 torch.linalg.inv(bev2cam).float())
    centre_bev = bev_box.gravity_center[0].double()
    np.testing.assert_allclose(
        (bev2cam[:3, :3] @ centre_bev).numpy(),
        cam_box.gravity_center[0].numpy(),
        atol=1e-5)
    centers = voxel_centers_cam((2.0, -4.0, -2.0, 22.0, 4.0, 2.0),
                                (0.2, 0.2, 0.2))
    # BEV x (forward) runs along the last index, y (left) the middle, z (up)
    # the first: cam z grows along nx, cam x decreases along ny, cam y
    # decreases along nz.
    assert centers[0, 0, 1, 2] > centers[0, 0, 0, 2]
    assert centers[0, 1, 0, 0] < centers[0, 0, 0, 0]
    assert centers[1, 0, 0, 1] < centers[0, 0, 0, 1]


@pytest.mark.parametrize('stride', [1, 4])
def test_voxels_sample_their_projection(stride):
    scale = 0.1
    img_h, img_w = 36, 124
    h, w = (img_h - 1) // stride + 1, (img_w - 1) // stride + 1
    depths = torch.linspace(2.0, 40.0, 39)
    lifting = StereoVolumeToVoxel((2.0, -8.0, -2.0, 40.0, 8.0, 2.0),
                                  (1.0, 1.0, 1.0), (2.0, 40.0), stride)
    cam2img = torch.from_numpy(_scaled_p2(scale))[None]
    volume = _coordinate_volume(depths, h, w)
    voxels = lifting(volume, cam2img)  # (1, 3, nz, ny, nx)
    assert voxels.shape == (1, 3, 4, 16, 38)

    centers = lifting.centers_cam.double().reshape(-1, 3).numpy()
    hom = np.c_[centers, np.ones(len(centers))] @ _scaled_p2(scale).T
    depth = hom[:, 2]
    u_f, v_f = hom[:, 0] / depth / stride, hom[:, 1] / depth / stride
    inside = ((u_f >= 0) & (u_f <= w - 1) & (v_f >= 0) & (v_f <= h - 1)
              & (depth >= 2.0) & (depth <= 40.0))
    assert inside.sum() > 100 and (~inside).sum() > 100
    sampled = voxels[0].reshape(3, -1).T.numpy()
    np.testing.assert_allclose(sampled[inside, 0], u_f[inside], atol=1e-3)
    np.testing.assert_allclose(sampled[inside, 1], v_f[inside], atol=1e-3)
    np.testing.assert_allclose(sampled[inside, 2], depth[inside], atol=1e-3)
    # Far outside the frustum (more than one cell away) reads zeros.
    far = ((u_f < -1) | (u_f > w) | (v_f < -1) | (v_f > h) | (depth < 1.0))
    assert np.abs(sampled[far]).max() == 0


@pytest.mark.numerics
def test_batch_invariance_and_gradients():
    lifting = StereoVolumeToVoxel((2.0, -8.0, -2.0, 34.0, 8.0, 2.0),
                                  (1.0, 1.0, 1.0), (2.0, 34.0), 4)
    cam2img = torch.from_numpy(np.stack([_scaled_p2(0.1), _scaled_p2(0.12)]))
    # a flipped-world projection (augmented cam2img = A @ P2 @ M) too
    mirror = torch.diag(torch.tensor([-1., 1., 1., 1.], dtype=torch.float64))
    flip = torch.eye(4, dtype=torch.float64)
    flip[0, 0], flip[0, 2] = -1, 123
    cam2img = torch.cat([cam2img, (flip @ cam2img[0] @ mirror)[None]])
    volume = torch.randn(3, 5, 17, 9, 31, requires_grad=True)
    batched = lifting(volume, cam2img)
    for i in range(3):
        torch.testing.assert_close(batched[i:i + 1],
                                   lifting(volume[i:i + 1], cam2img[i:i + 1]))
    batched.sum().backward()
    assert volume.grad.abs().sum() > 0
    with pytest.raises(ValueError, match='share B'):
        lifting(volume[:2], cam2img)


def test_voxel_to_bev_and_hourglass_shapes_and_gradients():
    voxels = torch.randn(2, 6, 4, 16, 20, requires_grad=True)
    to_bev = VoxelToBEV(6, 8, num_height=4, height_stride=2)
    bev = to_bev(voxels)
    assert bev.shape == (2, to_bev.out_channels, 16, 20)
    assert to_bev.out_channels == 16
    hourglass = BEVHourglass(to_bev.out_channels, 12)
    out = hourglass(bev)
    assert out.shape == (2, 12, 16, 20)
    out.mean().backward()
    assert voxels.grad.abs().sum() > 0
    with pytest.raises(ValueError, match='divisible by 4'):
        hourglass(bev[..., :18])
    with pytest.raises(ValueError, match='divisible'):
        VoxelToBEV(6, 8, num_height=5, height_stride=2)


def test_voxel_to_bev_values_hand_computed():
    """``VoxelToBEV`` with identity 3x3x3 kernels (centre tap 1 from each
    channel to itself) in eval mode: the output channel ``c * nz' + k`` is
    the input channel ``c`` at height ``2 k`` (the stride-2 height
    convolution reads its centre tap there), divided twice by BN's
    ``sqrt(1 + eps)`` (running mean 0, variance 1), for positive inputs
    (ReLU).

    Catches (verified) height merged height-major (``k * C' + c``) instead
    of channel-major, and a height downsampling without height padding
    (it reads the odd planes, and fewer of them)."""
    channels, num_height = 3, 4
    to_bev = VoxelToBEV(channels, channels, num_height=num_height).double()
    with torch.no_grad():
        for conv in (to_bev.conv.conv, to_bev.down.conv):
            conv.weight.zero_()
            for c in range(channels):
                conv.weight[c, c, 1, 1, 1] = 1
    to_bev.eval()
    nz, ny, nx = num_height, 5, 6
    c, z, y, x = torch.meshgrid(
        *(torch.arange(n, dtype=torch.float64)
          for n in (channels, nz, ny, nx)),
        indexing='ij')
    voxels = (1 + 100 * c + 10 * z + y + 0.1 * x)[None]  # all > 0
    with torch.no_grad():
        bev = to_bev(voxels)
    assert bev.shape == (1, channels * nz // 2, ny, nx)
    scale = 1 + to_bev.conv.norm.eps
    for ch in range(channels):
        for k in range(nz // 2):
            torch.testing.assert_close(
                bev[0, ch * (nz // 2) + k],
                voxels[0, ch, 2 * k] / scale,
                atol=1e-12,
                rtol=1e-12)


@pytest.mark.parametrize('stride', [1, 4])
def test_sample_map_reads_each_voxels_pixel(stride):
    """``sample_map`` of a 2D map affine in the feature pixel returns each
    voxel's projected ``(u_f, v_f)`` (bilinear is exact on affine maps), and
    a map sampled with ``forward`` at another stride (a full-resolution
    distribution, ``stride=1``) reads the same image position: the lifting
    of the semantic features with the fine distribution
    (``semantic_depth='fine_detached'``) pairs each voxel's pixel with its
    own depth bin."""
    img_h, img_w = 36, 124
    h, w = (img_h - 1) // stride + 1, (img_w - 1) // stride + 1
    lifting = StereoVolumeToVoxel((2.0, -8.0, -2.0, 40.0, 8.0, 2.0),
                                  (1.0, 1.0, 1.0), (2.0, 40.0), stride)
    cam2img = torch.from_numpy(_scaled_p2(0.1))[None]
    coords = _coordinate_volume(torch.linspace(2.0, 40.0, 5), h, w)
    uv_map = coords[:, :2, 0]  # (1, 2, h, w): (u_f, v_f)
    sampled = lifting.sample_map(uv_map, cam2img)
    assert sampled.shape == (1, 2, 4, 16, 38)
    centers = lifting.centers_cam.double().reshape(-1, 3).numpy()
    hom = np.c_[centers, np.ones(len(centers))] @ _scaled_p2(0.1).T
    u_f, v_f = hom[:, 0] / hom[:, 2] / stride, hom[:, 1] / hom[:, 2] / stride
    inside = (u_f >= 0) & (u_f <= w - 1) & (v_f >= 0) & (v_f <= h - 1)
    assert inside.sum() > 100
    flat = sampled[0].reshape(2, -1).T.numpy()
    np.testing.assert_allclose(flat[inside, 0], u_f[inside], atol=1e-9)
    np.testing.assert_allclose(flat[inside, 1], v_f[inside], atol=1e-9)
    # a full-resolution volume of 3x the depth bins, sampled at stride 1
    fine = _coordinate_volume(torch.linspace(2.0, 40.0, 13), img_h, img_w)
    at_full = lifting(fine, cam2img, stride=1)[0].reshape(3, -1).T.numpy()
    depth = hom[:, 2]
    full_inside = inside & (depth >= 2.0) & (depth <= 40.0) & (
        u_f * stride <= img_w - 1) & (
            v_f * stride <= img_h - 1)
    np.testing.assert_allclose(
        at_full[full_inside, 0], u_f[full_inside] * stride, atol=1e-9)
    np.testing.assert_allclose(
        at_full[full_inside, 2], depth[full_inside], atol=1e-9)
    with pytest.raises(ValueError, match='share B'):
        lifting.sample_map(uv_map[0], cam2img)
