"""Rotated boxes: corners, exact polygon intersection and IoU of aligned
pairs, differentiable, in pure PyTorch for any device.

The intersection polygon is box 1 clipped by the four half-planes of box 2
(Sutherland-Hodgman), vectorized over the pairs with a padded vertex array
and a validity mask, and its area is the shoelace sum. These are exact
equivalents of mmcv's ``diff_iou_rotated_2d/3d``, whose vertex sort is a
CUDA-only kernel; ``dfm.models.losses.rotated_iou`` dispatches between the
two for the IoU loss, and ``dfm.evaluation.cpu_rotate_iou`` uses
:func:`rotated_intersection_2d` for the KITTI BEV overlaps.

Box conventions (the same as ``mmcv.ops.diff_iou_rotated_2d/3d`` and
``mmcv.ops.box_iou_rotated`` with ``clockwise=True``):

- 2D ``(x, y, w, h, angle)``: ``w`` along the box's local x axis, which is
  rotated by ``angle`` from the x axis towards the y axis, i.e. the corner at
  local offset ``(a, b)`` is ``(x + a cos - b sin, y + a sin + b cos)``.
- 3D ``(x, y, z, x_size, y_size, z_size, yaw)`` as mmdet3d's LiDAR/Depth
  boxes: the BEV box is ``(x, y, x_size, y_size, yaw)`` and ``z`` is the
  *centre* of the vertical extent ``[z - z_size / 2, z + z_size / 2]``
  (pass ``boxes.gravity_center``-based tensors for mmdet3d's bottom-centre
  boxes).
"""
from typing import Tuple

import torch
from torch import Tensor


def check_box_pair(boxes1: Tensor, boxes2: Tensor, dof: int) -> None:
    """Raise ``ValueError`` unless ``boxes1`` and ``boxes2`` are floating
    point tensors of the same shape ``(..., dof)``.

    Args:
        boxes1: ``(..., dof)`` boxes.
        boxes2: ``(..., dof)`` boxes, paired with ``boxes1`` element-wise.
        dof: box parameters per box (5 in 2D, 7 in 3D).
    """
    if not (isinstance(boxes1, Tensor) and isinstance(boxes2, Tensor)):
        raise ValueError('boxes1 and boxes2 must be torch.Tensor, got '
                         f'{type(boxes1).__name__} and '
                         f'{type(boxes2).__name__}')
    if boxes1.shape != boxes2.shape or boxes1.shape[-1:] != (dof, ):
        raise ValueError(f'expected two box tensors of the same shape '
                         f'(..., {dof}), got {tuple(boxes1.shape)} and '
                         f'{tuple(boxes2.shape)}')
    if not (boxes1.is_floating_point() and boxes2.is_floating_point()):
        raise ValueError('boxes must be floating point, got '
                         f'{boxes1.dtype} and {boxes2.dtype}')


def _check_box_values(boxes: Tensor, size_cols: slice, name: str) -> None:
    """Finite values and non-negative sizes (checked on the values only)."""
    values = boxes.detach()
    if not torch.isfinite(values).all():
        raise ValueError(f'{name}: contains non-finite values')
    if (values[..., size_cols] < 0).any():
        raise ValueError(f'{name}: box sizes must be >= 0')


def rotated_box_corners(boxes: Tensor) -> Tensor:
    """Corners of rotated 2D boxes in counter-clockwise order.

    Args:
        boxes: ``(..., 5)`` boxes ``(x, y, w, h, angle)``.

    Returns:
        ``(..., 4, 2)`` corners at local offsets ``(w/2, h/2)``,
        ``(-w/2, h/2)``, ``(-w/2, -h/2)``, ``(w/2, -h/2)``.
    """
    if boxes.shape[-1:] != (5, ):
        raise ValueError(
            f'expected boxes of shape (..., 5), got {tuple(boxes.shape)}')
    centre = boxes[..., :2]
    half_w = 0.5 * boxes[..., 2:3]
    half_h = 0.5 * boxes[..., 3:4]
    cos, sin = torch.cos(boxes[..., 4:5]), torch.sin(boxes[..., 4:5])
    axis_u = torch.cat([cos, sin], dim=-1) * half_w  # (..., 2)
    axis_v = torch.cat([-sin, cos], dim=-1) * half_h
    return torch.stack([
        centre + axis_u + axis_v, centre - axis_u + axis_v,
        centre - axis_u - axis_v, centre + axis_u - axis_v
    ],
                       dim=-2)


