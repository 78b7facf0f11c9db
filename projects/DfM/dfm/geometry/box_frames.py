"""3D boxes between the camera frame and DfM's BEV frame, and their image
boxes.

The BEV frame (x forward, y left, z up) is a pure rotation of the camera
frame (x right, y down, z forward): ``cam = BEV2CAM @ bev``. The anchor head
works on ``LiDARInstance3DBoxes`` of the BEV frame; the datasets and the
metric use ``CameraInstance3DBoxes``. See ``projects/DfM/docs/conventions.md``.
"""
from typing import Tuple

import torch
from mmdet3d.structures import (Box3DMode, CameraInstance3DBoxes,
                                LiDARInstance3DBoxes)
from torch import Tensor

from .projection import project_points

# Maps BEV-frame points to camera points: cam = BEV2CAM @ bev.
BEV2CAM = (
    (0., -1., 0., 0.),
    (0., 0., -1., 0.),
    (1., 0., 0., 0.),
    (0., 0., 0., 1.),
)

# Corners nearer than this (metres of depth) make a 3D box's image
# projection unbounded; such boxes give no 2D target.
MIN_CORNER_DEPTH = 0.1


def cam_boxes_to_bev(boxes: CameraInstance3DBoxes) -> LiDARInstance3DBoxes:
    """Camera boxes -> ``LiDARInstance3DBoxes`` of the BEV frame.

    The conversion is exact (a rotation): the boxes have the same corners.

    Args:
        boxes (CameraInstance3DBoxes): (M, 7) camera boxes.

    Returns:
        LiDARInstance3DBoxes: (M, 7) boxes in the BEV frame.
    """
    if not isinstance(boxes, CameraInstance3DBoxes):
        raise ValueError('expected CameraInstance3DBoxes (box_type_3d='
                         f'"Camera"), got {type(boxes).__name__}')
    cam2bev = boxes.tensor.new_tensor(BEV2CAM)[:3, :3].T
    return boxes.convert_to(Box3DMode.LIDAR, rt_mat=cam2bev)


def bev_boxes_to_cam(boxes: LiDARInstance3DBoxes) -> CameraInstance3DBoxes:
    """``LiDARInstance3DBoxes`` of the BEV frame -> camera boxes (the inverse
    of :func:`cam_boxes_to_bev`)."""
    if not isinstance(boxes, LiDARInstance3DBoxes):
        raise ValueError('expected LiDARInstance3DBoxes in the BEV frame, '
                         f'got {type(boxes).__name__}')
    bev2cam = boxes.tensor.new_tensor(BEV2CAM)[:3, :3]
    return boxes.convert_to(Box3DMode.CAM, rt_mat=bev2cam)


def boxes_3d_to_2d(corners: Tensor, cam2img: Tensor,
                   img_shape: Tensor) -> Tuple[Tensor, Tensor]:
    """Image boxes of 3D boxes: the projected corners' extent, clipped.

    Args:
        corners (Tensor): (M, 8, 3) camera-frame corners.
        cam2img (Tensor): (M, 4, 4) projection of each box's image.
        img_shape (Tensor): (M, 2) ``(H, W)`` of each box's image.

    Returns:
        tuple: ``(x1, y1, x2, y2)`` boxes (M, 4) clipped to the pixel-centre
        range ``[0, W - 1] x [0, H - 1]``, and a (M,) bool mask of the usable
        ones: every corner at depth >= ``MIN_CORNER_DEPTH`` and a positive
        area after clipping.
    """
    if corners.dim() != 3 or corners.shape[1:] != (8, 3):
        raise ValueError(f'corners: expected (M, 8, 3), got '
                         f'{tuple(corners.shape)}')
    num = corners.shape[0]
    if cam2img.shape != (num, 4, 4) or img_shape.shape != (num, 2):
        raise ValueError(f'cam2img {tuple(cam2img.shape)} and img_shape '
                         f'{tuple(img_shape.shape)} must be ({num}, 4, 4) '
                         f'and ({num}, 2)')
    uv, depth = project_points(
        corners.double(), cam2img.double(), eps=MIN_CORNER_DEPTH)
    in_front = (depth >= MIN_CORNER_DEPTH).all(dim=1)
    upper = (img_shape.double().flip(-1) - 1)[:, None]
    uv = torch.minimum(uv.clamp(min=0), upper)
    boxes = torch.cat([uv.amin(dim=1), uv.amax(dim=1)], dim=1)
    positive = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
    return boxes.to(corners.dtype), in_front & positive
