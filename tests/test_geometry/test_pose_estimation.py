import cv2
import numpy as np
import pytest
import torch

from dfm.geometry import (PoseEstimationError, estimate_cur2prev_pnp,
                          lidar_depth_map, rigid_inverse, rotation_angle_deg,
                          unproject_pixels)

HEIGHT, WIDTH = 240, 360
# A KITTI-like projection with a baseline term (P2[:3, 3]) to check that
# the camera-centre offset is handled.
CAM2IMG = np.array([[300., 0., 180., 15.], [0., 300., 120., 0.1],
                    [0., 0., 1., 0.002], [0., 0., 0., 1.]])


def _texture(seed: int) -> np.ndarray:
    """Multi-scale smoothed noise, rich in SIFT keypoints."""
    rng = np.random.default_rng(seed)
    tex = np.zeros((HEIGHT, WIDTH))
    for scale in (2, 4, 8, 16):
        noise = rng.standard_normal((HEIGHT // scale + 2, WIDTH // scale + 2))
        tex += cv2.resize(
            noise,
            (WIDTH, HEIGHT), interpolation=cv2.INTER_CUBIC) * np.sqrt(scale)
    return np.clip(128 + tex / tex.std() * 40, 0, 255).astype(np.uint8)


def _pose(yaw_deg: float, pitch_deg: float, t) -> np.ndarray:
    yaw, pitch = np.radians(yaw_deg), np.radians(pitch_deg)
    rot_y = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0],
                      [-np.sin(yaw), 0, np.cos(yaw)]])
    rot_x = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)],
                      [0, np.sin(pitch), np.cos(pitch)]])
    pose = np.eye(4)
    pose[:3, :3] = rot_y @ rot_x
    pose[:3, 3] = t
    return pose


