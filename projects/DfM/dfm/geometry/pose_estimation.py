"""Relative camera pose from images and a LiDAR depth map (classical, no
learning).

:func:`estimate_cur2prev_pnp` matches SIFT keypoints between the current and
a preceding image, lifts the current keypoints to 3D with the LiDAR depth
around them, and solves PnP (RANSAC, then Levenberg-Marquardt on the
inliers) against the preceding keypoints. The result is the metric
``cur2prev`` of ``projects/DfM/docs/conventions.md``. KITTI's stored poses
are a few pixels off at full resolution (``../shared/data/README.md``); this
re-estimate makes a classical plane sweep find the LiDAR depth far more
often (``tests/test_geometry/test_real_pair_sweep.py``).

:func:`dfm.geometry.lidar_depth_map` rasterizes LiDAR points into the
z-buffered depth map it consumes, at image or feature-map resolution.
"""
from typing import Dict, Optional, Tuple, Union

import cv2
import numpy as np
import torch

from .projection import unproject_pixels
from .validation import check_cam2img, check_rigid

ArrayLike = Union[np.ndarray, torch.Tensor]


class PoseEstimationError(ValueError):
    """The images do not support a pose estimate (too few LiDAR-backed
    matches or RANSAC inliers)."""


def _as_float64(mat: ArrayLike, name: str, shape: Tuple[int, ...]):
    arr = (
        mat.detach().cpu().double().numpy() if isinstance(mat, torch.Tensor)
        else np.asarray(mat, dtype=np.float64))
    if arr.shape != shape:
        raise ValueError(f'{name}: expected shape {shape}, got {arr.shape}')
    if not np.isfinite(arr).all():
        raise ValueError(f'{name}: contains non-finite values')
    return arr


