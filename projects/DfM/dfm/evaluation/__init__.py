"""Evaluation helpers: a CPU stand-in for mmdet3d's CUDA-only KITTI rotated
overlaps (see :mod:`dfm.evaluation.cpu_rotate_iou`)."""
from .cpu_rotate_iou import (cuda_rotate_iou_usable, install_cpu_rotate_iou,
                             rotate_iou_cpu_eval)
from .depth_metric import DfMDepthMetric

__all__ = [
    'cuda_rotate_iou_usable', 'install_cpu_rotate_iou', 'rotate_iou_cpu_eval',
    'DfMDepthMetric'
]
