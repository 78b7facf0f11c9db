import math

import numpy as np
import pytest
import torch

from dfm.geometry import (INVALID_GRID_VALUE, check_cam2img, check_rigid,
                          grid_to_pixels, pixel_transform, pixels_to_grid,
                          project_points, reprojection, sweep_grid,
                          sweep_grid_planar, unproject_pixels, warp_grid)

# KITTI P2 of training sample 000008 (calib in the shared sample's infos):
# a baseline term in the 4th column, cx != W / 2
P2 = torch.tensor([[7.215377e+02, 0.0, 6.095593e+02, 4.485728e+01],
                   [0.0, 7.215377e+02, 1.728540e+02, 2.163791e-01],
                   [0.0, 0.0, 1.0, 2.745884e-03], [0.0, 0.0, 0.0, 1.0]],
                  dtype=torch.float64)
PINHOLE = torch.tensor([[700.0, 0.0, 620.0, 0.0], [0.0, 690.0, 180.0, 0.0],
                        [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
                       dtype=torch.float64)
EYE = torch.eye(4, dtype=torch.float64)


def _pose(yaw_deg=0.0, t=(0.0, 0.0, 0.0), pitch_deg=0.0):
    cy, sy = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    cp, sp = math.cos(math.radians(pitch_deg)), math.sin(
        math.radians(pitch_deg))
    yaw = torch.tensor([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]],
                       dtype=torch.float64)
    pitch = torch.tensor([[1, 0, 0], [0, cp, -sp], [0, sp, cp]],
                         dtype=torch.float64)
    mat = torch.eye(4, dtype=torch.float64)
    mat[:3, :3] = yaw @ pitch
    mat[:3, 3] = torch.tensor(t, dtype=torch.float64)
    return mat


def _pixels(grid, hw):
    return grid_to_pixels(grid.double(), hw)


def test_grid_conversion_round_trip_and_corners():
    hw = (5, 9)
    uv = torch.tensor([[0.0, 0.0], [8.0, 4.0], [3.25, 1.5]])
    grid = pixels_to_grid(uv, hw)
    torch.testing.assert_close(grid[0], torch.tensor([-1.0, -1.0]))
    torch.testing.assert_close(grid[1], torch.tensor([1.0, 1.0]))
    torch.testing.assert_close(grid_to_pixels(grid, hw), uv)


@pytest.mark.parametrize('cam2img', [P2, PINHOLE])
@pytest.mark.parametrize('stride', [1, 4])
def test_identity_pose_maps_every_pixel_to_itself(cam2img, stride):
    mat = pixel_transform(cam2img, cam2img, EYE, stride)
    assert mat.dtype == torch.float64
    torch.testing.assert_close(mat, EYE, atol=1e-12, rtol=0)
    hw = (6, 11)
    depths = torch.tensor([0.5, 2.0, 30.0, 59.6])
    grid, valid = sweep_grid(mat, depths, hw, hw)
    assert grid.shape == (4, 6, 11, 2) and grid.dtype == torch.float32
    assert valid.all()  # the borders included
    vs, us = torch.meshgrid(torch.arange(6.), torch.arange(11.), indexing='ij')
    expected = torch.stack([us, vs], -1).double().expand(4, 6, 11, 2)
    torch.testing.assert_close(_pixels(grid, hw), expected, atol=1e-5, rtol=0)


@pytest.mark.parametrize('cam2img', [P2, PINHOLE])
@pytest.mark.parametrize('stride', [1, 4])
def test_lateral_translation_gives_disparity_f_b_over_d(cam2img, stride):
    baseline = 0.54
    # the preceding camera sits `baseline` to the right of the current one
    cur2prev = _pose(t=(-baseline, 0.0, 0.0))
    mat = pixel_transform(cam2img, cam2img, cur2prev, stride)
    hw = (8, 40)
    depths = torch.tensor([2.0, 5.0, 20.0, 59.6], dtype=torch.float64)
    grid, valid = sweep_grid(mat, depths, hw, hw)
    assert grid.dtype == torch.float64
    uv = _pixels(grid, hw)
    vs, us = torch.meshgrid(
        torch.arange(8.).double(), torch.arange(40.).double(), indexing='ij')
    disparity = cam2img[0, 0] * baseline / depths / stride  # feature pixels
    u_prev = us - disparity[:, None, None]
    inside = u_prev >= 0
    assert torch.equal(valid, inside.expand_as(valid))
    torch.testing.assert_close(
        uv[..., 0][inside], u_prev[inside], atol=1e-9, rtol=0)
    torch.testing.assert_close(
        uv[..., 1][valid], vs.expand(4, 8, 40)[valid], atol=1e-9, rtol=0)
    assert (grid[~valid] == INVALID_GRID_VALUE).all()


def test_pure_rotation_is_independent_of_depth_and_a_homography():
    rotation = _pose(yaw_deg=3.0, pitch_deg=-1.5)
    mat = pixel_transform(PINHOLE, PINHOLE, rotation, stride=4)
    hw = (10, 20)
    depths = torch.tensor([1.0, 4.0, 60.0], dtype=torch.float64)
    grid, valid = sweep_grid(mat, depths, hw, (12, 24))
    torch.testing.assert_close(grid[0], grid[1], atol=1e-12, rtol=0)
    torch.testing.assert_close(grid[0], grid[2], atol=1e-12, rtol=0)
    assert torch.equal(valid[0], valid[2])
    # against the homography K R K^-1 on image pixels
    k33 = PINHOLE[:3, :3]
    homography = k33 @ rotation[:3, :3] @ torch.linalg.inv(k33)
    vs, us = torch.meshgrid(
        torch.arange(10.).double(), torch.arange(20.).double(), indexing='ij')
    pix = torch.stack([us * 4, vs * 4, torch.ones_like(us)], -1)
    hom = pix @ homography.T
    expected = hom[..., :2] / hom[..., 2:] / 4
    uv = _pixels(grid[1], (12, 24))
    torch.testing.assert_close(
        uv[valid[1]], expected[valid[1]], atol=1e-9, rtol=0)
    assert valid[1].any() and not valid[1].all()


def test_round_trip_pixel_to_3d_to_pixel_with_p2():
    gen = torch.Generator().manual_seed(0)
    uv = torch.rand(2, 50, 2, generator=gen, dtype=torch.float64) * 1000
    depth = 1 + torch.rand(2, 50, generator=gen, dtype=torch.float64) * 70
    cam2img = torch.stack([P2, PINHOLE])
    points = unproject_pixels(uv, depth, cam2img)
    assert points.shape == (2, 50, 3)
    uv_back, depth_back = project_points(points, cam2img)
    torch.testing.assert_close(uv_back, uv, atol=1e-9, rtol=0)
    torch.testing.assert_close(depth_back, depth, atol=1e-9, rtol=0)
    # depth is the third coordinate of cam2img @ X: X_z differs by P2[2, 3]
    torch.testing.assert_close(points[0, :, 2], depth[0] - P2[2, 3])
    # float32 points in, float32 out
    uv32, d32 = project_points(points.float(), cam2img)
    assert uv32.dtype == d32.dtype == torch.float32


def test_project_points_behind_and_on_camera_plane_are_finite():
    points = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 2.0, -5.0]]])
    uv, depth = project_points(points, PINHOLE)
    assert torch.isfinite(uv).all()
    assert depth[0, 0] == 0 and depth[0, 1] < 0