def _render_pair(cur2prev, cam2img_prev, seed=0, lidar_fraction=0.15):
    """A current texture, the preceding view of it rendered exactly through
    a known smooth surface, and a sparse, LiDAR-like current depth map.

    The surface is a depth function of the *preceding* pixels (a slanted
    plane with a bump), so every preceding pixel is rendered by sampling the
    current image where its 3D point projects. A random subset of the
    surface points rasterized into the current frame is the depth map.
    """
    img_cur = _texture(seed)
    rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    depth_prev = (8 + 0.01 * cols + 0.02 * rows +
                  1.5 * np.sin(cols / 40) * np.cos(rows / 30))
    uv = torch.from_numpy(np.stack([cols, rows], -1).reshape(-1, 2))
    points_prev = unproject_pixels(uv, torch.from_numpy(depth_prev.ravel()),
                                   torch.from_numpy(cam2img_prev)).numpy()
    prev2cur = rigid_inverse(cur2prev)
    points_cur = points_prev @ prev2cur[:3, :3].T + prev2cur[:3, 3]
    hom = points_cur @ CAM2IMG[:3, :3].T + CAM2IMG[:3, 3]
    map_u = (hom[:, 0] / hom[:, 2]).reshape(HEIGHT, WIDTH).astype(np.float32)
    map_v = (hom[:, 1] / hom[:, 2]).reshape(HEIGHT, WIDTH).astype(np.float32)
    img_prev = cv2.remap(
        img_cur, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    rng = np.random.default_rng(seed + 1)
    lidar = points_cur[rng.random(len(points_cur)) < lidar_fraction]
    depth_map = lidar_depth_map(lidar, CAM2IMG, (HEIGHT, WIDTH))
    return img_cur, img_prev, depth_map


@pytest.mark.parametrize('same_camera', [True, False])
def test_recovers_known_pose(same_camera):
    cur2prev = _pose(3.0, -1.0, [0.3, -0.05, 0.8])
    cam2img_prev = CAM2IMG.copy()
    if not same_camera:
        cam2img_prev[:3] = [[280., 0., 170., 14.], [0., 285., 125., 0.],
                            [0., 0., 1., 0.]]
    img_cur, img_prev, depth_map = _render_pair(cur2prev, cam2img_prev)
    assert 0.05 < (depth_map > 0).mean() < 0.3  # sparse, like LiDAR

    est, info = estimate_cur2prev_pnp(img_cur, img_prev, depth_map, CAM2IMG,
                                      None if same_camera else cam2img_prev)

    assert est.dtype == np.float64 and est.shape == (4, 4)
    err = rigid_inverse(cur2prev) @ est
    # Measured: ~0.01 deg, ~2 mm. Ignoring the camera-centre offset
    # (CAM2IMG[0, 3] / fx = 5 cm) or the preceding intrinsics would fail.
    assert rotation_angle_deg(err) < 0.05
    assert np.abs(est[:3, 3] - cur2prev[:3, 3]).max() < 0.01
    assert info['num_inliers'] > 200
    assert info['reproj_rmse_px'] < 0.5
    num = info['num_depth_matches']
    assert info['uv_cur'].shape == info['uv_prev'].shape == (num, 2)
    assert info['points_cur'].shape == (num, 3)
    assert info['inliers'].dtype == bool and info['inliers'].sum() == (
        info['num_inliers'])


def test_color_input_and_determinism():
    cur2prev = _pose(-2.0, 0.5, [-0.2, 0.0, 1.0])
    img_cur, img_prev, depth_map = _render_pair(cur2prev, CAM2IMG, seed=3)
    est_gray, _ = estimate_cur2prev_pnp(img_cur, img_prev, depth_map,
                                        torch.from_numpy(CAM2IMG))
    color = np.repeat(img_cur[..., None], 3, axis=2)
    color_prev = np.repeat(img_prev[..., None], 3, axis=2)
    est_color, _ = estimate_cur2prev_pnp(color, color_prev, depth_map, CAM2IMG)
    np.testing.assert_array_equal(est_gray, est_color)
    assert rotation_angle_deg(rigid_inverse(cur2prev) @ est_gray) < 0.05


def test_too_few_matches():
    cur2prev = _pose(3.0, 0.0, [0.1, 0.0, 0.5])
    img_cur, img_prev, depth_map = _render_pair(cur2prev, CAM2IMG)
    flat = np.full_like(img_cur, 128)
    with pytest.raises(PoseEstimationError, match='LiDAR-backed matches'):
        estimate_cur2prev_pnp(flat, img_prev, depth_map, CAM2IMG)
    with pytest.raises(PoseEstimationError, match='min_inliers'):
        estimate_cur2prev_pnp(img_cur, img_prev, np.zeros_like(depth_map),
                              CAM2IMG)
    # Unrelated images: a handful of chance matches at most.
    with pytest.raises(PoseEstimationError, match='min_inliers'):
        estimate_cur2prev_pnp(img_cur, _texture(seed=7), depth_map, CAM2IMG)
    # It is a ValueError, so callers catching bad input catch it too.
    assert issubclass(PoseEstimationError, ValueError)


def test_bad_input():
    cur2prev = _pose(3.0, 0.0, [0.1, 0.0, 0.5])
    img_cur, img_prev, depth_map = _render_pair(cur2prev, CAM2IMG)
    with pytest.raises(ValueError, match='depth_map_cur.*current image size'):
        estimate_cur2prev_pnp(img_cur, img_prev, depth_map[:, :-1], CAM2IMG)
    with pytest.raises(ValueError, match='img_cur.*uint8'):
        estimate_cur2prev_pnp(
            img_cur.astype(np.float32), img_prev, depth_map, CAM2IMG)
    with pytest.raises(ValueError, match='img_prev.*\\(H, W\\)'):
        estimate_cur2prev_pnp(img_cur, img_prev[None], depth_map, CAM2IMG)
    nan_depth = depth_map.copy()
    nan_depth[0, 0] = np.nan
    with pytest.raises(ValueError, match='depth_map_cur.*non-finite'):
        estimate_cur2prev_pnp(img_cur, img_prev, nan_depth, CAM2IMG)
    skewed = CAM2IMG.copy()
    skewed[0, 1] = 2.0
    with pytest.raises(ValueError, match='cam2img_prev.*pinhole'):
        estimate_cur2prev_pnp(img_cur, img_prev, depth_map, CAM2IMG, skewed)
    no_focal = CAM2IMG.copy()
    no_focal[1, 1] = 0.0
    with pytest.raises(ValueError, match='cam2img.*focal'):
        estimate_cur2prev_pnp(img_cur, img_prev, depth_map, no_focal)
    with pytest.raises(ValueError, match='cam2img.*shape'):
        estimate_cur2prev_pnp(img_cur, img_prev, depth_map, CAM2IMG[:3])


def test_lidar_depth_map_z_buffer_and_stride():
    cam2img = np.array([[100., 0., 20., 0.], [0., 100., 10., 0.],
                        [0., 0., 1., 0.], [0., 0., 0., 1.]])
    # Two points on the ray through pixel (30, 15), the far one listed
    # first; one behind the camera; one outside the image.
    ray = np.array([0.1, 0.05, 1.0])
    points = np.stack([10 * ray, 4 * ray, -3 * ray, [5., 0., 1.]])
    points = np.concatenate([points, np.ones((4, 1))], axis=1)  # reflectance
    depth = lidar_depth_map(points, cam2img, (20, 40))
    assert depth.shape == (20, 40) and depth.dtype == np.float32
    assert depth[15, 30] == pytest.approx(4.0)
    assert np.count_nonzero(depth) == 1

    # Stride 4: grid 5x10, the cell of image coordinate (30, 15) is
    # (round(30 / 4), round(15 / 4)) = (8, 4).
    coarse = lidar_depth_map(points, cam2img, (20, 40), stride=4)
    assert coarse.shape == (5, 10)
    assert coarse[4, 8] == pytest.approx(4.0)
    assert np.count_nonzero(coarse) == 1
    assert lidar_depth_map(
        points, cam2img, (19, 37), stride=4).shape == (5, 10)

    with pytest.raises(ValueError, match='points'):
        lidar_depth_map(points[:, :2], cam2img, (20, 40))
    with pytest.raises(ValueError, match='lidar2img'):
        lidar_depth_map(points, cam2img[:3], (20, 40))
    with pytest.raises(ValueError, match='stride'):
        lidar_depth_map(points, cam2img, (20, 40), stride=0)
