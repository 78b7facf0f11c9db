"""Multi-frame image loading, the z-buffered depth map and the fg mask."""
import cv2
import numpy as np
import pytest
import torch
from mmdet3d.registry import TRANSFORMS
from mmdet3d.structures import LiDARPoints

from dfm.datasets.transforms.loading import boxes_to_mask, points_to_depth_map

# LiDAR (x forward, y left, z up) -> camera (x right, y down, z forward)
LIDAR2CAM = np.array([[0., -1., 0., 0.], [0., 0., -1., 0.], [1., 0., 0., 0.],
                      [0., 0., 0., 1.]])
CAM2IMG = np.array([[100., 0., 20., 3.], [0., 100., 15., 0.],
                    [0., 0., 1., 0.002], [0., 0., 0., 1.]])
LIDAR2IMG = CAM2IMG @ LIDAR2CAM
SHAPE = (30, 40)


def lidar_point_at(u: float, v: float, d: float) -> np.ndarray:
    """The LiDAR point that projects to pixel (u, v) with depth d."""
    uvd = np.array([u * d, v * d, d, 1.0])
    return (np.linalg.inv(LIDAR2IMG) @ uvd)[:3]


def test_nearest_point_wins_in_either_order():
    near = lidar_point_at(10.2, 7.1, 5.0)
    far = lidar_point_at(9.8, 6.9, 9.0)  # same pixel (10, 7)
    for points in ([near, far], [far, near]):
        depth = points_to_depth_map(np.array(points), LIDAR2IMG, SHAPE)
        assert depth[7, 10] == pytest.approx(5.0)
        assert (depth > 0).sum() == 1


def test_depth_lands_on_the_projected_pixel():
    rng = np.random.default_rng(0)
    u = rng.uniform(-0.49, SHAPE[1] - 0.51, 200)
    v = rng.uniform(-0.49, SHAPE[0] - 0.51, 200)
    d = rng.uniform(2, 60, 200)
    points = np.stack([lidar_point_at(*p) for p in zip(u, v, d)])
    depth = points_to_depth_map(np.c_[points, rng.uniform(0, 1, 200)],
                                LIDAR2IMG, SHAPE)
    cols, rows = np.round(u).astype(int), np.round(v).astype(int)
    nearest = np.full(SHAPE, np.inf)
    np.minimum.at(nearest, (rows, cols), d)
    hit = np.isfinite(nearest)
    np.testing.assert_array_equal(depth > 0, hit)
    np.testing.assert_allclose(depth[hit], nearest[hit], rtol=1e-6)
    # depth is the third coordinate of cam2img @ X (X_z + P2[2, 3])
    single = points_to_depth_map(points[:1], LIDAR2IMG, SHAPE)
    x_cam = LIDAR2CAM @ np.append(points[0], 1.0)
    assert single[rows[0], cols[0]] == pytest.approx(x_cam[2] + 0.002)
    assert x_cam[2] != pytest.approx(d[0], abs=1e-3)


def test_points_behind_or_outside_are_dropped():
    points = np.array([
        lidar_point_at(5, 5, -3.0),  # behind the camera
        lidar_point_at(-0.6, 5, 4.0),  # left of the first pixel
        lidar_point_at(5, SHAPE[0] - 0.4, 4.0),  # below the last row
        lidar_point_at(-0.4, SHAPE[0] - 0.6, 4.0),  # in the corner pixel
    ])
    depth = points_to_depth_map(points, LIDAR2IMG, SHAPE)
    assert (depth > 0).sum() == 1
    assert depth[SHAPE[0] - 1, 0] == pytest.approx(4.0)
    assert points_to_depth_map(np.zeros((0, 4)), LIDAR2IMG, SHAPE).sum() == 0
    with pytest.raises(ValueError, match='lidar2img'):
        points_to_depth_map(points, LIDAR2IMG[:3], SHAPE)


def test_depth_map_follows_the_results_geometry():
    """After a 2x resize (A acting on pixels), the depth map is computed
    in the resized image: the point lands where A sends its pixel."""
    point = lidar_point_at(12.2, 9.1, 7.0)
    aug = np.diag([2.0, 2.0, 1.0])
    aug[:2, 2] = 0.5  # (u + 0.5) * 2 - 0.5
    lift = np.eye(4)
    lift[:2, :2], lift[:2, 3] = aug[:2, :2], 0.0
    lift[:2, 2] = aug[:2, 2]
    results = dict(
        points=LiDARPoints(
            np.append(point, 0.3)[None].astype(np.float32), points_dim=4),
        lidar2img=lift @ LIDAR2IMG,
        img_shape=(60, 80),
        gt_bboxes=np.array([[20., 10., 30.5, 19.2]], np.float32))
    out = TRANSFORMS.build(dict(type='PointsToDepthMap'))(results)
    assert out['depth_map'].shape == (60, 80)
    assert out['depth_map'].dtype == np.float32
    u, v = aug[:2, :2] @ [12.2, 9.1] + aug[:2, 2]  # (24.9, 18.7)
    assert out['depth_map'][19, 25] == pytest.approx(7.0, rel=1e-5)
    assert (round(u), round(v)) == (25, 19)
    assert (out['depth_map'] > 0).sum() == 1
    assert out['fg_mask'].dtype == bool
    assert out['fg_mask'].sum() == 11 * 10  # columns 20..30, rows 10..19
    assert out['fg_mask'][10, 20] and out['fg_mask'][19, 30]