def test_sweep_grid_agrees_with_explicit_reprojection():
    """Unproject with the current P2, move, project with a different
    (cropped and rescaled) preceding P2, at stride 4."""
    cur2prev = _pose(yaw_deg=-2.0, t=(0.2, 0.05, -0.9))
    aug = torch.diag(torch.tensor([1.02, 1.02, 1.0, 1.0], dtype=torch.float64))
    aug[:2, 3] = torch.tensor([-10.0, -40.0])
    cam2img_prev = aug @ P2
    stride, hw = 4, (20, 60)
    mat = pixel_transform(P2, cam2img_prev, cur2prev, stride)
    depths = torch.tensor([3.0, 12.5], dtype=torch.float64)
    grid, valid = sweep_grid(mat, depths, hw, hw)
    vs, us = torch.meshgrid(
        torch.arange(20.).double(), torch.arange(60.).double(), indexing='ij')
    uv_img = torch.stack([us, vs], -1).reshape(1, -1, 2) * stride
    dep = depths[:, None].expand(2, uv_img.shape[1])
    points = unproject_pixels(uv_img.expand(2, -1, -1), dep, P2)
    uv_prev, d_prev = project_points(points, cam2img_prev @ cur2prev)
    expected = (uv_prev / stride).reshape(2, 20, 60, 2)
    inside = ((expected >= 0) &
              (expected <= torch.tensor([59.0, 19.0]))).all(-1) & (
                  d_prev.reshape(2, 20, 60) > 0)
    assert torch.equal(valid, inside) and valid.any() and not valid.all()
    torch.testing.assert_close(
        _pixels(grid, hw)[valid], expected[valid], atol=1e-9, rtol=0)


