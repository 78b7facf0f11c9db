"""Which BEV cells lie inside ground-truth boxes: the ``'inbox'`` region of
the imitation loss (LIGA-Stereo's, as in the DfM release: BEV cell centres
inside a box's rotated footprint, heights ignored)."""
from typing import Sequence

import torch
from mmdet3d.structures import LiDARInstance3DBoxes
from torch import Tensor

from ..lifting.voxel_lifting import voxel_grid_shape


def bev_cell_centers(point_cloud_range: Sequence[float],
                     voxel_size: Sequence[float]) -> Tensor:
    """``(ny, nx, 2)`` float64 ``(x, y)`` centres of the BEV cells of a grid
    (cell ``[j, i]`` at ``x_i``, ``y_j``, as the voxel grid and the aligned
    anchors)."""
    _, ny, nx = voxel_grid_shape(point_cloud_range, voxel_size)
    xs = point_cloud_range[0] + (torch.arange(nx, dtype=torch.float64) +
                                 0.5) * voxel_size[0]
    ys = point_cloud_range[1] + (torch.arange(ny, dtype=torch.float64) +
                                 0.5) * voxel_size[1]
    yy, xx = torch.meshgrid(ys, xs, indexing='ij')
    return torch.stack([xx, yy], dim=-1)


def points_in_bev_footprints(points: Tensor, boxes: Tensor) -> Tensor:
    """Whether each BEV point lies strictly inside any box's footprint.

    Args:
        points: ``(..., 2)`` ``(x, y)``.
        boxes: ``(M, >= 7)`` ``(x, y, z, dx, dy, dz, yaw, ...)`` BEV-frame
            boxes (``LiDARInstance3DBoxes``: ``dx`` along the heading
            ``(cos yaw, sin yaw)``).

    Returns:
        ``points.shape[:-1]`` bool.
    """
    if boxes.dim() != 2 or boxes.shape[1] < 7:
        raise ValueError('boxes: expected (M, >= 7) (x, y, z, dx, dy, dz, '
                         f'yaw) boxes, got {tuple(boxes.shape)}')
    if len(boxes) == 0:
        return torch.zeros(
            points.shape[:-1], dtype=torch.bool, device=points.device)
    boxes = boxes.to(points)
    offset = points[..., None, :] - boxes[:, :2]  # (..., M, 2)
    cos, sin = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
    along = offset[..., 0] * cos + offset[..., 1] * sin
    across = offset[..., 1] * cos - offset[..., 0] * sin
    inside = (along.abs() < boxes[:, 3] / 2) & (across.abs() < boxes[:, 4] / 2)
    return inside.any(dim=-1)


def inbox_bev_mask(gt_bboxes_bev: Sequence[LiDARInstance3DBoxes],
                   point_cloud_range: Sequence[float],
                   voxel_size: Sequence[float]) -> Tensor:
    """The BEV cells inside any ground-truth box of each sample.

    Args:
        gt_bboxes_bev: per sample, its boxes in the BEV frame
            (``dfm.geometry.box_frames.cam_boxes_to_bev``).
        point_cloud_range: the grid's range (BEV frame).
        voxel_size: the grid's voxel size.

    Returns:
        ``(B, ny, nx)`` bool on the boxes' device.
    """
    centers = bev_cell_centers(point_cloud_range, voxel_size)
    masks = []
    for i, boxes in enumerate(gt_bboxes_bev):
        if not isinstance(boxes, LiDARInstance3DBoxes):
            raise ValueError(
                f'gt_bboxes_bev[{i}]: expected LiDARInstance3DBoxes in the '
                f'BEV frame, got {type(boxes).__name__}')
        masks.append(
            points_in_bev_footprints(
                centers.to(boxes.tensor.device), boxes.tensor.double()))
    if not masks:
        raise ValueError('gt_bboxes_bev: expected one entry per sample, got '
                         'none')
    return torch.stack(masks)
