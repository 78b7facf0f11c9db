"""Errors of the ego-motion predicted by pose-free / pose-refining DfM
models (the paper's §4.4) or estimated by ``DfMDetector``'s
``pose_source='geometric'``: translation and rotation errors of
``pred_cur2prev`` against the exact ``cur2prev``."""
import logging
from typing import Dict, List, Optional, Sequence

import numpy as np
from mmdet3d.registry import METRICS
from mmengine.evaluator import BaseMetric
from mmengine.logging import print_log

from ..geometry import check_rigid, rotation_angle_deg
from .depth_metric import _as_numpy

_NAME = 'DfMPoseMetric'


def _poses(value, name: str) -> np.ndarray:
    """``(N, 4, 4)`` float64 array of a tensor or array field."""
    if isinstance(value, (list, tuple)):
        value = np.asarray(value)
    poses = _as_numpy(value, f'{_NAME}: {name}',
                      '(N, 4, 4)').astype(np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f'{_NAME}: {name} must be (N, 4, 4), got shape '
                         f'{poses.shape}')
    return poses


def _nearest_rotation(rot: np.ndarray) -> np.ndarray:
    """``(M, 3, 3)`` nearest rotations (SVD, float64) of near-rotations."""
    left, _, right = np.linalg.svd(rot)
    return left @ right


def pose_errors(pred: np.ndarray, target: np.ndarray) -> Dict[str, np.ndarray]:
    """Per-frame errors of rigid transforms.

    The rotations are first projected onto the nearest rotation in float64:
    the angle is the arccos of ``(trace - 1) / 2``, which near zero turns
    the rounding of a float32 rotation (``|R^T R - I| ~ 1e-7``) into up to
    ~0.016 deg of spurious error.

    Args:
        pred: ``(M, 4, 4)`` estimated rigid transforms.
        target: ``(M, 4, 4)`` reference rigid transforms.

    Returns:
        dict: ``trans`` ``(M,)`` norm of the translation difference (the
        transforms' length unit) and ``rot`` ``(M,)`` geodesic angle of
        ``R_pred^T R_target`` in degrees.
    """
    trans = np.linalg.norm(pred[:, :3, 3] - target[:, :3, 3], axis=-1)
    rot = rotation_angle_deg(
        np.swapaxes(_nearest_rotation(pred[:, :3, :3]), -1, -2)
        @ _nearest_rotation(target[:, :3, :3]))
    return dict(trans=trans, rot=rot)