def _next_vertex(values: Tensor, mask: Tensor) -> Tensor:
    """For a compact polygon (valid vertices first), the value at the next
    valid vertex, wrapping from the last valid one to the first.

    Args:
        values: ``(P, M)`` or ``(P, M, 2)``.
        mask: ``(P, M)`` bool, ``True`` for the leading valid vertices.
    """
    rolled_mask = mask.roll(-1, dims=1)
    rolled = values.roll(-1, dims=1)
    first = values[:, :1]
    if values.dim() == 3:
        rolled_mask = rolled_mask.unsqueeze(-1)
    return torch.where(rolled_mask, rolled, first)


def _clip_half_plane(points: Tensor, mask: Tensor, side: Tensor,
                     min_gap: Tensor) -> Tuple[Tensor, Tensor]:
    """Clip compact convex polygons by one half-plane each
    (one Sutherland-Hodgman step).

    Args:
        points: ``(P, M, 2)`` vertices, valid ones first.
        mask: ``(P, M)`` bool validity.
        side: ``(P, M)`` signed distance of each vertex to the clip line,
            ``>= 0`` inside.
        min_gap: ``(P, 1)`` smallest denominator used for the crossing
            parameter (keeps gradients finite for edges almost on the line).

    Returns:
        ``(points, mask)`` of the clipped polygons, compact, with as many
        columns as the largest clipped polygon has vertices.
    """
    next_points = _next_vertex(points, mask)
    next_side = _next_vertex(side, mask)
    inside = side >= 0
    next_inside = next_side >= 0
    crossing = mask & (inside != next_inside)
    gap = side - next_side  # nonzero where crossing
    safe_gap = torch.where(gap >= 0, gap.clamp(min=min_gap),
                           gap.clamp(max=-min_gap))
    safe_gap = torch.where(crossing, safe_gap, torch.ones_like(gap))
    t = torch.where(crossing, side / safe_gap, torch.zeros_like(side))
    crossing_points = points + t.unsqueeze(-1) * (next_points - points)
    # each edge emits up to two vertices: the crossing (or the next vertex
    # if both ends are inside), then the next vertex when entering
    first = torch.where(crossing.unsqueeze(-1), crossing_points, next_points)
    first_valid = mask & (inside | next_inside)
    second_valid = mask & ~inside & next_inside
    out_points = torch.stack([first, next_points], dim=2).flatten(1, 2)
    out_mask = torch.stack([first_valid, second_valid], dim=2).flatten(1, 2)
    capacity = max(int(out_mask.sum(dim=1).max()), 1)
    order = torch.argsort(
        (~out_mask).to(torch.int8), dim=1, stable=True)[:, :capacity]
    out_points = out_points.gather(1, order.unsqueeze(-1).expand(-1, -1, 2))
    return out_points, out_mask.gather(1, order)


def _polygon_area(points: Tensor, mask: Tensor) -> Tensor:
    """Shoelace area ``(P,)`` of compact counter-clockwise polygons."""
    next_points = _next_vertex(points, mask)
    cross = (
        points[..., 0] * next_points[..., 1] -
        points[..., 1] * next_points[..., 0])
    return 0.5 * torch.where(mask, cross, torch.zeros_like(cross)).sum(1)