def test_canonical_space_identity_for_flip_and_crop():
    """cam2img' = A K M, cur2prev' = M T M (conventions.md) give
    A_prev @ cur2prev_img @ inv(A_cur)."""
    width = 1242
    flip = torch.diag(torch.tensor([-1.0, 1, 1, 1], dtype=torch.float64))
    a_flip = torch.eye(4, dtype=torch.float64)
    a_flip[0, 0], a_flip[0, 2] = -1.0, width - 1.0  # u' = W - 1 - u
    a_cur = a_flip.clone()
    a_cur[1, 2] = -55.0  # plus a crop of 55 rows (acts on (u d, v d, d, 1))
    a_prev = a_flip @ torch.diag(
        torch.tensor([0.97, 0.97, 1, 1], dtype=torch.float64))
    cur2prev = _pose(yaw_deg=7.3, t=(0.21, 0.06, 0.96))
    augmented = pixel_transform(a_cur @ P2 @ flip, a_prev @ P2 @ flip,
                                flip @ cur2prev @ flip)
    original = pixel_transform(P2, P2, cur2prev)
    torch.testing.assert_close(
        augmented,
        a_prev @ original @ torch.linalg.inv(a_cur),
        atol=1e-9,
        rtol=1e-12)


def test_batched_transform_matches_per_element():
    cam2img_cur = torch.stack([P2, PINHOLE])[:, None]  # (B, 1, 4, 4)
    cam2img_prev = torch.stack(
        [torch.stack([P2, PINHOLE]),
         torch.stack([PINHOLE, P2])])  # (B, N, 4, 4)
    poses = torch.stack([
        torch.stack([_pose(1, (0, 0, -1)),
                     _pose(-2, (0.1, 0, -2))]),
        torch.stack([EYE, _pose(5, (0.3, 0.1, 0.5))])
    ])
    mats = pixel_transform(cam2img_cur, cam2img_prev, poses, stride=4)
    assert mats.shape == (2, 2, 4, 4)
    depths = torch.tensor([2.0, 7.0, 40.0])
    grid, valid = sweep_grid(mats, depths, (5, 16), (5, 16))
    assert grid.shape == (2, 2, 3, 5, 16, 2) and valid.shape == (2, 2, 3, 5,
                                                                 16)
    for b in range(2):
        for n in range(2):
            single = pixel_transform(
                cam2img_cur[b, 0], cam2img_prev[b, n], poses[b, n], stride=4)
            torch.testing.assert_close(mats[b, n], single, atol=1e-12, rtol=0)
            g, v = sweep_grid(single, depths, (5, 16), (5, 16))
            torch.testing.assert_close(grid[b, n], g, atol=1e-6, rtol=0)
            assert torch.equal(valid[b, n], v)


def test_per_leading_depths_and_valid_uv_max():
    mat = torch.eye(4, dtype=torch.float64).expand(2, 4, 4)
    depths = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    bound = torch.tensor([[3.0, 1.0], [5.5, 3.0]])  # (u_max, v_max)
    grid, valid = sweep_grid(mat, depths, (4, 8), (4, 8), valid_uv_max=bound)
    us = torch.arange(8.)[None, :].expand(4, 8)
    vs = torch.arange(4.)[:, None].expand(4, 8)
    assert torch.equal(valid[0, 1], (us <= 3) & (vs <= 1))
    assert torch.equal(valid[1, 0], (us <= 5.5) & (vs <= 3))
    assert (grid[~valid] == INVALID_GRID_VALUE).all()


def test_points_behind_the_camera_are_invalid_and_finite():
    half_turn = _pose(yaw_deg=180.0)
    mat = pixel_transform(PINHOLE, PINHOLE, half_turn)
    grid, valid = sweep_grid(mat, torch.tensor([1.0, 10.0]), (6, 8), (6, 8))
    assert not valid.any()
    assert (grid == INVALID_GRID_VALUE).all()
    # points landing exactly on the preceding camera plane (depth 0)
    small = PINHOLE.clone()
    small[:2, 2] = torch.tensor([3.5, 2.5])  # principal point in the image
    to_plane = _pose(t=(0.0, 0.0, -5.0))
    mat = pixel_transform(small, small, to_plane)
    grid, valid = sweep_grid(mat, torch.tensor([5.0, 5.0 + 1e-9, 7.0]), (6, 8),
                             (6, 8))
    assert torch.isfinite(grid).all()
    assert not valid[:2].any() and valid[2].any()


