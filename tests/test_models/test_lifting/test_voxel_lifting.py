import numpy as np
import pytest
import torch
import torch.nn.functional as F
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


def _group_norm(x, groups, weight, bias, eps):
    """GroupNorm by its definition (biased variance over each group's
    channels and positions)."""
    shape = x.shape
    grouped = x.reshape(shape[0], groups, -1)
    mean = grouped.mean(-1, keepdim=True)
    var = ((grouped - mean)**2).mean(-1, keepdim=True)
    normed = ((grouped - mean) / torch.sqrt(var + eps)).reshape(shape)
    view = (1, -1) + (1, ) * (len(shape) - 2)
    return normed * weight.view(view) + bias.view(view)


def _conv_gn(module, x, relu=True, transposed=False):
    """A ConvModule (conv, GN, optional ReLU) from its parameters."""
    weight = module.conv.weight
    if transposed:
        x = F.conv_transpose2d(
            x, weight, stride=2, padding=1, output_padding=1)
    elif x.dim() == 5:
        x = F.conv3d(x, weight, padding=1)
    else:
        x = F.conv2d(x, weight, stride=module.conv.stride, padding=1)
    x = _group_norm(x, module.gn.num_groups, module.gn.weight, module.gn.bias,
                    module.gn.eps)
    return x.clamp(min=0) if relu else x


def _randomize(module):
    torch.manual_seed(5)
    with torch.no_grad():
        for param in module.parameters():
            param.copy_(torch.randn_like(param) * 0.5)
    return module


def test_voxel_to_bev_avg_pool_hand_computed():
    """``height_reduction='avg_pool'`` (the release's ``voxel_convs`` +
    ``AvgPool3d((4, 1, 1))``): one 3x3x3 conv + GN + ReLU, then output
    channel ``c * nz / 4 + k`` is the mean of the conv's channel ``c`` over
    heights ``4 k ... 4 k + 3``; no ``down`` module; ``C' nz / 4`` BEV
    channels (the release: 32 * 20 / 4 = 160).

    Catches a strided pooling of other heights, a height-major flattening
    and a norm or activation after the pooling."""
    gn = dict(type='GN', num_groups=2)
    to_bev = VoxelToBEV(
        3,
        4,
        num_height=8,
        height_stride=4,
        norm_cfg=gn,
        height_reduction='avg_pool').double()
    _randomize(to_bev)
    assert not hasattr(to_bev, 'down') and to_bev.out_channels == 4 * 8 // 4
    names = {name for name, _ in to_bev.named_parameters()}
    assert names == {'conv.conv.weight', 'conv.gn.weight', 'conv.gn.bias'}
    voxels = torch.randn(2, 3, 8, 5, 6, dtype=torch.float64)
    with torch.no_grad():
        bev = to_bev(voxels)
        conv = _conv_gn(to_bev.conv, voxels)  # (2, 4, 8, 5, 6)
    assert bev.shape == (2, 8, 5, 6)
    for c in range(4):
        for k in range(2):
            torch.testing.assert_close(
                bev[:, c * 2 + k],
                conv[:, c, 4 * k:4 * k + 4].mean(dim=1),
                atol=1e-12,
                rtol=0)
    paper = VoxelToBEV(
        64,
        32,
        num_height=20,
        height_stride=4,
        norm_cfg=dict(type='GN', num_groups=32),
        height_reduction='avg_pool')
    assert paper.out_channels == 160
    with pytest.raises(ValueError, match='height_reduction'):
        VoxelToBEV(3, 4, num_height=8, height_reduction='max_pool')
    with pytest.raises(ValueError, match='divisible'):
        VoxelToBEV(
            3, 4, num_height=10, height_stride=4, height_reduction='avg_pool')


@pytest.mark.parametrize('layout', ['project', 'liga'])
def test_bev_hourglass_layouts_hand_computed(layout):
    """Both layouts against their definitions, from the same parameters
    (same names): ``'liga'`` is the release's ``hourglass2d`` behind its
    ``compress_conv`` (``pre = relu(GN(conv2(conv1(x0))))``, ``out =
    conv4(conv3(pre))``, ``post = relu(GN(deconv5(out)) + pre)``, output
    ``GN(deconv6(post))``); ``'project'`` adds after the activations and
    skips from the stem.

    Catches an activation before the first add or after the last deconv, a
    missing ReLU after the add and a final skip in the LIGA layout."""
    gn = dict(type='GN', num_groups=4)
    hourglass = _randomize(
        BEVHourglass(6, 8, norm_cfg=gn, layout=layout).double())
    reference = _randomize(BEVHourglass(6, 8, norm_cfg=gn).double())
    assert hourglass.state_dict().keys() == reference.state_dict().keys()
    bev = torch.randn(2, 6, 8, 12, dtype=torch.float64)
    with torch.no_grad():
        out = hourglass(bev)
        x0 = _conv_gn(hourglass.stem, bev)
        x1 = _conv_gn(hourglass.down1[1], _conv_gn(hourglass.down1[0], x0))
        x2 = _conv_gn(hourglass.down2[1], _conv_gn(hourglass.down2[0], x1))
        if layout == 'liga':
            post = (_conv_gn(hourglass.up2, x2, False, True) + x1).clamp(min=0)
            expected = _conv_gn(hourglass.up1, post, False, True)
        else:
            post = _conv_gn(hourglass.up2, x2, True, True) + x1
            expected = _conv_gn(hourglass.up1, post, True, True) + x0
    assert out.shape == (2, 8, 8, 12)
    torch.testing.assert_close(out, expected, atol=1e-12, rtol=0)
    if layout == 'liga':
        assert (out < 0).any()  # no activation at the output
    with pytest.raises(ValueError, match='layout'):
        BEVHourglass(6, 8, layout='unet')


