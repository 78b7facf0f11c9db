"""Sparse depth maps from points (LiDAR), z-buffered.

Depth is the third coordinate of ``cam2img @ X`` and pixel centres are at
integer coordinates (``docs/conventions.md``); the points are projected by
:func:`dfm.geometry.project_points`.
"""
from typing import Optional, Sequence, Tuple

import numpy as np
import torch

from .projection import project_points


def _in_image(uv: np.ndarray, img_shape: Tuple[int, int]) -> np.ndarray:
    """Whether pixel coordinates ``(P, 2)`` fall in an image spanning
    ``[-0.5, W - 0.5) x [-0.5, H - 0.5)`` (pixel centres at integers)."""
    return ((uv[:, 0] >= -0.5) & (uv[:, 0] < img_shape[1] - 0.5) &
            (uv[:, 1] >= -0.5) & (uv[:, 1] < img_shape[0] - 0.5))


def points_to_depth_map(
        points: np.ndarray,
        lidar2img: np.ndarray,
        img_shape: Tuple[int, int],
        min_depth: float = 1e-3,
        img_aug_mat: Optional[np.ndarray] = None,
        ori_shape: Optional[Tuple[int, int]] = None) -> np.ndarray:
    """Rasterize points into a sparse, z-buffered depth map.

    Each point lands on the pixel whose centre is nearest to its projection
    (pixel centres at integer coordinates); where several points land on
    one pixel the nearest wins.

    Args:
        points: ``(P, 3+)`` points (the first three columns are used).
        lidar2img: ``(4, 4)`` projection of the points' frame to
            homogeneous pixels ``(u*d, v*d, d, 1)``.
        img_shape: ``(H, W)``.
        min_depth: points with depth ``d <= min_depth`` (behind or at the
            camera) are dropped.
        img_aug_mat: ``(3, 3)`` original -> augmented pixel map that
            ``lidar2img`` includes; with ``ori_shape``, points outside the
            original image (e.g. landing in padding after a flip) are
            dropped too.
        ori_shape: ``(H0, W0)`` of the original image.

    Returns:
        ``(H, W)`` float32 depth ``d`` (third coordinate of
        ``lidar2img @ X``), 0 where no point lands.
    """
    points = np.asarray(points)
    lidar2img = np.asarray(lidar2img, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f'points: expected (P, 3+), got {points.shape}')
    if lidar2img.shape != (4, 4):
        raise ValueError(f'lidar2img: expected (4, 4), got {lidar2img.shape}')
    height, width = int(img_shape[0]), int(img_shape[1])
    uv, depth = project_points(
        torch.from_numpy(points[:, :3].astype(np.float64)),
        torch.tensor(lidar2img),
        eps=0.)
    uv, depth = uv.numpy(), depth.numpy()
    front = depth > min_depth
    uv, depth = uv[front], depth[front]
    inside = _in_image(uv, (height, width))
    if img_aug_mat is not None and ori_shape is not None:
        aug2ori = np.linalg.inv(np.asarray(img_aug_mat, dtype=np.float64))
        inside &= _in_image(uv @ aug2ori[:2, :2].T + aug2ori[:2, 2], ori_shape)
    u = np.floor(uv[:, 0] + 0.5)
    v = np.floor(uv[:, 1] + 0.5)
    flat = (v[inside] * width + u[inside]).astype(np.int64)
    depth = depth[inside]
    depth_map = np.zeros(height * width, dtype=np.float32)
    if flat.size:
        order = np.lexsort((depth, flat))
        flat, depth = flat[order], depth[order]
        first = np.ones(flat.size, dtype=bool)
        first[1:] = flat[1:] != flat[:-1]
        depth_map[flat[first]] = depth[first]
    return depth_map.reshape(height, width)


def lidar_depth_map(points: np.ndarray,
                    lidar2img: np.ndarray,
                    img_hw: Sequence[int],
                    stride: int = 1,
                    min_depth: float = 1e-3) -> np.ndarray:
    """:func:`points_to_depth_map` on a stride-``s`` grid.

    A point projecting to image pixel ``(u, v)`` lands on the grid cell whose
    centre (image coordinate ``s * j``) is nearest, i.e. ``j = round(u / s)``;
    the grid has ``ceil(H / s) x ceil(W / s)`` cells.

    Args:
        points: ``(P, 3+)`` points (first three columns).
        lidar2img: ``(4, 4)`` projection to homogeneous image pixels.
        img_hw: ``(H, W)`` of the image.
        stride: grid stride ``s`` (1: image pixels).
        min_depth: points with depth ``<= min_depth`` are dropped.

    Returns:
        ``(ceil(H / s), ceil(W / s))`` float32 depth, 0 where no point lands.
    """
    if len(img_hw) != 2 or min(img_hw) < 1:
        raise ValueError(f'img_hw: expected (H, W) >= 1, got {img_hw}')
    if int(stride) != stride or stride < 1:
        raise ValueError(f'stride must be a positive integer, got {stride}')
    lidar2img = np.asarray(lidar2img, dtype=np.float64)
    if lidar2img.shape != (4, 4):
        raise ValueError(f'lidar2img: expected (4, 4), got {lidar2img.shape}')
    img2grid = np.diag([1. / stride, 1. / stride, 1., 1.])
    grid_hw = (-(-int(img_hw[0]) // stride), -(-int(img_hw[1]) // stride))
    return points_to_depth_map(points, img2grid @ lidar2img, grid_hw,
                               min_depth)
