"""Evaluation helpers: a CPU stand-in for mmdet3d's CUDA-only KITTI rotated
overlaps (see :mod:`dfm.evaluation.cpu_rotate_iou`) and DfM's metrics (depth
errors, fusion weights, ego-motion errors)."""
from .cpu_rotate_iou import (cuda_rotate_iou_usable, install_cpu_rotate_iou,
                             rotate_iou_cpu_eval)
from .depth_metric import DfMDepthMetric
from .fusion_weight_metric import DfMFusionWeightMetric
from .pose_metric import DfMPoseMetric

__all__ = [
    'cuda_rotate_iou_usable', 'install_cpu_rotate_iou', 'rotate_iou_cpu_eval',
    'DfMDepthMetric', 'DfMFusionWeightMetric', 'DfMPoseMetric'
]
