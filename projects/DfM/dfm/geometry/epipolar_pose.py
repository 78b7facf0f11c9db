"""Relative camera pose from every feature match, scaled by the depth where
it is known (classical, no learning).

:func:`estimate_cur2prev_pnp` needs a depth behind each match it uses; with
a network's depth that is a trap: the matches gather on the most textured
surfaces (a far facade, a repeated window pattern), where a monocular depth
is least reliable, and PnP then explains their true, small image motion
with a wrong depth and a translation scaled by that error (README,
"Geometric pose from the model's depth"). :func:`estimate_cur2prev_epipolar`
separates what the matches tell from what the depth tells:

1. SIFT matches (:func:`~.pose_estimation.sift_matches`); the essential
   matrix with RANSAC on every match and ``cv2.recoverPose`` give the
   rotation and the direction of the translation, which need no depth;
2. the translation's length from the inliers that have a depth (only those
   where it is trusted: the caller leaves the rest <= 0): per point, the
   scale that reprojects it onto its preceding match (linear in the scale),
   the weighted median over the points;
3. a robust joint refinement (``scipy.optimize.least_squares``, Cauchy
   loss): the Sampson distances of every match and the reprojection errors
   of the depth-backed ones, in preceding pixels.

Frames: ``cam2img = [[K, k], [0, 1]]`` projects a camera point ``X`` to
``K (X + K^-1 k)``, so the matches constrain the optical-centre frames
``X + K^-1 k``; the estimate is mapped back to the ``cam`` to ``cam``
``cur2prev`` of ``projects/DfM/docs/conventions.md``.
"""
from typing import Dict, Optional, Tuple

import cv2
import numpy as np
import torch
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from .pose_estimation import (ArrayLike, PoseEstimationError, _depth_at,
                              _pinhole, check_pair_inputs, sift_matches)
from .projection import unproject_pixels
from .validation import check_rigid


def _normalized(uv: np.ndarray, mat_k: np.ndarray) -> np.ndarray:
    """``(M, 3)`` rays ``K^-1 [u, v, 1]`` of pixels ``(M, 2)``."""
    return np.linalg.solve(mat_k, np.c_[uv, np.ones(len(uv))].T).T


def _skew(vec: np.ndarray) -> np.ndarray:
    return np.array([[0., -vec[2], vec[1]], [vec[2], 0., -vec[0]],
                     [-vec[1], vec[0], 0.]])


def sampson_px(rot: np.ndarray, trans: np.ndarray, ray_cur: np.ndarray,
               ray_prev: np.ndarray, focal: float) -> np.ndarray:
    """Sampson distances ``(M,)`` (pixels, at focal length ``focal``) of
    ray pairs ``(M, 3)`` to the epipolar geometry of ``X_prev = rot X_cur +
    trans`` (optical-centre frames); 0 for a zero translation."""
    essential = _skew(trans) @ rot
    ex_cur = ray_cur @ essential.T
    ex_prev = ray_prev @ essential
    num = (ray_prev * ex_cur).sum(-1)
    den = np.sqrt(ex_cur[:, 0]**2 + ex_cur[:, 1]**2 + ex_prev[:, 0]**2 +
                  ex_prev[:, 1]**2)
    return focal * num / np.maximum(den, 1e-12)


def epipolar_inliers(cur2prev: ArrayLike, uv_cur: np.ndarray,
                     uv_prev: np.ndarray, cam2img: np.ndarray,
                     cam2img_prev: np.ndarray,
                     threshold_px: float) -> np.ndarray:
    """``(M,)`` bool: the matches within ``threshold_px`` Sampson distance
    of the epipolar geometry of a ``cur2prev`` (e.g. to check that a
    photometric refinement still agrees with the feature matches)."""
    pose = np.asarray(cur2prev, dtype=np.float64)
    k_cur, off_cur = _pinhole(cam2img, 'cam2img')
    k_prev, off_prev = _pinhole(cam2img_prev, 'cam2img_prev')
    rot = pose[:3, :3]
    trans = pose[:3, 3] + off_prev - rot @ off_cur
    dist = sampson_px(rot, trans, _normalized(uv_cur, k_cur),
                      _normalized(uv_prev, k_prev), k_prev[0, 0])
    return np.abs(dist) < threshold_px


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    order = np.argsort(values)
    cum = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cum, cum[-1] / 2)])