def rotated_intersection_2d(boxes1: Tensor, boxes2: Tensor) -> Tensor:
    """Differentiable intersection area of aligned pairs of rotated boxes.

    Args:
        boxes1: ``(..., 5)`` boxes ``(x, y, w, h, angle)`` (module docstring).
        boxes2: ``(..., 5)`` boxes, paired with ``boxes1`` element-wise.

    Returns:
        ``(...)`` intersection areas, in ``[0, min(area1, area2)]``.
    """
    check_box_pair(boxes1, boxes2, 5)
    _check_box_values(boxes1, slice(2, 4), 'boxes1')
    _check_box_values(boxes2, slice(2, 4), 'boxes2')
    batch_shape = boxes1.shape[:-1]
    b1 = boxes1.reshape(-1, 5)
    b2 = boxes2.reshape(-1, 5)
    if b1.shape[0] == 0:
        return (b1[:, 0] * b2[:, 0]).reshape(batch_shape)
    # work relative to the midpoint of each pair for precision
    midpoint = 0.5 * (b1[:, :2] + b2[:, :2])
    b1 = torch.cat([b1[:, :2] - midpoint, b1[:, 2:]], dim=1)
    centre2 = b2[:, :2] - midpoint
    points = rotated_box_corners(b1)  # (P, 4, 2)
    mask = torch.ones(points.shape[:2], dtype=torch.bool, device=b1.device)
    cos2, sin2 = torch.cos(b2[:, 4:5]), torch.sin(b2[:, 4:5])
    half_w2, half_h2 = 0.5 * b2[:, 2:3], 0.5 * b2[:, 3:4]
    # crossing denominators are clamped at a relative machine epsilon, which
    # moves a crossing point by at most that much and bounds the gradient
    finfo = torch.finfo(b1.dtype)
    scale = torch.cat([b1[:, 2:4], b2[:, 2:4]], dim=1).detach().amax(
        dim=1, keepdim=True)
    min_gap = finfo.eps * scale.clamp(min=finfo.tiny**0.5)
    for axis, half_size in ((0, half_w2), (1, half_h2)):
        for direction in (1.0, -1.0):
            rel = points - centre2.unsqueeze(1)
            if axis == 0:
                proj = rel[..., 0] * cos2 + rel[..., 1] * sin2
            else:
                proj = rel[..., 1] * cos2 - rel[..., 0] * sin2
            side = half_size - direction * proj
            points, mask = _clip_half_plane(points, mask, side, min_gap)
    area = _polygon_area(points, mask).clamp(min=0)
    max_area = torch.minimum(b1[:, 2] * b1[:, 3], b2[:, 2] * b2[:, 3])
    return torch.minimum(area, max_area).reshape(batch_shape)


def _safe_ratio(numerator: Tensor, denominator: Tensor) -> Tensor:
    """``numerator / denominator``, 0 where the denominator is not positive
    (with a finite gradient)."""
    positive = denominator > 0
    safe = torch.where(positive, denominator, torch.ones_like(denominator))
    return torch.where(positive, numerator / safe, torch.zeros_like(numerator))


def rotated_iou_2d(boxes1: Tensor, boxes2: Tensor) -> Tensor:
    """Differentiable IoU of aligned pairs of rotated 2D boxes, pure PyTorch.

    Equals ``mmcv.ops.box_iou_rotated(boxes1, boxes2, aligned=True)`` and
    ``mmcv.ops.diff_iou_rotated_2d``; the gradient is finite everywhere.

    Args:
        boxes1: ``(..., 5)`` boxes ``(x, y, w, h, angle)`` (module docstring).
        boxes2: ``(..., 5)`` boxes.

    Returns:
        ``(...)`` IoU in ``[0, 1]`` (0 when both boxes have zero area).
    """
    inter = rotated_intersection_2d(boxes1, boxes2)
    union = boxes1[..., 2] * boxes1[..., 3] + \
        boxes2[..., 2] * boxes2[..., 3] - inter
    return _safe_ratio(inter, union)


def rotated_iou_3d(boxes1: Tensor, boxes2: Tensor) -> Tensor:
    """Differentiable IoU of aligned pairs of rotated 3D boxes, pure PyTorch.

    Matches ``mmcv.ops.diff_iou_rotated_3d``: BEV intersection times the
    overlap of the vertical extents.

    Args:
        boxes1: ``(..., 7)`` boxes ``(x, y, z, x_size, y_size, z_size, yaw)``
            with ``z`` the centre height (module docstring).
        boxes2: ``(..., 7)`` boxes.

    Returns:
        ``(...)`` IoU in ``[0, 1]``.
    """
    check_box_pair(boxes1, boxes2, 7)
    _check_box_values(boxes1, slice(3, 6), 'boxes1')
    _check_box_values(boxes2, slice(3, 6), 'boxes2')
    bev = [0, 1, 3, 4, 6]
    inter_bev = rotated_intersection_2d(boxes1[..., bev], boxes2[..., bev])
    top = torch.minimum(boxes1[..., 2] + 0.5 * boxes1[..., 5],
                        boxes2[..., 2] + 0.5 * boxes2[..., 5])
    bottom = torch.maximum(boxes1[..., 2] - 0.5 * boxes1[..., 5],
                           boxes2[..., 2] - 0.5 * boxes2[..., 5])
    inter = inter_bev * (top - bottom).clamp(min=0)
    volume1 = boxes1[..., 3] * boxes1[..., 4] * boxes1[..., 5]
    volume2 = boxes2[..., 3] * boxes2[..., 4] * boxes2[..., 5]
    return _safe_ratio(inter, volume1 + volume2 - inter)
