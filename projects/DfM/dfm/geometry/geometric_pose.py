"""Geometric ego-motion at test time, with no learned pose head:
``cur2prev`` from two images and a depth map of the current frame (LiDAR,
or the model's own predicted depth).

:func:`estimate_cur2prev_geometric`:

1. a static pair (identical images) gives the identity, with a warning;
2. a pose from feature matches (``features``):
   :func:`~dfm.geometry.estimate_cur2prev_pnp` (``'pnp'``: SIFT matches
   lifted with the depth, PnP with RANSAC, Levenberg-Marquardt on the
   inliers; for a depth trusted everywhere, e.g. LiDAR) or
   :func:`~dfm.geometry.estimate_cur2prev_epipolar` (``'epipolar'``: the
   rotation and direction from every match, the length from the
   depth-backed ones; for a depth trusted only in places, e.g. a network's
   confident pixels);
3. :func:`~dfm.geometry.refine_cur2prev_photometric`: direct photometric
   alignment from that pose, coarse to fine. With an initial pose (a given,
   noisy ``cur2prev``), it is refined too and the lower final photometric
   cost wins; then a failed feature estimate is no error. A refined pose
   that keeps fewer than ``refine_min_inlier_ratio`` of its start's
   feature matches within ``refine_check_px`` of its epipolar geometry
   (the alignment followed an independently moving object) is rejected:
   that candidate stays at its start.

Failure (too few matches or inliers and no initial pose): a
:class:`~dfm.geometry.PoseEstimationError` with PnP's one-line reason, or,
with ``on_failure='identity'``, the identity with a warning and
``info['source'] == 'fallback'`` (a caller that would rather run on than
stop, e.g. over a long video, opts into it; the pose is then no estimate).
"""
import logging
from typing import Callable, Dict, Optional, Tuple

import numpy as np
from mmengine.logging import print_log

from .direct_alignment import ArrayLike, refine_cur2prev_photometric
from .epipolar_pose import epipolar_inliers, estimate_cur2prev_epipolar
from .pose_estimation import PoseEstimationError, estimate_cur2prev_pnp
from .validation import check_rigid

_NAME = 'estimate_cur2prev_geometric'
_ON_FAILURE = ('raise', 'identity')
#: the feature-based estimators of ``features``
FEATURE_ESTIMATORS = dict(
    pnp=estimate_cur2prev_pnp, epipolar=estimate_cur2prev_epipolar)
_DISPLAY = dict(pnp='PnP', epipolar='the epipolar estimate')


def _check_inputs(img_cur: np.ndarray, img_prev: np.ndarray,
                  depth_cur: ArrayLike) -> np.ndarray:
    for name, img in (('img_cur', img_cur), ('img_prev', img_prev)):
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or \
                img.ndim not in (2, 3):
            raise ValueError(
                f'{_NAME}: {name}: expected a uint8 (H, W) or (H, W, 3) '
                f'array, got {getattr(img, "dtype", type(img).__name__)} '
                f'{getattr(img, "shape", "")}')
    if img_cur.ndim != img_prev.ndim:
        raise ValueError(f'{_NAME}: img_cur {img_cur.shape} and img_prev '
                         f'{img_prev.shape}: expected the same channels')
    depth = np.asarray(
        depth_cur.detach().cpu().numpy()
        if hasattr(depth_cur, 'detach') else depth_cur,
        dtype=np.float64)
    if depth.shape != img_cur.shape[:2]:
        raise ValueError(f'{_NAME}: depth_cur: expected the current image '
                         f'size {img_cur.shape[:2]}, got {depth.shape}')
    if not np.isfinite(depth).all():
        raise ValueError(f'{_NAME}: depth_cur: contains non-finite values')
    return depth


def _warn(message: str) -> None:
    print_log(f'{_NAME}: {message}', logger='current', level=logging.WARNING)


