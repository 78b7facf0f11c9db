"""Training filters of objects and LiDAR points (the DfM release's recipe).

- :class:`ObjectTruncationFilter`: drops nearly fully truncated objects,
  from ``ann_info`` (before ``LoadAnnotations3D``, which does not load the
  truncation).
- :class:`ObjectCornerRangeFilter`: drops objects none (or too few) of whose
  box corners lie inside the point cloud range.
- :class:`PointsBEVRangeFilter`: drops LiDAR points outside the point cloud
  range before the depth map is made from them.

Ranges are ``[x_min, y_min, z_min, x_max, y_max, z_max]`` in DfM's BEV
frame (x forward = cam z, y left = -cam x, z up = -cam y; see
``dfm/geometry/box_frames.py``), the frame of the model's voxel grid, so a
config passes the model's ``point_cloud_range`` unchanged. Positions reach
that frame through ``lidar2cam`` (points, LiDAR boxes) and ``BEV2CAM``;
after a flip, ``lidar2cam`` and the camera boxes carry the mirror, so the
filters see the augmented scene.

Objects ignored for training (``DontCare`` and the KITTI classes outside
the config's ``classes``) need no filter here: mmdet3d's ``KittiDataset``
already drops every instance whose label maps to -1 (``Det3DDataset.
_remove_dontcare``), in training and in test mode.
"""
from typing import Optional, Sequence

import numpy as np
import torch
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS
from mmdet3d.structures import CameraInstance3DBoxes, LiDARInstance3DBoxes

from ...geometry.box_frames import BEV2CAM
from .frame_geometry import drop_instances
from .loading import _as_array

__all__ = [
    'ObjectTruncationFilter', 'ObjectCornerRangeFilter', 'PointsBEVRangeFilter'
]

#: ``bev = cam @ _CAM2BEV_ROWS`` for row vectors (the inverse of BEV2CAM's
#: rotation is its transpose).
_CAM2BEV_ROWS = np.asarray(BEV2CAM, dtype=np.float64)[:3, :3]


def _checked_range(point_cloud_range: Sequence[float]) -> np.ndarray:
    pc_range = np.asarray(point_cloud_range, dtype=np.float64)
    if pc_range.shape != (6, ) or not np.isfinite(pc_range).all() or \
            not (pc_range[:3] < pc_range[3:]).all():
        raise ValueError('point_cloud_range must be [x_min, y_min, z_min, '
                         'x_max, y_max, z_max] with min < max (BEV frame), '
                         f'got {list(point_cloud_range)}')
    return pc_range


def _lidar2cam(results: dict) -> np.ndarray:
    if 'lidar2cam' not in results:
        raise ValueError('lidar2cam: missing; it maps the LiDAR frame to the '
                         'camera frame of the range check')
    lidar2cam = np.asarray(results['lidar2cam'], dtype=np.float64)
    if lidar2cam.shape != (4, 4):
        raise ValueError(
            f'lidar2cam: expected shape (4, 4), got {lidar2cam.shape}')
    return lidar2cam


