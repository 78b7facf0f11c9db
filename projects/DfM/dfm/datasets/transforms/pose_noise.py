"""Simulated ego-motion error, for evaluating DfM with an inexact pose and
for training pose refinement (``PoseFreeHead`` in ``'refine'`` mode).

KITTI's stored poses are measurably off: on the shared real pair the pose
re-estimated from the images differs from the stored one by ~0.12 deg and
~5.7 cm (``../shared/data/README.md``, ``tools/eval_real_pair_sweep.py``).
:class:`PerturbCur2Prev` composes every preceding frame's ``cur2prev`` with
a random rigid error of fixed magnitude, ``cur2prev <- noise @ cur2prev``:
a rotation of ``rotation_deg`` about a uniformly random axis and a
translation of ``translation`` metres in a uniformly random direction. The
exact pose is kept as ``cur2prev_exact`` (a flip mirrors both, see
``frame_geometry.py``), so a metric or a loss can compare against it.

Frames with ``pose_valid=False`` (identity placeholders) and
``static_camera`` samples (the current image standing in for the preceding
one: the motion is exactly the identity) are left unperturbed.
"""
from typing import Optional

import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from ...geometry import axis_angle_to_matrix

__all__ = ['PerturbCur2Prev', 'random_rigid_error']


def _unit_vectors(rng: np.random.Generator, num: int) -> np.ndarray:
    """``(num, 3)`` directions uniform on the sphere."""
    vec = rng.standard_normal((num, 3))
    norm = np.linalg.norm(vec, axis=1, keepdims=True)
    # a zero draw has probability 0; map it to the x axis all the same
    return np.where(norm > 1e-12, vec / np.maximum(norm, 1e-12),
                    np.array([1.0, 0.0, 0.0]))


def random_rigid_error(rng: np.random.Generator, num: int, rotation_deg: float,
                       translation: float) -> np.ndarray:
    """Random rigid transforms of fixed rotation angle and translation norm.

    Args:
        rng: random generator.
        num: how many.
        rotation_deg: rotation angle of each, degrees (about a uniformly
            random axis, Rodrigues' formula).
        translation: translation norm of each, metres (uniformly random
            direction).

    Returns:
        ``(num, 4, 4)`` float64 rigid transforms.
    """
    axis = _unit_vectors(rng, num)
    direction = _unit_vectors(rng, num)
    out = np.tile(np.eye(4), (num, 1, 1))
    out[:, :3, :3] = axis_angle_to_matrix(axis, np.deg2rad(rotation_deg))
    out[:, :3, 3] = translation * direction
    return out


@TRANSFORMS.register_module()
class PerturbCur2Prev(BaseTransform):
    """``cur2prev <- noise @ cur2prev`` with the exact pose kept as
    ``cur2prev_exact`` (module docstring).

    Required keys: ``cur2prev`` ``(N, 4, 4)``; optional ``pose_valid``
    ``(N,)``, ``static_camera``, ``sample_idx``. Added: ``cur2prev_exact``.
    Add ``cur2prev_exact`` to ``PackDfMInputs``' meta keys (it is among its
    defaults).

    Args:
        rotation_deg: rotation error of each perturbed frame, degrees
            (>= 0; KITTI-like: 0.13).
        translation: translation error of each perturbed frame, metres
            (>= 0; KITTI-like: 0.05).
        seed: with a seed, the error of a sample is a function of ``(seed,
            sample_idx)`` (reproducible evaluation); None draws a fresh error
            every call (training).
    """

    def __init__(self,
                 rotation_deg: float = 0.13,
                 translation: float = 0.05,
                 seed: Optional[int] = 0) -> None:
        if not (np.isfinite(rotation_deg) and rotation_deg >= 0):
            raise ValueError(
                f'rotation_deg must be finite and >= 0, got {rotation_deg}')
        if not (np.isfinite(translation) and translation >= 0):
            raise ValueError(
                f'translation must be finite and >= 0, got {translation}')
        if seed is not None and (not isinstance(seed, int) or seed < 0):
            raise ValueError(f'seed must be None or an int >= 0, got {seed!r}')
        self.rotation_deg = float(rotation_deg)
        self.translation = float(translation)
        self.seed = seed
        self._rng = np.random.default_rng()

    def _generator(self, results: dict) -> np.random.Generator:
        if self.seed is None:
            return self._rng
        if 'sample_idx' not in results:
            raise ValueError('PerturbCur2Prev with a seed needs the sample\'s '
                             '"sample_idx" (for a reproducible error)')
        return np.random.default_rng([self.seed, int(results['sample_idx'])])

    def transform(self, results: dict) -> dict:
        if 'cur2prev' not in results:
            raise ValueError('PerturbCur2Prev: results have no "cur2prev" '
                             '(load the frames with LoadMultiFrameImages)')
        if 'cur2prev_exact' in results:
            raise ValueError('PerturbCur2Prev: "cur2prev_exact" is already '
                             'set (the pose was perturbed twice)')
        cur2prev = np.asarray(results['cur2prev'], dtype=np.float64)
        if cur2prev.ndim != 3 or cur2prev.shape[1:] != (4, 4):
            raise ValueError('PerturbCur2Prev: cur2prev must be (N, 4, 4), '
                             f'got {cur2prev.shape}')
        num_prev = len(cur2prev)
        valid = np.asarray(
            results.get('pose_valid', np.ones(num_prev, bool)), dtype=bool)
        if valid.shape != (num_prev, ):
            raise ValueError(f'PerturbCur2Prev: pose_valid must be '
                             f'({num_prev},), got {valid.shape}')
        if bool(results.get('static_camera', False)):
            valid = np.zeros_like(valid)
        noise = random_rigid_error(
            self._generator(results), num_prev, self.rotation_deg,
            self.translation)
        results['cur2prev_exact'] = cur2prev
        results['cur2prev'] = np.where(valid[:, None, None], noise @ cur2prev,
                                       cur2prev)
        return results

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(rotation_deg={self.rotation_deg}'
                f', translation={self.translation}, seed={self.seed})')