@METRICS.register_module()
class DfMPoseMetric(BaseMetric):
    """Ego-motion errors aggregated over all evaluated frames.

    Per sample it reads, from the (dict-converted) data sample:

    - ``pred_cur2prev``: ``(N, 4, 4)`` predicted current -> preceding camera
      transforms, in the (augmented) frame of the metainfo ``cur2prev``
      (a pose head's, or the geometric pose source's),
    - optional ``pred_pose_source``: per frame the geometric estimator's
      start (``'pnp'`` or ``'epipolar'``, ``'init'``, ``'static'``,
      ``'fallback'``): frames it failed on (the identity) are counted in
      ``num_fallback_frames``,
    - the target: metainfo ``cur2prev_exact`` ``(N, 4, 4)`` when present (a
      pose-noise transform keeps the exact pose there before perturbing
      ``cur2prev``), else metainfo ``cur2prev``,
    - metainfo ``pose_valid`` ``(N,)`` bool (all True when absent): frames
      with False have no target and are skipped,
    - metainfo ``static_camera``: such samples (the current frame standing
      in for a missing preceding one, identity motion) are skipped.

    Every evaluated frame enters once; reported (prefix ``pose/``):

    - ``trans_err_{mean,median}``: ``|t_pred - t_target|``, metres,
    - ``rot_err_{mean,median}``: angle of ``R_pred^T R_target``, degrees
      (``dfm.geometry.rotation_angle_deg``, arccos of the clipped cosine,
      of the rotations projected onto SO(3) in float64, see
      ``pose_errors``),
    - ``num_frames``, and with ``pred_pose_source``
      ``num_fallback_frames`` (evaluated frames, counted in the errors),
    - ``motion_trans_mean`` (m) and ``motion_rot_mean`` (deg): the mean size
      of the target motion (translation norm, rotation angle) over the same
      frames, and ``trans_err_ratio``: ``trans_err_mean / motion_trans_mean``
      (the translation error relative to the motion),
    - ``moving_num_frames``, ``moving_trans_err_rel_median`` and
      ``moving_rot_err_median``: over the frames whose target translation
      is at least ``min_motion_m`` (a stopped car's identity is easy, and
      its relative error undefined), the median of ``|t_pred - t_target| /
      |t_target|`` per frame and of the rotation error (deg),
    - ``given_trans_err_{mean,median}``, ``given_rot_err_{mean,median}``,
      ``given_num_frames``: the same errors of the given (noisy) metainfo
      ``cur2prev`` against ``cur2prev_exact``, over the evaluated frames of
      the samples that carry ``cur2prev_exact``; reported only when at least
      one processed sample carries it.

    An empty set gives ``nan`` for its errors, with a warning. Predicted and
    target poses of the evaluated frames must be rigid
    (``dfm.geometry.check_rigid``).

    Args:
        min_motion_m: the smallest target translation (m) of a frame in
            the ``moving_*`` figures. Defaults to 0.5.
        collect_device: ``'cpu'`` or ``'gpu'``, for distributed collection.
        prefix: metric name prefix (default ``'pose'``).
    """
    default_prefix = 'pose'

    def __init__(self,
                 min_motion_m: float = 0.5,
                 collect_device: str = 'cpu',
                 prefix: Optional[str] = None) -> None:
        super().__init__(collect_device=collect_device, prefix=prefix)
        if not min_motion_m > 0:
            raise ValueError(f'{_NAME}: min_motion_m must be > 0, got '
                             f'{min_motion_m!r}')
        self.min_motion_m = float(min_motion_m)

    def process(self, data_batch: dict, data_samples: Sequence[dict]) -> None:
        """Store the per-frame errors of each sample of the batch."""
        for sample in data_samples:
            for key in ('pred_cur2prev', 'cur2prev', 'static_camera'):
                if key not in sample:
                    raise ValueError(
                        f'{_NAME}: data sample has no {key!r} field (has '
                        f'{sorted(sample)}); pred_cur2prev comes from a '
                        "DfMDetector with a pose_head or pose_source="
                        "'geometric'")
            pred = _poses(sample['pred_cur2prev'], 'pred_cur2prev')
            given = _poses(sample['cur2prev'], 'cur2prev')
            has_exact = 'cur2prev_exact' in sample
            target = _poses(sample['cur2prev_exact'],
                            'cur2prev_exact') if has_exact else given
            if pred.shape != given.shape or target.shape != given.shape:
                raise ValueError(
                    f'{_NAME}: pred_cur2prev, cur2prev and cur2prev_exact '
                    'must have one (N, 4, 4) shape, got '
                    f'{pred.shape}, {given.shape}, {target.shape}')
            valid = np.asarray(
                sample.get('pose_valid', np.ones(len(given), dtype=bool)))
            if valid.dtype != np.bool_ or valid.shape != (len(given), ):
                raise ValueError(
                    f'{_NAME}: pose_valid must be a ({len(given)},) bool '
                    f'array, got {valid.dtype} {valid.shape}')
            if bool(sample['static_camera']):
                valid = np.zeros_like(valid)
            pred, given, target = pred[valid], given[valid], target[valid]
            fallback = None
            if 'pred_pose_source' in sample:
                fallback = int((np.asarray(
                    sample['pred_pose_source'])[valid] == 'fallback').sum())
            check_rigid(pred, f'{_NAME}: pred_cur2prev')
            check_rigid(
                target,
                f'{_NAME}: ' + ('cur2prev_exact' if has_exact else 'cur2prev'))
            result = dict(
                pred=pose_errors(pred, target),
                given=None,
                fallback=fallback,
                motion_trans=np.linalg.norm(target[:, :3, 3], axis=-1),
                motion_rot=rotation_angle_deg(
                    _nearest_rotation(target[:, :3, :3])))
            if has_exact:
                check_rigid(given, f'{_NAME}: cur2prev')
                result['given'] = pose_errors(given, target)
            self.results.append(result)

    @staticmethod
    def _summary(errors: List[Dict[str, np.ndarray]],
                 name: str) -> Dict[str, float]:
        trans = np.concatenate([e['trans'] for e in errors] + [np.zeros(0)])
        rot = np.concatenate([e['rot'] for e in errors] + [np.zeros(0)])
        prefix = '' if name == 'pred' else f'{name}_'
        out = {f'{prefix}num_frames': int(trans.size)}
        if trans.size == 0:
            print_log(
                f'{_NAME}: no evaluated frame for the {name} pose errors; '
                'they are nan',
                logger='current',
                level=logging.WARNING)
        for key, values in (('trans', trans), ('rot', rot)):
            for stat, fn in (('mean', np.mean), ('median', np.median)):
                out[f'{prefix}{key}_err_{stat}'] = float(
                    fn(values)) if values.size else float('nan')
        return out

    def _moving(self, results: List[dict]) -> Dict[str, float]:
        """The ``moving_*`` figures (class docstring)."""
        trans, rot, motion = (
            np.concatenate([
                r['pred'][k] if k != 'motion' else r['motion_trans']
                for r in results
            ] + [np.zeros(0)]) for k in ('trans', 'rot', 'motion'))
        moving = motion >= self.min_motion_m
        out = dict(moving_num_frames=int(moving.sum()))
        if not moving.any():
            return dict(
                out,
                moving_trans_err_rel_median=float('nan'),
                moving_rot_err_median=float('nan'))
        return dict(
            out,
            moving_trans_err_rel_median=float(
                np.median(trans[moving] / motion[moving])),
            moving_rot_err_median=float(np.median(rot[moving])))

    def compute_metrics(self, results: List[dict]) -> Dict[str, float]:
        """Means and medians over all stored frames."""
        metrics = self._summary([r['pred'] for r in results], 'pred')
        for key in ('motion_trans', 'motion_rot'):
            values = np.concatenate([r[key] for r in results] + [np.zeros(0)])
            metrics[f'{key}_mean'] = float(
                values.mean()) if values.size else float('nan')
        metrics['trans_err_ratio'] = metrics['trans_err_mean'] / \
            metrics['motion_trans_mean'] if metrics['motion_trans_mean'] > 0 \
            else float('nan')
        metrics.update(self._moving(results))
        fallback = [r['fallback'] for r in results]
        if any(n is not None for n in fallback):
            metrics['num_fallback_frames'] = int(
                sum(n for n in fallback if n is not None))
        given = [r['given'] for r in results if r['given'] is not None]
        if given:
            metrics.update(self._summary(given, 'given'))
        return metrics