def _scale(rot: np.ndarray, direction: np.ndarray, points: np.ndarray,
           ray_prev: np.ndarray) -> float:
    """The translation length along ``direction`` that best reprojects the
    ``(P, 3)`` optical-frame points onto their preceding rays: per point
    and image axis ``s (x t_z - t_x) = Y_x - x Y_z`` with ``Y = rot X``,
    the median weighted by the squared coefficient."""
    rotated = points @ rot.T
    coef, rhs = [], []
    for axis in (0, 1):
        coef.append(ray_prev[:, axis] * direction[2] - direction[axis])
        rhs.append(rotated[:, axis] - ray_prev[:, axis] * rotated[:, 2])
    coef, rhs = np.concatenate(coef), np.concatenate(rhs)
    usable = np.abs(coef) > 1e-9
    if not usable.any():
        return 0.
    return _weighted_median(rhs[usable] / coef[usable], coef[usable]**2)


def estimate_cur2prev_epipolar(
        img_cur: np.ndarray,
        img_prev: np.ndarray,
        depth_map_cur: np.ndarray,
        cam2img: ArrayLike,
        cam2img_prev: Optional[ArrayLike] = None,
        num_features: int = 5000,
        ratio: float = 0.8,
        depth_radius: int = 2,
        depth_max_rel_range: float = 0.15,
        ransac_px: float = 2.0,
        min_inliers: int = 20,
        min_depth_points: int = 3) -> Tuple[np.ndarray, Dict]:
    """Estimate ``cur2prev`` from every match, scaled by the known depth
    (module docstring).

    Args:
        img_cur: ``(H, W)`` or ``(H, W, 3)`` uint8 current image.
        img_prev: ``(H', W')`` or ``(H', W', 3)`` uint8 preceding image.
        depth_map_cur: ``(H, W)`` current depth (third coordinate of
            ``cam2img @ X``), <= 0 where unknown or not trusted.
        cam2img: ``(4, 4)`` current projection (pinhole 3x3 part).
        cam2img_prev: ``(4, 4)`` preceding projection (default
            ``cam2img``).
        num_features: SIFT keypoints kept per image.
        ratio: Lowe's ratio-test threshold.
        depth_radius: half size of the depth look-up window (pixels).
        depth_max_rel_range: largest relative depth spread in that window.
        ransac_px: RANSAC threshold of the essential matrix and the scale
            of the refinement's Cauchy loss, in preceding pixels.
        min_inliers: fewer epipolar inliers raise.
        min_depth_points: fewer depth-backed inliers raise.

    Returns:
        tuple: ``cur2prev`` ``(4, 4)`` float64 and an info dict:
        ``num_keypoints`` (cur, prev), ``num_matches``, ``num_inliers``
        (epipolar, of the RANSAC step), ``num_depth_points`` (inliers with a
        depth), ``uv_cur``
        / ``uv_prev`` ``(M, 2)`` every match, ``inliers`` ``(M,)`` bool and
        ``scale_init`` (metres, step 2).

    Raises:
        PoseEstimationError: too few matches, epipolar inliers or
            depth-backed inliers, or a scale <= 0 (a ``ValueError``).
        ValueError: malformed images, depth map or projections.
    """
    gray_cur, gray_prev, depth_map, cam2img, cam2img_prev = \
        check_pair_inputs(img_cur, img_prev, depth_map_cur, cam2img,
                          cam2img_prev)
    k_cur, off_cur = _pinhole(cam2img, 'cam2img')
    k_prev, off_prev = _pinhole(cam2img_prev, 'cam2img_prev')
    if min_inliers < 5 or min_depth_points < 1:
        raise ValueError('expected min_inliers >= 5 and min_depth_points >= '
                         f'1, got {min_inliers}, {min_depth_points}')
    uv_cur, uv_prev, info = sift_matches(gray_cur, gray_prev, num_features,
                                         ratio)
    info.update(uv_cur=uv_cur, uv_prev=uv_prev)
    if len(uv_cur) < min_inliers:
        raise PoseEstimationError(
            f'only {len(uv_cur)} image matches (keypoints '
            f'{info["num_keypoints"]}); need at least '
            f'min_inliers={min_inliers}')
    ray_cur, ray_prev = _normalized(uv_cur,
                                    k_cur), _normalized(uv_prev, k_prev)
    focal = float(k_prev[0, 0])
    essential, mask = cv2.findEssentialMat(
        ray_cur[:, :2],
        ray_prev[:, :2],
        np.eye(3),
        method=cv2.RANSAC,
        prob=0.9999,
        threshold=ransac_px / focal)
    inliers = np.zeros(len(uv_cur), dtype=bool)
    if essential is not None and essential.shape == (3, 3):
        _, rot, direction, mask = cv2.recoverPose(
            essential, ray_cur[:, :2], ray_prev[:, :2], np.eye(3), mask=mask)
        inliers = mask.ravel() > 0
    info['num_inliers'] = int(inliers.sum())
    info['inliers'] = inliers
    if inliers.sum() < min_inliers:
        raise PoseEstimationError(
            f'the essential matrix has {int(inliers.sum())} inliers among '
            f'{len(uv_cur)} matches (threshold {ransac_px} px); need at '
            f'least min_inliers={min_inliers}')
    depth = _depth_at(depth_map, uv_cur, depth_radius, depth_max_rel_range)
    backed = depth > 0
    info['num_depth_points'] = int((inliers & backed).sum())
    if info['num_depth_points'] < min_depth_points:
        raise PoseEstimationError(
            f'{info["num_depth_points"]} epipolar inliers have a depth; need '
            f'at least min_depth_points={min_depth_points}')
    points = unproject_pixels(
        torch.from_numpy(uv_cur[backed]), torch.from_numpy(depth[backed]),
        torch.from_numpy(cam2img)).numpy() + off_cur
    direction = direction.ravel()
    scale = _scale(rot, direction, points[inliers[backed]],
                   ray_prev[inliers & backed])
    info['scale_init'] = scale
    if not scale > 0:
        raise PoseEstimationError(
            f'the depth-backed inliers give a translation length of '
            f'{scale:.3g} m along the epipolar direction; expected > 0')

    obs_prev = uv_prev[backed]

    def residuals(params: np.ndarray) -> np.ndarray:
        rot_p = Rotation.from_rotvec(params[:3]).as_matrix()
        sampson = sampson_px(rot_p, params[3:], ray_cur, ray_prev, focal)
        proj = (points @ rot_p.T + params[3:]) @ k_prev.T
        reproj = proj[:, :2] / np.maximum(proj[:, 2:], 1e-6) - obs_prev
        return np.concatenate([sampson, reproj.ravel()])

    start = np.concatenate(
        [Rotation.from_matrix(rot).as_rotvec(), scale * direction])
    # every match and every depth-backed one, under a redescending (Cauchy)
    # loss: a soft L1 still lets the independently moving objects pull the
    # pose (0.43 deg off from the exact pose on a synthetic pair, 0.012 deg
    # with Cauchy)
    params = least_squares(
        residuals, start, loss='cauchy', f_scale=ransac_px).x
    cur2prev = np.eye(4)
    cur2prev[:3, :3] = Rotation.from_rotvec(params[:3]).as_matrix()
    # optical-centre frames back to cam: X_opt = X + K^-1 k
    cur2prev[:3, 3] = params[3:] - off_prev + cur2prev[:3, :3] @ off_cur
    check_rigid(cur2prev, 'estimated cur2prev')
    return cur2prev, info
