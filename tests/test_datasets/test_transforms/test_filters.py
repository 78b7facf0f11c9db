"""Training filters: truncation (on ann_info), box corners and LiDAR points
against the BEV-frame range, on analytic boxes and points."""
import numpy as np
import pytest
import torch
from mmdet3d.registry import TRANSFORMS
from mmdet3d.structures import CameraInstance3DBoxes, LiDARPoints

from dfm.datasets.transforms import (ObjectCornerRangeFilter,
                                     ObjectTruncationFilter,
                                     PointsBEVRangeFilter)
from dfm.geometry import cam_boxes_to_bev

#: The model's range (configs/_base_/models/dfm.py), BEV frame.
PC_RANGE = [2.0, -30.4, -3.0, 59.6, 30.4, 1.0]
#: LiDAR -> camera: a pure axis permutation (the BEV frame is the LiDAR
#: frame then), with an offset so that the mapping is exercised.
LIDAR2CAM = np.array([[0., -1., 0., 0.5], [0., 0., -1., -0.25],
                      [1., 0., 0., -1.0], [0., 0., 0., 1.]])


def test_registered():
    for name in ('ObjectTruncationFilter', 'ObjectCornerRangeFilter',
                 'PointsBEVRangeFilter'):
        assert name in TRANSFORMS.module_dict


def _ann_info(truncated) -> dict:
    num = len(truncated)
    boxes = np.zeros((num, 7), np.float32)
    boxes[:, 2] = 10. + np.arange(num)
    boxes[:, 3:6] = (3.9, 1.5, 1.6)
    return dict(
        gt_bboxes_3d=CameraInstance3DBoxes(boxes),
        gt_labels_3d=np.arange(num, dtype=np.int64),
        gt_bboxes=np.arange(4 * num, dtype=np.float32).reshape(num, 4),
        gt_bboxes_labels=np.arange(num, dtype=np.int64),
        depths=boxes[:, 2].copy(),
        centers_2d=np.zeros((num, 2), np.float32),
        truncated=np.asarray(truncated, np.float64),
        occluded=np.zeros(num, np.int64),
        instances=[dict(index=i) for i in range(num + 2)])


def test_truncation_filter_drops_threshold_and_above():
    """Kept: truncation < 0.98 (the release's strict test); every instance
    field of ann_info filtered together, the raw instances untouched."""
    ann = _ann_info([0.0, 0.97, 0.98, 1.0, 0.5])
    results = ObjectTruncationFilter(0.98).transform(dict(ann_info=ann))
    out = results['ann_info']
    assert out['gt_labels_3d'].tolist() == [0, 1, 4]
    assert out['gt_bboxes_labels'].tolist() == [0, 1, 4]
    np.testing.assert_array_equal(out['gt_bboxes'][:, 0], [0., 4., 16.])
    np.testing.assert_array_equal(out['depths'], [10., 11., 14.])
    np.testing.assert_array_equal(out['truncated'], [0., 0.97, 0.5])
    assert isinstance(out['gt_bboxes_3d'], CameraInstance3DBoxes)
    np.testing.assert_array_equal(out['gt_bboxes_3d'].tensor[:, 2].numpy(),
                                  [10., 11., 14.])
    assert len(out['occluded']) == 3 and len(out['instances']) == 7
    # nothing truncated enough: the same objects
    kept = ObjectTruncationFilter(0.98).transform(
        dict(ann_info=_ann_info([0., 0.5])))
    assert kept['ann_info']['gt_labels_3d'].tolist() == [0, 1]
    empty = ObjectTruncationFilter(0.98).transform(
        dict(ann_info=_ann_info([])))
    assert len(empty['ann_info']['gt_bboxes_3d']) == 0


def test_truncation_filter_bad_input():
    with pytest.raises(ValueError, match="'truncated'"):
        ObjectTruncationFilter().transform(dict(img=[]))
    ann = _ann_info([0.0, 1.0])
    ann['depths'] = ann['depths'][:1]
    with pytest.raises(ValueError, match=r"ann_info\['depths'\]"):
        ObjectTruncationFilter().transform(dict(ann_info=ann))
    for bad in (0., 1.5):
        with pytest.raises(ValueError, match='truncation_threshold'):
            ObjectTruncationFilter(bad)


