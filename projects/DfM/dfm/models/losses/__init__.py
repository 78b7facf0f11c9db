"""Losses of DfM."""
from .rotated_iou import (DfMRotatedIoU3DLoss, dfm_rotated_iou_3d_loss,
                          diff_rotated_iou_2d, diff_rotated_iou_3d)

__all__ = [
    'DfMRotatedIoU3DLoss', 'diff_rotated_iou_2d', 'diff_rotated_iou_3d',
    'dfm_rotated_iou_3d_loss'
]