def estimate_cur2prev_geometric(
        img_cur: np.ndarray,
        img_prev: np.ndarray,
        depth_cur: ArrayLike,
        cam2img: ArrayLike,
        cam2img_prev: Optional[ArrayLike] = None,
        init_cur2prev: Optional[ArrayLike] = None,
        refine: bool = True,
        on_failure: str = 'raise',
        features: str = 'pnp',
        features_cfg: Optional[dict] = None,
        refine_cfg: Optional[dict] = None,
        refine_check_px: float = 1.0,
        refine_min_inlier_ratio: float = 0.95) -> Tuple[np.ndarray, Dict]:
    """Estimate ``cur2prev`` by PnP and direct alignment (module docstring).

    Args:
        img_cur: ``(H, W)`` or ``(H, W, 3)`` uint8 current image.
        img_prev: preceding image, the same channels in the same order.
        depth_cur: ``(H, W)`` current depth (third coordinate of
            ``cam2img @ X``), <= 0 where unknown; sparse (LiDAR) or dense.
        cam2img: ``(4, 4)`` current projection.
        cam2img_prev: ``(4, 4)`` preceding projection (default
            ``cam2img``).
        init_cur2prev: optional ``(4, 4)`` rigid pose to refine as well
            (e.g. a given, noisy one).
        refine: run the photometric refinement.
        on_failure: ``'raise'`` or ``'identity'`` (module docstring).
        features: ``'pnp'`` or ``'epipolar'`` (module docstring).
        features_cfg: keyword arguments of that estimator.
        refine_cfg: keyword arguments of :func:`refine_cur2prev_photometric`.
        refine_check_px: Sampson distance (pixels) of a match consistent
            with a refined pose.
        refine_min_inlier_ratio: a refined pose keeping fewer consistent
            matches than this fraction of its start's is rejected; 0
            accepts every refinement.

    Returns:
        tuple: ``cur2prev`` ``(4, 4)`` float64 and an info dict: ``source``
        (``'static'``, ``features``, ``'init'`` or ``'fallback'``: where the
        returned pose started), ``features`` (the feature estimator's info,
        or None), ``features_error`` (the reason it failed, or None) and,
        with ``refine``, ``candidates``: per starting pose (``features``,
        ``'init'``), the refinement's info with ``start`` and ``cur2prev``,
        the pose before and after it (equal when the refinement was
        rejected), and ``accepted``.

    Raises:
        PoseEstimationError: the feature estimate failed, no initial pose
            and ``on_failure='raise'``.
        ValueError: malformed input (one line).
    """
    if on_failure not in _ON_FAILURE:
        raise ValueError(f'{_NAME}: on_failure must be one of {_ON_FAILURE},'
                         f' got {on_failure!r}')
    if features not in FEATURE_ESTIMATORS:
        raise ValueError(f'{_NAME}: features must be one of '
                         f'{tuple(FEATURE_ESTIMATORS)}, got {features!r}')
    depth = _check_inputs(img_cur, img_prev, depth_cur)
    if init_cur2prev is not None:
        init_cur2prev = np.asarray(
            init_cur2prev.detach().cpu().numpy() if hasattr(
                init_cur2prev, 'detach') else init_cur2prev,
            dtype=np.float64)
        if init_cur2prev.shape != (4, 4):
            raise ValueError(f'{_NAME}: init_cur2prev: expected (4, 4), got '
                             f'{init_cur2prev.shape}')
        check_rigid(init_cur2prev, f'{_NAME}: init_cur2prev')
    info = dict(features=None, features_error=None)
    if img_cur.shape == img_prev.shape and np.array_equal(img_cur, img_prev):
        _warn('the two images are identical (a static camera): returning '
              'the identity')
        return np.eye(4), dict(info, source='static')
    starts = {}
    try:
        starts[features], info['features'] = FEATURE_ESTIMATORS[features](
            img_cur, img_prev, depth, cam2img, cam2img_prev, **(features_cfg
                                                                or {}))
    except PoseEstimationError as err:
        info['features_error'] = str(err)
        if init_cur2prev is None and on_failure == 'raise':
            raise PoseEstimationError(f'{_NAME}: {err}') from None
        _warn(f'{_DISPLAY[features]} failed ({err}); ' +
              ('refining the initial pose only' if init_cur2prev is not None
               else 'returning the identity (on_failure=identity)'))
    if init_cur2prev is not None:
        starts['init'] = init_cur2prev
    if not starts:
        return np.eye(4), dict(info, source='fallback')
    if not refine:
        source = features if features in starts else 'init'
        return starts[source], dict(info, source=source)
    consistent = _consistency(info['features'], cam2img, cam2img_prev,
                              refine_check_px)
    candidates = {}
    for name, pose in starts.items():
        refined, res = refine_cur2prev_photometric(img_cur, img_prev, depth,
                                                   cam2img, pose, cam2img_prev,
                                                   **(refine_cfg or {}))
        accepted = consistent(refined) >= refine_min_inlier_ratio * \
            consistent(pose)
        if not accepted:
            refined, res = pose, dict(res, cost_final=res['cost_initial'])
        candidates[name] = dict(
            res, start=pose, cur2prev=refined, accepted=accepted)
    source = min(candidates, key=lambda name: candidates[name]['cost_final'])
    return candidates[source]['cur2prev'], dict(
        info, source=source, candidates=candidates)


def _consistency(features_info: Optional[dict], cam2img: ArrayLike,
                 cam2img_prev: Optional[ArrayLike],
                 threshold_px: float) -> Callable[[np.ndarray], int]:
    """``pose -> number of feature matches within threshold_px of its
    epipolar geometry`` (always 0 without matches: every refinement is
    accepted)."""
    if features_info is None or not len(features_info.get('uv_cur', ())):
        return lambda pose: 0
    proj = np.asarray(
        cam2img.detach().cpu().numpy()
        if hasattr(cam2img, 'detach') else cam2img,
        dtype=np.float64)
    proj_prev = proj if cam2img_prev is None else np.asarray(
        cam2img_prev.detach().cpu().numpy()
        if hasattr(cam2img_prev, 'detach') else cam2img_prev,
        dtype=np.float64)
    uv_cur, uv_prev = features_info['uv_cur'], features_info['uv_prev']
    return lambda pose: int(
        epipolar_inliers(pose, uv_cur, uv_prev, proj, proj_prev, threshold_px).
        sum())