def test_invalid_samples_read_exact_zeros():
    feats = torch.rand(1, 3, 2, 2) + 1
    grid = torch.full((1, 1, 1, 2), INVALID_GRID_VALUE)
    out = torch.nn.functional.grid_sample(feats, grid, align_corners=True)
    assert (out == 0).all()


def test_float32_grid_matches_float64_at_kitti_shape():
    cur2prev = _pose(yaw_deg=1.0, t=(0.05, 0.01, -1.2))
    mat = pixel_transform(P2, P2, cur2prev, stride=4)
    hw = (80, 312)
    depths = torch.linspace(2.0, 59.6, 6, dtype=torch.float64)
    grid64, valid64 = sweep_grid(mat, depths, hw, hw)
    grid32, valid32 = sweep_grid(mat, depths.float(), hw, hw)
    both = valid64 & valid32
    assert (valid64 != valid32).float().mean() < 1e-4
    diff = (_pixels(grid32, hw) - _pixels(grid64, hw))[both].abs().max()
    assert diff < 1e-4  # feature pixels


def test_warp_grid_matches_sweep_slice():
    cur2prev = _pose(yaw_deg=-1.0, t=(0.3, 0.0, -0.8))
    mat = pixel_transform(P2, P2, cur2prev, stride=4)
    depths = torch.tensor([4.0, 9.0])
    grid, valid = sweep_grid(mat, depths, (6, 20), (6, 20))
    depth_map = torch.full((6, 20), 9.0)
    depth_map[0, 0] = -1.0  # a non-positive depth is an invalid sample
    dense, dense_valid = warp_grid(mat, depth_map, (6, 20))
    expected_valid = valid[1].clone()
    expected_valid[0, 0] = False
    assert torch.equal(dense_valid, expected_valid)
    torch.testing.assert_close(dense[expected_valid], grid[1][expected_valid])
    assert (dense[0, 0] == INVALID_GRID_VALUE).all()


def test_gradcheck_pose_and_depth():
    """Float64 gradients of the sampling grid w.r.t. the pose (through
    pixel_transform) and the depths: the pose-free path needs both."""
    k_cur = PINHOLE.clone()
    k_prev = P2.clone()
    axis_angle = torch.tensor([0.01, -0.02, 0.015],
                              dtype=torch.float64,
                              requires_grad=True)
    trans = torch.tensor([0.1, -0.05, -0.7],
                         dtype=torch.float64,
                         requires_grad=True)
    depth = (torch.rand(3, 4, dtype=torch.float64) * 5 + 3).requires_grad_()

    def pose(rotvec, t):
        angle = rotvec.norm()
        axis = rotvec / angle
        skew = torch.zeros(3, 3, dtype=torch.float64)
        skew = skew.index_put(
            (torch.tensor([0, 0, 1, 1, 2, 2]), torch.tensor([1, 2, 0, 2, 0, 1
                                                             ])),
            torch.stack(
                [-axis[2], axis[1], axis[2], -axis[0], -axis[1], axis[0]]))
        rot = (
            torch.eye(3, dtype=torch.float64) + angle.sin() * skew +
            (1 - angle.cos()) * skew @ skew)
        top = torch.cat([rot, t[:, None]], 1)
        return torch.cat([top, EYE[3:]], 0)

    def func(rotvec, t, dep):
        mat = pixel_transform(k_cur, k_prev, pose(rotvec, t), stride=4)
        grid, _ = warp_grid(mat, dep, (3, 4))
        return grid

    assert torch.autograd.gradcheck(func, (axis_angle, trans, depth))
    mat = pixel_transform(k_cur, k_prev, pose(axis_angle, trans), stride=4)
    assert torch.autograd.gradcheck(
        lambda d: sweep_grid(mat.detach(), d, (3, 4), (3, 4))[0],
        (torch.tensor([3.0, 6.0], dtype=torch.float64, requires_grad=True), ))


def test_check_cam2img_accepts_kitti_and_numpy_free():
    check_cam2img(P2)
    check_cam2img(torch.stack([P2, PINHOLE]))


def _zero_focal():
    mat = P2.clone()
    mat[1, 1] = 0
    return mat


def _singular():
    mat = P2.clone()
    mat[2, 2] = 0
    return mat


def _bad_last_row():
    mat = P2.clone()
    mat[3, 2] = 1
    return mat