# KITTI-like camera at 0.1 scale and a padded input of 40 x 128 pixels; a
# grid of 0.5 m voxels reaching outside the image, into its last pixel's
# band (W - 1, W] and outside the volume's depth range (3, 30)
_PAD_HW = (40, 128)
_PAD_RANGE = (3.0, 30.0)


def _padded_lifting():
    return StereoVolumeToVoxel((2.0, -8.0, -2.0, 40.0, 8.0, 2.0),
                               (0.5, 0.5, 0.5),
                               _PAD_RANGE,
                               4,
                               normalize='padded_image')


def _release_projection(lifting):
    """Each voxel's image pixel, depth and the release's masks (float64)."""
    centers = lifting.centers_cam.double().reshape(-1, 3).numpy()
    hom = np.c_[centers, np.ones(len(centers))] @ _scaled_p2(0.1).T
    depth = hom[:, 2]
    u, v = hom[:, 0] / depth, hom[:, 1] / depth
    height, width = _PAD_HW
    valid_2d = (u >= 0) & (u <= width) & (v >= 0) & (v <= height)
    z_n = 2 * (depth - _PAD_RANGE[0]) / (_PAD_RANGE[1] - _PAD_RANGE[0]) - 1
    valid = valid_2d & (z_n >= -1) & (z_n <= 1)
    return u, v, depth, valid_2d, valid


def _sample_by_hand(volume, x, y, z):
    """Trilinear sampling of ``(C, D, h, w)`` at index coordinates, zero
    outside (``F.grid_sample(padding_mode='zeros')`` by its definition)."""
    channels, num_d, height, width = volume.shape
    out = np.zeros((channels, len(x)))
    x0, y0, z0 = np.floor(x), np.floor(y), np.floor(z)
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                xi, yi, zi = x0 + dx, y0 + dy, z0 + dz
                weight = ((1 - np.abs(x - xi)) * (1 - np.abs(y - yi)) *
                          (1 - np.abs(z - zi)))
                inside = ((xi >= 0) & (xi < width) & (yi >= 0) & (yi < height)
                          & (zi >= 0) & (zi < num_d))
                xi, yi, zi = (
                    np.where(inside, a, 0).astype(int) for a in (xi, yi, zi))
                out += np.where(inside, weight, 0) * volume[:, zi, yi, xi]
    return out


def _release_lifting(volume, u, v, depth, mask):
    """The release's ``grid_sample(volume, norm_coord) * mask`` with
    ``x_n = 2 u / (W_pad - 1) - 1`` on any map: index ``u (w - 1) / (W_pad -
    1)``, ``v (h - 1) / (H_pad - 1)``, ``(d - d_min) (D - 1) / (d_max -
    d_min)``."""
    num_d, height, width = volume.shape[-3:]
    x = u * (width - 1) / (_PAD_HW[1] - 1)
    y = v * (height - 1) / (_PAD_HW[0] - 1)
    z = (depth - _PAD_RANGE[0]) * (num_d - 1) / (_PAD_RANGE[1] - _PAD_RANGE[0])
    sampled = _sample_by_hand(volume, x, y, z)
    return np.where(mask, sampled, 0)


