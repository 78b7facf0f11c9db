"""The pose-supervised L1 loss of :class:`~.pose_head.PoseFreeHead`."""
import math
from typing import Dict, Optional

import torch
from torch import Tensor

from ...geometry import (matrix_to_euler, matrix_to_quaternion,
                         normalize_quaternion, quaternion_multiply)


def weighted_mean(values: Tensor, weight: Tensor) -> Tensor:
    """Mean of ``values`` over ``weight`` (same shape); 0 for no weight."""
    weight = weight.to(values.dtype)
    return (values * weight).sum() / weight.sum().clamp_min(1)


def final_rotation_param(pred: Dict[str, Tensor], cur2prev_pred: Tensor,
                         given: Optional[Tensor], rotation: str,
                         mode: str) -> Tensor:
    """Unit quaternion ``(B, N, 4)`` (or Euler angles ``(B, N, 3)``) of the
    final rotation: the prediction, composed with the given pose in
    ``'refine'`` mode."""
    param = pred['rotation'].double()
    if rotation == 'quaternion':
        quat = normalize_quaternion(param)
        if mode == 'refine':
            quat = quaternion_multiply(
                quat, matrix_to_quaternion(given[..., :3, :3]))
        return quat
    if mode == 'refine':
        return matrix_to_euler(cur2prev_pred[..., :3, :3])
    return param


def pose_l1_loss(pred: Dict[str, Tensor], cur2prev_pred: Tensor,
                 gt_cur2prev: Tensor, given: Optional[Tensor], weight: Tensor,
                 cfg: dict, rotation: str, mode: str) -> Dict[str, Tensor]:
    """``loss_pose_translation`` (L1 of the translation) and
    ``loss_pose_rotation`` (L1 of the unit quaternion, the smaller of ``|q -
    q*|`` and ``|q + q*|``; in Euler mode of the angles, differences wrapped
    to ``(-pi, pi]``), averaged over the frames of ``weight`` ``(B, N)``.

    Args:
        pred: the head's raw output (``translation``, ``rotation``).
        cur2prev_pred: ``(B, N, 4, 4)`` decoded final pose.
        gt_cur2prev: ``(B, N, 4, 4)`` target pose.
        given: ``(B, N, 4, 4)`` given pose (``'refine'``) or None.
        weight: ``(B, N)`` bool frames with a target.
        cfg: ``translation_weight`` and ``rotation_weight``.
        rotation: ``'quaternion'`` or ``'euler'``.
        mode: ``'pose_free'`` or ``'refine'``.

    Returns:
        dict: the two losses, in the dtype of the prediction.
    """
    trans_err = (cur2prev_pred[..., :3, 3] -
                 gt_cur2prev[..., :3, 3]).abs().sum(dim=-1)
    final = final_rotation_param(pred, cur2prev_pred, given, rotation, mode)
    gt_rot = gt_cur2prev[..., :3, :3]
    if rotation == 'quaternion':
        target = matrix_to_quaternion(gt_rot)
        rot_err = torch.minimum((final - target).abs().sum(dim=-1),
                                (final + target).abs().sum(dim=-1))
    else:
        diff = final - matrix_to_euler(gt_rot)
        # wrap to (-pi, pi]: the same rotation, whatever its branch
        diff = diff - 2 * math.pi * torch.round(diff / (2 * math.pi))
        rot_err = diff.abs().sum(dim=-1)
    dtype = pred['translation'].dtype
    return dict(
        loss_pose_translation=cfg['translation_weight'] *
        weighted_mean(trans_err, weight).to(dtype),
        loss_pose_rotation=cfg['rotation_weight'] *
        weighted_mean(rot_err, weight).to(dtype))