@pytest.mark.parametrize('cam2img, message', [
    (_zero_focal(), 'zero focal length'),
    (_singular(), 'not invertible'),
    (_bad_last_row(), 'last row'),
    (torch.full((4, 4), float('nan'), dtype=torch.float64), 'non-finite'),
    (torch.eye(3, dtype=torch.float64), r'\(\.\.\., 4, 4\)'),
    (np.eye(4), 'torch.Tensor'),
])
def test_bad_cam2img_raises(cam2img, message):
    with pytest.raises(ValueError, match=message):
        check_cam2img(cam2img)


@pytest.mark.parametrize('cam2img, message', [
    (torch.eye(3, dtype=torch.float64), r'\(\.\.\., 4, 4\)'),
    (np.eye(4), 'torch.Tensor'),
])
def test_pixel_transform_checks_shapes(cam2img, message):
    with pytest.raises(ValueError, match=message):
        pixel_transform(cam2img, P2, EYE)
    with pytest.raises(ValueError, match=message):
        pixel_transform(P2, cam2img, EYE)
    with pytest.raises(ValueError, match=message):
        pixel_transform(P2, P2, cam2img)


def test_bad_pose_and_arguments_raise():
    scaled = EYE.clone()
    scaled[0, 0] = 1.1
    with pytest.raises(ValueError, match='cur2prev.*orthonormal'):
        check_rigid(scaled, 'cur2prev')
    non_finite = EYE.clone()
    non_finite[0, 3] = float('inf')
    with pytest.raises(ValueError, match='cur2prev: contains non-finite'):
        check_rigid(non_finite, 'cur2prev')
    # values are validated once at the edge, not on every call
    assert pixel_transform(P2, P2, scaled).shape == (4, 4)
    with pytest.raises(ValueError, match='same number of dimensions'):
        pixel_transform(
            P2.expand(2, 4, 4), P2.expand(2, 2, 4, 4), EYE.expand(2, 2, 4, 4))
    with pytest.raises(ValueError, match='do not broadcast'):
        pixel_transform(
            P2.expand(2, 4, 4), P2.expand(3, 4, 4), EYE.expand(3, 4, 4))
    with pytest.raises(ValueError, match='stride'):
        pixel_transform(P2, P2, EYE, stride=0)
    mat = pixel_transform(P2, P2, EYE)
    for depths in (torch.tensor([0.0, 1.0]), torch.tensor([-2.0])):
        with pytest.raises(ValueError, match='must be > 0'):
            sweep_grid(mat, depths, (4, 4), (4, 4))
    with pytest.raises(ValueError, match='non-finite'):
        sweep_grid(mat, torch.tensor([float('nan')]), (4, 4), (4, 4))
    with pytest.raises(ValueError, match='src_hw'):
        sweep_grid(mat, torch.tensor([1.0]), (4, 4), (1, 4))
    with pytest.raises(ValueError, match='depths: expected shape'):
        sweep_grid(mat, torch.ones(2, 3), (4, 4), (4, 4))
    with pytest.raises(ValueError, match='depth: expected shape'):
        warp_grid(mat, torch.ones(2, 4, 4), (4, 4))
    with pytest.raises(ValueError, match='points'):
        project_points(torch.ones(5, 2), P2)
    with pytest.raises(ValueError, match='depth: expected shape'):
        unproject_pixels(torch.ones(5, 2), torch.ones(4), P2)


def test_planar_grid_is_the_sweep_grid_and_feeds_grid_sample():
    cur2prev = _pose(yaw_deg=2.0, t=(0.3, -0.05, -1.5))
    mats = torch.stack([
        pixel_transform(P2, P2, cur2prev, stride=4),
        pixel_transform(PINHOLE, P2, EYE, stride=4)
    ])
    depths = torch.tensor([2.0, 9.5, 40.0])
    hw = (7, 30)
    planar, planar_valid = sweep_grid_planar(mats, depths, hw, hw)
    grid, valid = sweep_grid(mats, depths, hw, hw)
    assert planar.shape == (2, 2, 3, 7, 30) and planar.is_contiguous()
    assert grid.is_contiguous()
    assert torch.equal(planar.movedim(-4, -1), grid)
    assert torch.equal(planar_valid, valid)
    assert valid.any() and not valid.all()
    feats = torch.randn(2, 5, 7, 30)
    view = planar.flatten(-3, -2).movedim(-3, -1)  # (2, D * h, w, 2)
    sampled = torch.nn.functional.grid_sample(feats, view, align_corners=True)
    expected = torch.nn.functional.grid_sample(
        feats, grid.flatten(1, 2), align_corners=True)
    assert torch.equal(sampled, expected)
    # invalid samples read exact zeros through the view as well
    invalid = ~valid.flatten(1, 2)[:, None].expand_as(sampled)
    assert (sampled[invalid] == 0).all()