def _camera_boxes() -> CameraInstance3DBoxes:
    """Bottom-centre camera boxes (x, y, z, l, h, w, ry); the BEV frame is
    (z, -x, -y). Expected corners inside PC_RANGE: 8, 0, 4, 0, 0, 4, 4."""
    return CameraInstance3DBoxes(
        torch.tensor([
            [1.0, 1.6, 10.0, 3.9, 1.5, 1.6, 0.3],  # inside
            [1.0, 1.6, 70.0, 3.9, 1.5, 1.6, 0.0],  # beyond 59.6 m
            [1.0, 1.6, 59.6, 3.9, 1.5, 2.0, 0.0],  # near face inside
            [-33.0, 1.6, 20.0, 3.9, 1.5, 1.6, 0.0],  # left of 30.4 m
            [1.0, 5.0, 20.0, 3.9, 1.5, 1.6, 0.0],  # 5 m below the camera
            [1.0, 1.6, 1.0, 3.9, 1.5, 2.0, 0.0],  # far face on z = 2.0
            [0.0, 1.6, 20.0, 4.0, 5.0, 2.0, 0.0],  # top above z_max = 1
        ]))


EXPECTED_CORNERS = [8, 0, 4, 0, 0, 4, 4]


def _instance_results(boxes, lidar2cam=LIDAR2CAM) -> dict:
    num = len(boxes)
    return dict(
        gt_bboxes_3d=boxes,
        gt_labels_3d=np.arange(num, dtype=np.int64),
        gt_bboxes=np.tile(np.arange(num, dtype=np.float32)[:, None], (1, 4)),
        gt_bboxes_labels=np.arange(num, dtype=np.int64),
        centers_2d=np.zeros((num, 2), np.float32),
        depths=np.arange(num, dtype=np.float32),
        lidar2cam=lidar2cam)


def test_corner_range_filter_counts_corners():
    boxes = _camera_boxes()
    counts = ObjectCornerRangeFilter(PC_RANGE).corners_inside(
        _instance_results(boxes))
    assert counts.tolist() == EXPECTED_CORNERS
    # the same count, independently: the BEV-frame LiDAR boxes' corners
    bev = cam_boxes_to_bev(boxes).corners.numpy().astype(np.float64)
    low, high = np.array(PC_RANGE[:3]), np.array(PC_RANGE[3:])
    inside = ((bev >= low - 1e-5) & (bev <= high + 1e-5)).all(-1).sum(-1)
    assert inside.tolist() == EXPECTED_CORNERS


@pytest.mark.parametrize('min_corners, kept', [(1, [0, 2, 5, 6]), (5, [0])])
def test_corner_range_filter_drops_instances(min_corners, kept):
    results = ObjectCornerRangeFilter(
        PC_RANGE,
        min_corners=min_corners).transform(_instance_results(_camera_boxes()))
    assert results['gt_labels_3d'].tolist() == kept
    assert results['gt_bboxes_labels'].tolist() == kept
    np.testing.assert_array_equal(results['depths'], kept)
    np.testing.assert_array_equal(results['gt_bboxes'][:, 0], kept)
    assert len(results['centers_2d']) == len(kept)
    np.testing.assert_array_equal(results['gt_bboxes_3d'].tensor.numpy(),
                                  _camera_boxes().tensor.numpy()[kept])


def test_corner_range_filter_lidar_boxes_and_flip():
    """LiDAR-frame boxes (through lidar2cam) and the mirrored scene of a
    flip give the camera boxes' counts (the range is symmetric in y); the
    box with corners exactly on a bound is left out (rounded either way)."""
    off_bounds = [0, 1, 2, 3, 4, 6]
    cam = _camera_boxes()[torch.tensor(off_bounds)]
    expected = [EXPECTED_CORNERS[i] for i in off_bounds]
    # the LIDAR2CAM permutation makes LiDAR = BEV frame + offset
    lidar = cam_boxes_to_bev(cam)
    shift = -(LIDAR2CAM[:3, :3].T @ LIDAR2CAM[:3, 3])
    lidar.translate(torch.tensor(shift, dtype=torch.float32))
    counts = ObjectCornerRangeFilter(PC_RANGE).corners_inside(
        _instance_results(lidar))
    assert counts.tolist() == expected
    flipped = cam.clone()
    flipped.flip('horizontal')
    counts = ObjectCornerRangeFilter(PC_RANGE).corners_inside(
        _instance_results(flipped))
    assert counts.tolist() == expected