def _to_gray_uint8(img: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(img)
    if img.dtype != np.uint8:
        raise ValueError(f'{name}: expected a uint8 image, got {img.dtype}')
    if img.ndim == 3 and img.shape[2] in (1, 3):
        img = np.round(img.mean(axis=2)).astype(np.uint8)
    elif img.ndim != 2:
        raise ValueError(f'{name}: expected (H, W) or (H, W, 3), got '
                         f'{img.shape}')
    if min(img.shape) < 16:
        raise ValueError(f'{name}: image of shape {img.shape} is too small')
    return img


def _mutual_ratio_matches(desc_cur: np.ndarray, desc_prev: np.ndarray,
                          ratio: float) -> np.ndarray:
    """Indices ``(M, 2)`` of mutual nearest neighbours passing Lowe's ratio
    test (in both directions' nearest, ratio on the current side)."""
    if len(desc_cur) < 2 or len(desc_prev) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    dist = torch.cdist(torch.from_numpy(desc_cur), torch.from_numpy(desc_prev))
    two, idx = dist.topk(2, dim=1, largest=False)
    back = dist.argmin(dim=0)
    cur_idx = torch.arange(len(desc_cur))
    keep = (two[:, 0] < ratio * two[:, 1]) & (back[idx[:, 0]] == cur_idx)
    return torch.stack([cur_idx[keep], idx[keep, 0]], dim=1).numpy()


def check_pair_inputs(img_cur: np.ndarray, img_prev: np.ndarray,
                      depth_map_cur: np.ndarray, cam2img: ArrayLike,
                      cam2img_prev: Optional[ArrayLike]) -> Tuple:
    """The checked inputs of a feature-based pose estimate: the gray uint8
    images, the float64 depth map of the current image's size and the two
    float64 ``(4, 4)`` projections (``cam2img_prev`` defaults to
    ``cam2img``); one-line ``ValueError``s naming the bad argument."""
    gray_cur = _to_gray_uint8(img_cur, 'img_cur')
    gray_prev = _to_gray_uint8(img_prev, 'img_prev')
    depth_map_cur = np.asarray(depth_map_cur, dtype=np.float64)
    if depth_map_cur.shape != gray_cur.shape:
        raise ValueError(f'depth_map_cur: expected the current image size '
                         f'{gray_cur.shape}, got {depth_map_cur.shape}')
    if not np.isfinite(depth_map_cur).all():
        raise ValueError('depth_map_cur: contains non-finite values')
    cam2img = _as_float64(cam2img, 'cam2img', (4, 4))
    cam2img_prev = cam2img if cam2img_prev is None else _as_float64(
        cam2img_prev, 'cam2img_prev', (4, 4))
    check_cam2img(torch.from_numpy(cam2img), 'cam2img')
    return gray_cur, gray_prev, depth_map_cur, cam2img, cam2img_prev


def sift_matches(gray_cur: np.ndarray, gray_prev: np.ndarray,
                 num_features: int,
                 ratio: float) -> Tuple[np.ndarray, np.ndarray, Dict]:
    """SIFT keypoints of two gray uint8 images matched by
    :func:`_mutual_ratio_matches`.

    Returns:
        tuple: matched pixels ``uv_cur`` and ``uv_prev`` ``(M, 2)`` float64
        and an info dict: ``num_keypoints`` (cur, prev), ``num_matches``.
    """
    sift = cv2.SIFT_create(nfeatures=num_features)
    kp_cur, desc_cur = sift.detectAndCompute(gray_cur, None)
    kp_prev, desc_prev = sift.detectAndCompute(gray_prev, None)
    pairs = (
        _mutual_ratio_matches(desc_cur, desc_prev, ratio)
        if desc_cur is not None and desc_prev is not None else np.zeros(
            (0, 2), dtype=np.int64))
    uv_cur = np.asarray(
        cv2.KeyPoint_convert(kp_cur), dtype=np.float64).reshape(-1, 2)
    uv_prev = np.asarray(
        cv2.KeyPoint_convert(kp_prev), dtype=np.float64).reshape(-1, 2)
    info = dict(
        num_keypoints=(len(kp_cur), len(kp_prev)), num_matches=len(pairs))
    return uv_cur[pairs[:, 0]], uv_prev[pairs[:, 1]], info


def _depth_at(depth_map: np.ndarray, uv: np.ndarray, radius: int,
              max_rel_range: float) -> np.ndarray:
    """Median depth of the valid pixels in the ``(2r+1)^2`` window around
    each rounded ``uv``, or 0 where the window has no depth or its depths
    spread by more than ``max_rel_range`` of the median (an occlusion
    boundary)."""
    size = 2 * radius + 1
    padded = np.pad(depth_map, radius)
    windows = np.lib.stride_tricks.sliding_window_view(padded, (size, size))
    cols = np.clip(
        np.floor(uv[:, 0] + 0.5).astype(np.int64), 0, depth_map.shape[1] - 1)
    rows = np.clip(
        np.floor(uv[:, 1] + 0.5).astype(np.int64), 0, depth_map.shape[0] - 1)
    win = windows[rows, cols].reshape(len(uv), size * size)
    has = (win > 0).any(axis=1)
    win = np.where(win > 0, win, np.nan)[has]
    median = np.nanmedian(win, axis=1)
    spread = np.nanmax(win, axis=1) - np.nanmin(win, axis=1)
    out = np.zeros(len(uv))
    out[has] = np.where(spread <= max_rel_range * median, median, 0.)
    return out


def _pinhole(cam2img: np.ndarray, name: str) -> Tuple[np.ndarray, np.ndarray]:
    """Split ``cam2img = [[K, k], [0, 1]]`` into the OpenCV camera matrix
    ``K`` and the camera-centre offset ``K^-1 k`` (KITTI's baseline term)."""
    check_cam2img(torch.from_numpy(cam2img), name)
    mat_k = cam2img[:3, :3]
    if (np.abs(mat_k[[1, 2, 2, 0], [0, 0, 1, 1]]).max() > 1e-9
            or abs(mat_k[2, 2] - 1) > 1e-9):
        raise ValueError(f'{name}: expected a pinhole projection with '
                         '[[fx, 0, cx], [0, fy, cy], [0, 0, 1]] as its 3x3 '
                         f'part, got {mat_k.tolist()}')
    return mat_k, np.linalg.solve(mat_k, cam2img[:3, 3])


def estimate_cur2prev_pnp(img_cur: np.ndarray,
                          img_prev: np.ndarray,
                          depth_map_cur: np.ndarray,
                          cam2img: ArrayLike,
                          cam2img_prev: Optional[ArrayLike] = None,
                          num_features: int = 5000,
                          ratio: float = 0.8,
                          depth_radius: int = 2,
                          depth_max_rel_range: float = 0.05,
                          ransac_reproj_px: float = 2.0,
                          ransac_iterations: int = 2000,
                          min_inliers: int = 20) -> Tuple[np.ndarray, Dict]:
    """Estimate ``cur2prev`` from LiDAR-backed SIFT matches with PnP.

    1. SIFT keypoints and descriptors on both images (gray = channel mean),
       mutual nearest-neighbour matches passing Lowe's ratio test.
    2. The depth of each matched current keypoint is the median LiDAR depth
       within ``depth_radius`` pixels; windows whose depths spread by more
       than ``depth_max_rel_range`` (occlusion boundaries) are dropped.
       Keypoints are lifted to current-camera points with ``cam2img``.
    3. ``cv2.solvePnPRansac`` (EPnP, deterministic seed inside OpenCV)
       against the preceding keypoints, then ``cv2.solvePnPRefineLM`` on
       the inliers. The camera-centre offset of ``cam2img_prev`` (KITTI's
       ``P2[:3, 3]``) is removed so the result maps ``cam`` to ``cam``.

    Args:
        img_cur: ``(H, W)`` or ``(H, W, 3)`` uint8 current image.
        img_prev: ``(H', W')`` or ``(H', W', 3)`` uint8 preceding image.
        depth_map_cur: ``(H, W)`` depth of the current image (third
            coordinate of ``cam2img @ X``), 0 where unknown; e.g. from
            :func:`lidar_depth_map`.
        cam2img: ``(4, 4)`` current projection.
        cam2img_prev: ``(4, 4)`` preceding projection, with a pinhole 3x3
            part ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (OpenCV's camera
            matrix); defaults to ``cam2img``.
        num_features: SIFT keypoints kept per image (strongest first).
        ratio: Lowe's ratio-test threshold.
        depth_radius: half size of the depth look-up window (pixels).
        depth_max_rel_range: largest relative depth spread in that window.
        ransac_reproj_px: RANSAC inlier threshold in preceding pixels.
        ransac_iterations: RANSAC iterations.
        min_inliers: fewer LiDAR-backed matches or inliers raise.

    Returns:
        tuple: ``cur2prev`` ``(4, 4)`` float64 rigid transform and an info
        dict: ``num_keypoints`` (cur, prev), ``num_matches``,
        ``num_depth_matches``, ``num_inliers``, ``reproj_rmse_px`` (inliers,
        after refinement), ``uv_cur`` / ``uv_prev`` ``(M, 2)`` and
        ``points_cur`` ``(M, 3)`` of the LiDAR-backed matches and their
        ``inliers`` ``(M,)`` bool mask.

    Raises:
        PoseEstimationError: fewer than ``min_inliers`` LiDAR-backed matches
            or RANSAC inliers (a ``ValueError``).
        ValueError: malformed images, depth map or projections.
    """
    gray_cur, gray_prev, depth_map_cur, cam2img, cam2img_prev = \
        check_pair_inputs(img_cur, img_prev, depth_map_cur, cam2img,
                          cam2img_prev)
    mat_k_prev, offset_prev = _pinhole(cam2img_prev, 'cam2img_prev')
    if min_inliers < 6:
        raise ValueError(f'min_inliers must be >= 6, got {min_inliers}')

    uv_cur, uv_prev, info = sift_matches(gray_cur, gray_prev, num_features,
                                         ratio)
    depth = _depth_at(depth_map_cur, uv_cur, depth_radius, depth_max_rel_range)
    backed = depth > 0
    uv_cur, uv_prev, depth = uv_cur[backed], uv_prev[backed], depth[backed]
    info['num_depth_matches'] = len(depth)
    if len(depth) < min_inliers:
        raise PoseEstimationError(
            f'only {len(depth)} LiDAR-backed matches '
            f'({info["num_matches"]} image '
            f'matches, keypoints {info["num_keypoints"]}); need at least '
            f'min_inliers={min_inliers}')
    points = unproject_pixels(
        torch.from_numpy(uv_cur), torch.from_numpy(depth),
        torch.from_numpy(cam2img)).numpy()

    found, rvec, tvec, inlier_idx = cv2.solvePnPRansac(
        points,
        uv_prev,
        mat_k_prev,
        None,
        iterationsCount=ransac_iterations,
        reprojectionError=ransac_reproj_px,
        confidence=0.9999,
        flags=cv2.SOLVEPNP_EPNP)
    num_inliers = 0 if inlier_idx is None else len(inlier_idx)
    info['num_inliers'] = num_inliers
    if not found or num_inliers < min_inliers:
        raise PoseEstimationError(
            f'PnP RANSAC found {num_inliers} inliers among {len(depth)} '
            f'LiDAR-backed matches (threshold {ransac_reproj_px} px); need '
            f'at least min_inliers={min_inliers}')
    inliers = np.zeros(len(depth), dtype=bool)
    inliers[inlier_idx[:, 0]] = True
    rvec, tvec = cv2.solvePnPRefineLM(points[inliers], uv_prev[inliers],
                                      mat_k_prev, None, rvec, tvec)
    reproj, _ = cv2.projectPoints(points[inliers], rvec, tvec, mat_k_prev,
                                  None)
    info['reproj_rmse_px'] = float(
        np.sqrt(((reproj[:, 0] - uv_prev[inliers])**2).sum(1).mean()))

    # PnP maps cam points into the preceding *optical-centre* frame, which
    # is cam shifted by offset_prev; undo that shift.
    cur2prev = np.eye(4)
    cur2prev[:3, :3] = cv2.Rodrigues(rvec)[0]
    cur2prev[:3, 3] = tvec[:, 0] - offset_prev
    check_rigid(cur2prev, 'estimated cur2prev')
    info.update(
        uv_cur=uv_cur, uv_prev=uv_prev, points_cur=points, inliers=inliers)
    return cur2prev, info