@pytest.mark.parametrize('pose, depths', [
    (_pose(yaw_deg=-3.0, t=(0.4, 0.1, -1.0)), [2.0, 7.0, 59.6]),
    (_pose(yaw_deg=180.0), [1.0, 10.0]),
    (_pose(t=(0.3, 0.0, -6.0)), [2.0, 5.0, 6.0, 6.5, 30.0]),
    (_pose(yaw_deg=70.0, t=(1.0, 0.0, 2.0)), [0.5, 3.0, 20.0]),
])
def test_autograd_path_matches_in_place_path(pose, depths):
    """With autograd the grid is built out of place (finite everywhere);
    without, in place with the behind-camera test folded into the division
    (and skipped when provably passed). Both give the same grid and
    validity, also where points fall behind the preceding camera."""
    # principal point in the middle of the 9x40 stride-4 grid: points
    # behind the camera would otherwise be mirrored into the image
    cam2img = P2.clone()
    cam2img[:2, 2] = torch.tensor([78.0, 16.0], dtype=torch.float64)
    mat = pixel_transform(cam2img, cam2img, pose, stride=4)
    hw = (9, 40)
    bound = torch.tensor([31.5, 8.0])
    for valid_uv_max in (None, bound):
        depth = torch.tensor(depths, dtype=torch.float64)
        grid, valid = sweep_grid(mat, depth, hw, hw, valid_uv_max=valid_uv_max)
        diff_depth = depth.clone().requires_grad_()
        diff_grid, diff_valid = sweep_grid(
            mat, diff_depth, hw, hw, valid_uv_max=valid_uv_max)
        assert diff_grid.requires_grad
        assert torch.equal(valid, diff_valid)
        assert torch.equal(grid, diff_grid.detach())
        diff_grid.sum().backward()
        assert torch.isfinite(diff_depth.grad).all()
        # the validity against the explicit float64 reprojection
        vs, us = torch.meshgrid(
            torch.arange(9.).double(),
            torch.arange(40.).double(),
            indexing='ij')
        uv_img = torch.stack([us, vs], -1).reshape(1, -1, 2) * 4
        dep = depth[:, None].expand(len(depth), uv_img.shape[1])
        points = unproject_pixels(
            uv_img.expand(len(depth), -1, -1), dep, cam2img)
        uv_prev, d_prev = project_points(points, cam2img @ pose)
        expected = (uv_prev / 4).reshape(len(depth), 9, 40, 2)
        upper = torch.tensor([39.0, 8.0]) if valid_uv_max is None else bound
        inside = ((expected >= 0) & (expected <= upper.double())).all(-1) & (
            d_prev.reshape(len(depth), 9, 40) > 1e-6)
        assert torch.equal(valid, inside)
        assert (grid[~valid] == INVALID_GRID_VALUE).all()
        dense, dense_valid = warp_grid(
            mat,
            depth[-1].expand(9, 40).clone().requires_grad_(),
            hw,
            valid_uv_max=valid_uv_max)
        assert torch.equal(dense_valid, valid[-1])
        torch.testing.assert_close(
            dense.detach(), grid[-1], atol=1e-12, rtol=0)


def test_in_front_shortcut_is_conservative():
    """The behind-camera test is skipped only when the 8 corners of the
    (u, v, depth) box prove every projected depth > eps; checked against
    every pixel and depth in float64 for random poses."""
    gen = torch.Generator().manual_seed(0)
    hw = (10, 39)
    depths = torch.linspace(2.0, 59.6, 24)
    decisions = []
    for _ in range(60):
        yaw = float(torch.rand((), generator=gen)) * 200 - 100
        t = tuple((torch.rand(3, generator=gen) * 8 - 4).tolist())
        mat = pixel_transform(P2, P2, _pose(yaw_deg=yaw, t=t), stride=4)
        rows, cols, offsets = reprojection._ray_terms(mat, hw, hw)
        z = offsets[2] + depths.double()[:, None, None] * (rows[2] + cols[2])
        shortcut = reprojection._all_in_front(rows, cols, offsets, depths,
                                              1e-6)
        if shortcut:
            assert (z > 1e-6).all()
        decisions.append(shortcut)
    assert any(decisions) and not all(decisions)