def test_padded_image_lifting_hand_computed():
    """``normalize='padded_image'`` against the release's lifting, float64:
    the stride-4 geometry volume (read at ``u 31 / 127``, not ``u / 4``),
    the full-resolution distribution (``stride=1``), the semantic map, and
    the release's semantic voxels ``sem * valids2d * (prob * valids)``
    equal to ours ``sample_map * forward``.

    Catches the feature-pixel normalization, a mask that is not inclusive
    at ``W_pad`` (voxels in the last pixel's band read partial values), a
    missing depth mask and masks applied to the 2D map only."""
    lifting = _padded_lifting()
    nz, ny, nx = lifting.grid_shape
    u, v, depth, valid_2d, valid = _release_projection(lifting)
    width = _PAD_HW[1]
    band = valid & (u > width - 1)
    assert band.sum() > 10 and (valid_2d & ~valid).sum() > 100
    assert (~valid_2d).sum() > 100
    cam2img = torch.from_numpy(_scaled_p2(0.1))[None]
    rng = np.random.default_rng(0)
    geo = rng.normal(size=(2, 7, 10, 32))  # stride 4 of 40 x 128
    fine = rng.random((1, 28, 40, 128))  # stride 1
    sem = rng.normal(size=(3, 10, 32))
    got_geo = lifting(torch.from_numpy(geo)[None], cam2img, img_hw=_PAD_HW)[0]
    got_fine = lifting(
        torch.from_numpy(fine)[None], cam2img, stride=1, img_hw=_PAD_HW)[0]
    got_sem = lifting.sample_map(
        torch.from_numpy(sem)[None], cam2img, img_hw=_PAD_HW)[0]
    assert got_geo.shape == (2, nz, ny, nx)
    ref_geo = _release_lifting(geo, u, v, depth, valid)
    ref_fine = _release_lifting(fine, u, v, depth, valid)
    ref_sem_2d = _release_lifting(sem[:, None], u, v, 0 * depth + 3.0,
                                  valid_2d)
    for got, ref in ((got_geo, ref_geo), (got_fine, ref_fine),
                     (got_sem, np.where(valid, ref_sem_2d, 0))):
        np.testing.assert_allclose(
            got.reshape(len(ref), -1).numpy(), ref, atol=1e-12, rtol=0)
    # the band reads the partial bilinear values (nonzero), past it zeros
    assert np.abs(ref_fine[:, band]).min() > 0
    np.testing.assert_allclose(
        (got_sem * got_fine).reshape(3, -1).numpy(),
        ref_sem_2d * ref_fine,
        atol=1e-12,
        rtol=0)
    # the project's normalization reads the stride-4 map elsewhere
    feature = StereoVolumeToVoxel((2.0, -8.0, -2.0, 40.0, 8.0, 2.0),
                                  (0.5, 0.5, 0.5), _PAD_RANGE, 4)
    other = feature(torch.from_numpy(geo)[None], cam2img)[0]
    inside = valid & (u <= width - 4)
    assert np.abs(
        other.reshape(2, -1).numpy()[:, inside] -
        ref_geo[:, inside]).max() > 0.1


def test_padded_image_needs_the_padded_size_of_the_map():
    lifting = _padded_lifting()
    cam2img = torch.from_numpy(_scaled_p2(0.1))[None]
    geo = torch.zeros(1, 2, 7, 10, 32, dtype=torch.float64)
    with pytest.raises(ValueError, match='needs img_hw'):
        lifting(geo, cam2img)
    with pytest.raises(ValueError, match=r'must be \(10, 32\)'):
        lifting(geo[..., :31], cam2img, img_hw=_PAD_HW)
    with pytest.raises(ValueError, match=r'must be \(40, 128\)'):
        lifting.sample_map(geo[:, :, 0], cam2img, stride=1, img_hw=_PAD_HW)
    with pytest.raises(ValueError, match='normalize'):
        StereoVolumeToVoxel(normalize='image')


@pytest.mark.parametrize('normalize', ['feature', 'padded_image'])
def test_shared_projection_and_grid(normalize):
    """One :meth:`project` per batch serves every :meth:`grid`, and a grid
    handed to ``forward`` / ``sample_map`` gives what they compute
    themselves (float64, exactly); a grid of another voxel grid is refused.
    """
    lifting = StereoVolumeToVoxel((2.0, -8.0, -2.0, 40.0, 8.0, 2.0),
                                  (1.0, 1.0, 1.0), (2.0, 40.0), 4, normalize)
    cam2img = torch.from_numpy(_scaled_p2(0.1))[None]
    img_hw = (36, 124)
    volume = torch.randn(1, 2, 5, 9, 31, dtype=torch.float64)
    feat = torch.randn(1, 3, 9, 31, dtype=torch.float64)
    projection = lifting.project(cam2img)
    grid = lifting.grid(cam2img, (9, 31), 4, img_hw, projection)
    assert torch.equal(grid, lifting.grid(cam2img, (9, 31), 4, img_hw))
    assert torch.equal(
        lifting(volume, cam2img, img_hw=img_hw, grid=grid),
        lifting(volume, cam2img, img_hw=img_hw))
    assert torch.equal(
        lifting.sample_map(feat, cam2img, img_hw=img_hw, grid=grid),
        lifting.sample_map(feat, cam2img, img_hw=img_hw))
    with pytest.raises(ValueError, match='grid: expected'):
        lifting(volume, cam2img, img_hw=img_hw, grid=grid[:, :2])