def test_points_outside_the_original_image_are_dropped():
    """After a flip and right padding by 4 px, a point left of the original
    image would land in the padding: with img_aug_mat and ori_shape it is
    dropped, a point inside the original image is kept."""
    width = SHAPE[1]
    flip = np.array([[-1., 0., width - 1.], [0., 1., 0.], [0., 0., 1.]])
    lift = np.eye(4)
    lift[0, 0], lift[0, 2] = -1.0, width - 1.0
    mirror = np.diag([-1., 1., 1., 1.])
    lidar2img = lift @ CAM2IMG @ mirror @ mirror @ LIDAR2CAM
    outside = lidar_point_at(-2.0, 5.0, 6.0)  # u' = width + 1: padding
    inside = lidar_point_at(3.0, 8.0, 6.0)  # u' = width - 4
    points = np.stack([outside, inside])
    padded = (SHAPE[0], width + 4)
    kept = points_to_depth_map(points, lidar2img, padded)
    assert kept[5, width + 1] == pytest.approx(6.0)
    depth = points_to_depth_map(
        points, lidar2img, padded, img_aug_mat=flip, ori_shape=SHAPE)
    assert depth[5, width + 1] == 0
    assert depth[8, width - 4] == pytest.approx(6.0)
    assert (depth > 0).sum() == 1


def test_boxes_to_mask_matches_brute_force():
    rng = np.random.default_rng(1)
    corners = rng.uniform(-10, 50, (12, 2, 2))
    boxes = np.concatenate([corners.min(1), corners.max(1)], 1)
    boxes[0] = [3.5, 2.0, 3.4, 8.0]  # empty (x2 < x1)
    mask = boxes_to_mask(boxes, SHAPE)
    v, u = np.mgrid[:SHAPE[0], :SHAPE[1]]
    brute = np.zeros(SHAPE, bool)
    for x1, y1, x2, y2 in boxes:
        brute |= (u >= x1) & (u <= x2) & (v >= y1) & (v <= y2)
    np.testing.assert_array_equal(mask, brute)
    assert not boxes_to_mask(np.zeros((0, 4)), SHAPE).any()
    with pytest.raises(ValueError, match='non-finite'):
        boxes_to_mask(np.array([[0, 0, np.nan, 3]]), SHAPE)


def test_points_to_depth_map_transform_requires_keys():
    transform = TRANSFORMS.build(dict(type='PointsToDepthMap'))
    with pytest.raises(KeyError, match='points'):
        transform(dict(lidar2img=LIDAR2IMG, img_shape=SHAPE))
    with pytest.raises(KeyError, match='LoadAnnotations3D'):
        transform(
            dict(
                points=np.zeros((1, 4)), lidar2img=LIDAR2IMG, img_shape=SHAPE))
    no_mask = TRANSFORMS.build(
        dict(type='PointsToDepthMap', with_fg_mask=False))
    out = no_mask(
        dict(points=torch.zeros(1, 4), lidar2img=LIDAR2IMG, img_shape=SHAPE))
    assert 'fg_mask' not in out and out['depth_map'].shape == SHAPE


@pytest.fixture
def frames(tmp_path):
    paths = []
    for i in range(3):
        img = np.full((6, 8, 3), 10 * i, np.uint8)
        img[0, 0] = (1, 2, 3)
        path = tmp_path / f'frame_{i}.png'
        cv2.imwrite(str(path), img)
        paths.append(str(path))
    return paths


def test_load_multi_frame_images(frames):
    load = TRANSFORMS.build(dict(type='LoadMultiFrameImages'))
    out = load(
        dict(
            img_path=frames[0],
            prev_img_paths=frames[1:],
            frame_offsets=[1, 3]))
    assert len(out['img']) == 3
    for i, img in enumerate(out['img']):
        assert img.shape == (6, 8, 3) and img.dtype == np.uint8
        assert img[3, 3, 0] == 10 * i
        np.testing.assert_array_equal(img[0, 0], [1, 2, 3])  # BGR as cv2
    assert out['img_shape'] == (6, 8) and out['ori_shape'] == (6, 8)
    assert out['flip'] is False
    assert len(out['img_aug_mat']) == 3
    for mat in out['img_aug_mat']:
        np.testing.assert_array_equal(mat, np.eye(3))
    as_float = TRANSFORMS.build(
        dict(type='LoadMultiFrameImages', to_float32=True))
    out = as_float(dict(img_path=frames[0], prev_img_paths=frames[1:2]))
    assert out['img'][1].dtype == np.float32


def test_load_multi_frame_images_bad_input(frames, tmp_path):
    load = TRANSFORMS.build(dict(type='LoadMultiFrameImages'))
    missing = str(tmp_path / 'frame_9.png')
    with pytest.raises(FileNotFoundError) as err:
        load(
            dict(
                img_path=frames[0],
                prev_img_paths=[missing],
                frame_offsets=[2]))
    assert missing in str(err.value) and 'offset 2' in str(err.value)
    small = str(tmp_path / 'small.png')
    cv2.imwrite(small, np.zeros((5, 8, 3), np.uint8))
    with pytest.raises(ValueError) as err:
        load(
            dict(
                img_path=frames[0],
                prev_img_paths=[frames[1], small],
                frame_offsets=[1, 2]))
    assert small in str(err.value) and '(5, 8)' in str(err.value)
    broken = tmp_path / 'broken.png'
    broken.write_bytes(b'\x89PNG garbage')
    with pytest.raises(ValueError, match='could not be decoded'):
        load(dict(img_path=frames[0], prev_img_paths=[str(broken)]))
    empty = tmp_path / 'empty.png'
    empty.write_bytes(b'')
    with pytest.raises(ValueError) as err:
        load(dict(img_path=frames[0], prev_img_paths=[str(empty)]))
    assert f'{empty} is empty (0 bytes); expected a PNG' in str(err.value)
    with pytest.raises(KeyError, match='prev_img_paths'):
        load(dict(img_path=frames[0]))
