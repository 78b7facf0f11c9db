import math

import pytest
import torch
from mmcv.ops import points_in_boxes_cpu
from mmdet3d.structures import CameraInstance3DBoxes, LiDARInstance3DBoxes

from dfm.models.imitation import (bev_cell_centers, inbox_bev_mask,
                                  points_in_bev_footprints)

# 1 m cells with centres on the integers x = 1..10, y = -4..4
RANGE = (0.5, -4.5, -2.0, 10.5, 4.5, 2.0)
VOXEL = (1.0, 1.0, 1.0)


def _cells(mask):
    ys, xs = torch.nonzero(mask, as_tuple=True)
    return {(int(x) + 1, int(y) - 4) for x, y in zip(xs, ys)}


def test_cell_centers():
    centers = bev_cell_centers(RANGE, VOXEL)
    assert centers.shape == (9, 10, 2)
    assert centers[0, 0].tolist() == [1.0, -4.0]
    assert centers[8, 9].tolist() == [10.0, 4.0]
    # the tiny model's grid: ny = 76, nx = 72
    assert bev_cell_centers((2.0, -30.4, -3.0, 59.6, 30.4, 1.0),
                            (0.8, 0.8, 0.4)).shape == (76, 72, 2)


def test_rotated_square_is_a_diamond():
    """A 3 x 3 m square turned by 45 degrees around cell (5, 0) covers
    |dx| + |dy| < 3 / sqrt(2) = 2.12: the 13 cells with |dx| + |dy| <= 2
    (the next lattice points, |dx| + |dy| = 3, are far outside)."""
    boxes = LiDARInstance3DBoxes(
        torch.tensor([[5.0, 0.0, -1.0, 3.0, 3.0, 1.5, math.pi / 4]]))
    mask = inbox_bev_mask([boxes], RANGE, VOXEL)
    assert mask.shape == (1, 9, 10)
    expected = {(5 + dx, dy)
                for dx in range(-2, 3)
                for dy in range(-2, 3) if abs(dx) + abs(dy) <= 2}
    assert _cells(mask[0]) == expected


def test_heading_and_height():
    """A 4.5 m long, 0.6 m wide box heading along y covers |dy| < 2.25 on
    its x column; its height (far above the grid) plays no role."""
    boxes = LiDARInstance3DBoxes(
        torch.tensor([[3.0, 1.0, 10.0, 4.5, 0.6, 1.5, math.pi / 2]]))
    mask = inbox_bev_mask([boxes], RANGE, VOXEL)
    assert _cells(mask[0]) == {(3, y) for y in range(-1, 4)}


def test_batch_and_empty_sample():
    one = LiDARInstance3DBoxes(
        torch.tensor([[5.0, 0.0, -1.0, 0.5, 0.5, 1.5, 0.0]]))
    empty = LiDARInstance3DBoxes(torch.zeros(0, 7))
    mask = inbox_bev_mask([empty, one], RANGE, VOXEL)
    assert not mask[0].any()
    assert _cells(mask[1]) == {(5, 0)}


def test_matches_mmcv_points_in_boxes():
    """Random boxes against mmcv's CPU ``points_in_boxes`` on points placed
    at the boxes' height (it tests z too; our mask ignores it)."""
    generator = torch.Generator().manual_seed(0)
    num = 6
    boxes = torch.cat([
        torch.rand(num, 2, generator=generator) * torch.tensor([8.0, 6.0]) +
        torch.tensor([1.5, -3.0]),
        torch.zeros(num, 1),
        torch.rand(num, 2, generator=generator) * 3 + 0.3,
        torch.ones(num, 1),
        (torch.rand(num, 1, generator=generator) - 0.5) * 2 * math.pi,
    ], 1)
    centers = bev_cell_centers(RANGE, VOXEL).reshape(-1, 2)
    ours = points_in_bev_footprints(centers, boxes.double())
    points = torch.cat(
        [centers.float(), torch.full((len(centers), 1), 0.5)], 1)
    theirs = points_in_boxes_cpu(points[None], boxes[None])[0].any(1)
    assert ours.any() and torch.equal(ours, theirs.bool())


def test_camera_boxes_are_refused():
    boxes = CameraInstance3DBoxes(torch.zeros(1, 7))
    with pytest.raises(ValueError, match='LiDARInstance3DBoxes in the BEV'):
        inbox_bev_mask([boxes], RANGE, VOXEL)