def _to_bev(xyz: np.ndarray,
            lidar2cam: Optional[np.ndarray] = None) -> np.ndarray:
    """``(..., 3)`` camera (or, with ``lidar2cam``, LiDAR) positions -> BEV
    frame positions, float64."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if lidar2cam is not None:
        xyz = xyz @ lidar2cam[:3, :3].T + lidar2cam[:3, 3]
    return xyz @ _CAM2BEV_ROWS


@TRANSFORMS.register_module()
class ObjectTruncationFilter(BaseTransform):
    """Drop the objects whose KITTI truncation is ``>= truncation_threshold``.

    Works on ``results['ann_info']`` (mmdet3d's parsed annotations, with
    ``truncated`` from the info's instances), so put it before
    ``LoadAnnotations3D``: every per-instance array of ``ann_info`` (all keys
    but the raw ``instances`` list) is filtered together.

    Args:
        truncation_threshold: in ``(0, 1]``; KITTI truncation runs from 0
            (fully inside the image) to 1 (fully outside). The DfM release
            uses 0.98.
    """

    def __init__(self, truncation_threshold: float = 0.98) -> None:
        if not 0 < truncation_threshold <= 1:
            raise ValueError('truncation_threshold must be in (0, 1], got '
                             f'{truncation_threshold}')
        self.truncation_threshold = float(truncation_threshold)

    def transform(self, results: dict) -> dict:
        """Filter ``results['ann_info']``.

        Args:
            results: pipeline results with ``ann_info`` (``truncated``
                ``(K,)`` and the other ``(K, ...)`` instance fields).

        Returns:
            The updated ``results``.
        """
        ann_info = results.get('ann_info')
        if not isinstance(ann_info, dict) or 'truncated' not in ann_info:
            raise ValueError(
                "ann_info: expected mmdet3d's parsed annotations with "
                "'truncated' (put ObjectTruncationFilter before "
                'LoadAnnotations3D, on a training dataset)')
        truncated = np.asarray(ann_info['truncated'], dtype=np.float64)
        keep = truncated < self.truncation_threshold
        if keep.all():
            return results
        for key, value in ann_info.items():
            if key == 'instances':
                continue
            if len(value) != len(keep):
                raise ValueError(f'ann_info[{key!r}]: expected {len(keep)} '
                                 'instances (as in truncated), got '
                                 f'{len(value)}')
            if hasattr(value, 'tensor'):
                ann_info[key] = value[torch.from_numpy(keep)]
            else:
                ann_info[key] = np.asarray(value)[keep]
        return results

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(truncation_threshold='
                f'{self.truncation_threshold})')


@TRANSFORMS.register_module()
class ObjectCornerRangeFilter(BaseTransform):
    """Drop the objects with fewer than ``min_corners`` of their 8 box
    corners inside ``point_cloud_range`` (bounds included, BEV frame).

    Reads ``gt_bboxes_3d`` (``CameraInstance3DBoxes``, or
    ``LiDARInstance3DBoxes`` with ``lidar2cam``) and drops the instances from
    every per-instance key at once (as the crop does, see
    ``frame_geometry.py``).

    Args:
        point_cloud_range: ``[x_min, y_min, z_min, x_max, y_max, z_max]``
            in the BEV frame (the model's range).
        min_corners: in ``1..8`` (the DfM release: 1).
    """

    def __init__(self,
                 point_cloud_range: Sequence[float],
                 min_corners: int = 1) -> None:
        self.point_cloud_range = _checked_range(point_cloud_range)
        if int(min_corners) != min_corners or not 1 <= min_corners <= 8:
            raise ValueError(
                f'min_corners must be an int in 1..8, got {min_corners}')
        self.min_corners = int(min_corners)

    def corners_inside(self, results: dict) -> np.ndarray:
        """``(K,)`` number of box corners inside the range."""
        boxes = results['gt_bboxes_3d']
        if isinstance(boxes, CameraInstance3DBoxes):
            corners = _to_bev(_as_array(boxes.corners))
        elif isinstance(boxes, LiDARInstance3DBoxes):
            corners = _to_bev(_as_array(boxes.corners), _lidar2cam(results))
        else:
            raise ValueError('gt_bboxes_3d: expected CameraInstance3DBoxes or '
                             f'LiDARInstance3DBoxes, got '
                             f'{type(boxes).__name__}')
        low, high = self.point_cloud_range[:3], self.point_cloud_range[3:]
        inside = ((corners >= low) & (corners <= high)).all(axis=-1)
        return inside.sum(axis=-1)

    def transform(self, results: dict) -> dict:
        """Filter the instances of ``results``.

        Args:
            results: pipeline results with ``gt_bboxes_3d`` and the other
                per-instance keys.

        Returns:
            The updated ``results``.
        """
        if 'gt_bboxes_3d' not in results:
            raise ValueError(
                'gt_bboxes_3d: missing (put '
                'ObjectCornerRangeFilter after LoadAnnotations3D)')
        keep = self.corners_inside(results) >= self.min_corners
        drop_instances(results, keep)
        return results

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(point_cloud_range='
                f'{self.point_cloud_range.tolist()}, '
                f'min_corners={self.min_corners})')


@TRANSFORMS.register_module()
class PointsBEVRangeFilter(BaseTransform):
    """Keep the LiDAR points strictly inside ``point_cloud_range`` (BEV
    frame): ``x_min < x < x_max`` and ``y_min < y < y_max`` and, with
    ``filter_height``, ``z_min < z < z_max``.

    ``points`` (LiDAR frame) are mapped with ``lidar2cam``; put the filter
    before ``PointsToDepthMap`` so that only these points supervise the
    depth (the DfM release filters with ``filter_height=False``: depth
    ``x`` and lateral ``y`` only).

    Args:
        point_cloud_range: ``[x_min, y_min, z_min, x_max, y_max, z_max]``
            in the BEV frame (the model's range).
        filter_height: also bound ``z``.
    """

    def __init__(self,
                 point_cloud_range: Sequence[float],
                 filter_height: bool = False) -> None:
        self.point_cloud_range = _checked_range(point_cloud_range)
        self.filter_height = bool(filter_height)

    def transform(self, results: dict) -> dict:
        """Filter ``results['points']``.

        Args:
            results: pipeline results with ``points`` (mmdet3d points or an
                ``(P, C)`` array, xyz first) and ``lidar2cam`` ``(4, 4)``.

        Returns:
            The updated ``results``.
        """
        if 'points' not in results:
            raise ValueError('points: missing (put PointsBEVRangeFilter after '
                             'LoadPointsFromFile)')
        points = results['points']
        xyz = _as_array(points)
        if xyz.ndim != 2 or xyz.shape[1] < 3:
            raise ValueError('points: expected (P, C >= 3) xyz-first points, '
                             f'got shape {xyz.shape}')
        bev = _to_bev(xyz[:, :3], _lidar2cam(results))
        axes = 3 if self.filter_height else 2
        low = self.point_cloud_range[:axes]
        high = self.point_cloud_range[3:3 + axes]
        keep = ((bev[:, :axes] > low) & (bev[:, :axes] < high)).all(axis=1)
        results['points'] = points[
            keep if isinstance(points, np.ndarray) else torch.from_numpy(keep)]
        return results

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(point_cloud_range='
                f'{self.point_cloud_range.tolist()}, '
                f'filter_height={self.filter_height})')
