"""How far each predicted box is from the ground truth: a greedy matching
by score with its 3D IoU and centre error, and the absolute depth error on
the LiDAR pixels. These numbers are printed on the DfM pictures and written
to the per-frame JSON of the inferencer."""
from typing import Dict, List, Optional

import numpy as np
import torch
from mmdet3d.structures import CameraInstance3DBoxes

#: A prediction without an overlapping ground-truth box is matched to the
#: nearest one whose centre is at most this far (metres), with IoU 0.
MATCH_RADIUS_M = 4.0


def match_boxes(pred_boxes: CameraInstance3DBoxes,
                pred_scores: np.ndarray,
                gt_boxes: CameraInstance3DBoxes,
                match_radius: float = MATCH_RADIUS_M) -> Dict[str, np.ndarray]:
    """Match predictions to ground-truth boxes, one to one, greedily in
    descending score: each prediction takes the free ground-truth box of
    largest 3D IoU; without an overlapping one, the free box of nearest
    centre within ``match_radius`` (IoU 0); else none.

    Args:
        pred_boxes: ``(M, 7)`` predicted camera boxes.
        pred_scores: ``(M,)`` scores (the matching order).
        gt_boxes: ``(G, 7)`` ground-truth camera boxes.
        match_radius: metres.

    Returns:
        dict: ``gt_index`` ``(M,)`` int64 (-1: unmatched), ``iou_3d``
        ``(M,)`` and ``centre_error_m`` ``(M,)`` (distance of the gravity
        centres, metres; NaN when unmatched) of each prediction, and
        ``gt_matched`` ``(G,)`` bool.
    """
    pred_scores = np.asarray(pred_scores, dtype=np.float64).reshape(-1)
    num_pred, num_gt = len(pred_boxes), len(gt_boxes)
    if len(pred_scores) != num_pred:
        raise ValueError(f'{len(pred_scores)} scores for {num_pred} boxes')
    gt_index = np.full(num_pred, -1, dtype=np.int64)
    iou = np.zeros(num_pred)
    centre_error = np.full(num_pred, np.nan)
    gt_matched = np.zeros(num_gt, dtype=bool)
    if num_pred == 0 or num_gt == 0:
        return dict(
            gt_index=gt_index,
            iou_3d=iou,
            centre_error_m=centre_error,
            gt_matched=gt_matched)
    pred = CameraInstance3DBoxes(pred_boxes.tensor.detach().cpu().float())
    gt = CameraInstance3DBoxes(gt_boxes.tensor.detach().cpu().float())
    overlaps = CameraInstance3DBoxes.overlaps(pred, gt).numpy().astype(
        np.float64)  # (M, G)
    distances = torch.cdist(pred.gravity_center.double(),
                            gt.gravity_center.double()).numpy()  # (M, G)
    for i in np.argsort(-pred_scores, kind='stable'):
        free_iou = np.where(gt_matched, -1.0, overlaps[i])
        j = int(np.argmax(free_iou))
        if free_iou[j] <= 0:
            free_distance = np.where(gt_matched, np.inf, distances[i])
            j = int(np.argmin(free_distance))
            if free_distance[j] > match_radius:
                continue
        gt_index[i] = j
        iou[i] = max(overlaps[i, j], 0.0)
        centre_error[i] = distances[i, j]
        gt_matched[j] = True
    return dict(
        gt_index=gt_index,
        iou_3d=iou,
        centre_error_m=centre_error,
        gt_matched=gt_matched)


def depth_abs_error(
        pred_depth: np.ndarray, pred_valid: np.ndarray,
        lidar_depth: np.ndarray) -> Dict[str, Optional[np.ndarray]]:
    """Absolute error of a predicted depth map on the LiDAR pixels.

    Args:
        pred_depth: ``(H, W)`` predicted depth (metres).
        pred_valid: ``(H, W)`` bool: where the prediction exists.
        lidar_depth: ``(H, W)`` LiDAR depth, 0 where no point lands.

    Returns:
        dict: ``error`` ``(H, W)`` float32 ``|pred - lidar|`` (0 elsewhere),
        ``valid`` ``(H, W)`` bool (LiDAR pixels with a prediction),
        ``median_m`` (float, NaN without such pixels) and ``num_pixels``.
    """
    pred_depth = np.asarray(pred_depth, dtype=np.float32)
    lidar_depth = np.asarray(lidar_depth, dtype=np.float32)
    pred_valid = np.asarray(pred_valid, dtype=bool)
    if not pred_depth.shape == lidar_depth.shape == pred_valid.shape or \
            pred_depth.ndim != 2:
        raise ValueError(f'pred_depth {pred_depth.shape}, pred_valid '
                         f'{pred_valid.shape} and lidar_depth '
                         f'{lidar_depth.shape}: expected one (H, W)')
    valid = pred_valid & (lidar_depth > 0)
    error = np.where(valid, np.abs(pred_depth - lidar_depth), 0.0)
    return dict(
        error=error.astype(np.float32),
        valid=valid,
        median_m=float(np.median(error[valid]))
        if valid.any() else float('nan'),
        num_pixels=int(valid.sum()))


def match_tags(matches: Dict[str, np.ndarray]) -> List[str]:
    """``IoU 0.42 | 0.8 m`` (3D IoU and centre error) per matched
    prediction of :func:`match_boxes`, ``no GT`` for the others."""
    return [
        f'IoU {iou:.2f} | {error:.1f} m' if index >= 0 else 'no GT'
        for index, iou, error in zip(matches['gt_index'], matches['iou_3d'],
                                     matches['centre_error_m'])
    ]