def test_corner_range_filter_bad_input():
    with pytest.raises(ValueError, match='gt_bboxes_3d: missing'):
        ObjectCornerRangeFilter(PC_RANGE).transform(dict())
    with pytest.raises(ValueError, match='gt_bboxes_3d: expected'):
        ObjectCornerRangeFilter(PC_RANGE).transform(
            dict(gt_bboxes_3d=np.zeros((1, 7))))
    results = _instance_results(cam_boxes_to_bev(_camera_boxes()))
    del results['lidar2cam']
    with pytest.raises(ValueError, match='lidar2cam'):
        ObjectCornerRangeFilter(PC_RANGE).transform(results)
    for bad in (0, 9, 1.5):
        with pytest.raises(ValueError, match='min_corners'):
            ObjectCornerRangeFilter(PC_RANGE, min_corners=bad)
    with pytest.raises(ValueError, match='point_cloud_range'):
        ObjectCornerRangeFilter([2.0, -30.4, -3.0, 1.0, 30.4, 1.0])
    with pytest.raises(ValueError, match='point_cloud_range'):
        PointsBEVRangeFilter(PC_RANGE[:4])


def _lidar_points(bev_xyz) -> np.ndarray:
    """LiDAR points (x, y, z, intensity) at the given BEV positions."""
    bev = np.asarray(bev_xyz, np.float64)
    cam = np.stack([-bev[:, 1], -bev[:, 2], bev[:, 0]], 1)
    lidar = (cam - LIDAR2CAM[:3, 3]) @ LIDAR2CAM[:3, :3]
    return np.c_[lidar, np.arange(len(bev))].astype(np.float32)


BEV_POINTS = [
    [10., 0., 0.],  # inside
    [1.5, 0., 0.],  # nearer than 2 m
    [60., 0., 0.],  # beyond 59.6 m
    [30., 31., 0.],  # left of 30.4 m
    [30., -31., 0.],  # right of -30.4 m
    [30., 5., -4.],  # below z_min: kept without the height filter
    [30., 5., 2.],  # above z_max: kept without the height filter
]


@pytest.mark.parametrize('filter_height, kept', [(False, [0, 5, 6]),
                                                 (True, [0])])
def test_points_range_filter(filter_height, kept):
    points = _lidar_points(BEV_POINTS)
    for wrap in (lambda xyzi: LiDARPoints(xyzi, points_dim=4), np.asarray):
        out = PointsBEVRangeFilter(
            PC_RANGE, filter_height=filter_height).transform(
                dict(points=wrap(points.copy()), lidar2cam=LIDAR2CAM))
        kept_points = out['points']
        if not isinstance(kept_points, np.ndarray):
            assert isinstance(kept_points, LiDARPoints)
            assert kept_points.points_dim == 4
            kept_points = kept_points.tensor.numpy()
        # the intensity column says which points survived
        assert kept_points[:, 3].tolist() == kept
        np.testing.assert_array_equal(kept_points, points[kept])


def test_points_range_filter_bounds_are_strict():
    """As the release's range check: a point on x_min or y_max is out
    (a range and points exact in float32, LiDAR frame = BEV frame)."""
    bev = [[2.0, 0., 0.], [2.5, 30.0, 0.], [2.5, 29.5, 0.]]
    identity = np.array([[0., -1., 0., 0.], [0., 0., -1., 0.],
                         [1., 0., 0., 0.], [0., 0., 0., 1.]])
    lidar = np.c_[np.asarray(bev), np.zeros(3)].astype(np.float32)
    out = PointsBEVRangeFilter([2.0, -30.0, -3.0, 60.0, 30.0, 1.0]).transform(
        dict(points=lidar, lidar2cam=identity))
    np.testing.assert_array_equal(out['points'], lidar[2:])
    with pytest.raises(ValueError, match='points: missing'):
        PointsBEVRangeFilter(PC_RANGE).transform(dict(lidar2cam=identity))
    with pytest.raises(ValueError, match='points: expected'):
        PointsBEVRangeFilter(PC_RANGE).transform(
            dict(points=np.zeros((3, 2)), lidar2cam=identity))
