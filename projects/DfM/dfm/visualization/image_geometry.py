"""Where things land on a picture: 3D box edges projected and clipped,
2D segments clipped to a rectangle, and maps predicted on the augmented
image resampled onto the original one.

Pixel convention (``projects/DfM/docs/conventions.md``): pixel centres at
integer coordinates, an image spans ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.
"""
from typing import Optional, Tuple

import cv2
import numpy as np

#: The 12 edges of mmdet3d's box corner order (``BaseInstance3DBoxes.
#: corners``: corner ``i`` has local ``(x, y, z)`` bits ``(i >> 2, ...)``):
#: the x0 face (0, 1, 2, 3), the x1 face (4, 5, 6, 7), and the four edges
#: between them.
BOX_EDGES = np.array([(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7),
                      (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)])

#: Diagonals of the front face (local +x, the heading of a yaw-0 box).
FRONT_DIAGONALS = np.array([(4, 6), (5, 7)])

#: Footprint corners (x0z0, x0z1, x1z1, x1z0) of a camera box, in order
#: around the box.
FOOTPRINT = np.array([0, 1, 5, 4])


def clip_segments(
        segments: np.ndarray, x_range: Tuple[float, float],
        y_range: Tuple[float, float]) -> Tuple[np.ndarray, np.ndarray]:
    """Clip 2D segments to an axis-aligned rectangle (Liang-Barsky).

    Args:
        segments: ``(K, 2, 2)`` endpoints ``(x, y)``.
        x_range: ``(x_min, x_max)``.
        y_range: ``(y_min, y_max)``.

    Returns:
        tuple: the clipped ``(K', 2, 2)`` segments and the ``(K,)`` bool
        mask of the segments that keep a part inside.
    """
    segments = np.asarray(segments, dtype=np.float64)
    if segments.ndim != 3 or segments.shape[1:] != (2, 2):
        raise ValueError(f'segments: expected (K, 2, 2), got '
                         f'{segments.shape}')
    start, delta = segments[:, 0], segments[:, 1] - segments[:, 0]
    # p * t <= q for the four borders (x_min, x_max, y_min, y_max)
    p = np.stack([-delta[:, 0], delta[:, 0], -delta[:, 1], delta[:, 1]], 1)
    q = np.stack([
        start[:, 0] - x_range[0], x_range[1] - start[:, 0],
        start[:, 1] - y_range[0], y_range[1] - start[:, 1]
    ], 1)
    parallel = p == 0
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = q / np.where(parallel, 1.0, p)
    t_low = np.where(p < 0, ratio, -np.inf).max(axis=1).clip(min=0.0)
    t_high = np.where(p > 0, ratio, np.inf).min(axis=1).clip(max=1.0)
    outside_parallel = (parallel & (q < 0)).any(axis=1)
    keep = (t_low <= t_high) & ~outside_parallel
    clipped = np.stack(
        [start + t_low[:, None] * delta, start + t_high[:, None] * delta], 1)
    return clipped[keep], keep


def clip_to_image(segments: np.ndarray,
                  img_hw: Tuple[int, int]) -> Tuple[np.ndarray, np.ndarray]:
    """Clip 2D segments to the pixel area ``[-0.5, W - 0.5] x [-0.5, H -
    0.5]`` of an ``(H, W)`` picture (:func:`clip_segments`).

    Args:
        segments: ``(K, 2, 2)`` endpoints ``(x, y)`` in pixels.
        img_hw: ``(H, W)``.

    Returns:
        tuple: the clipped ``(K', 2, 2)`` segments and the ``(K,)`` bool
        mask of the segments that keep a part inside.
    """
    height, width = img_hw
    return clip_segments(segments, (-0.5, width - 0.5), (-0.5, height - 0.5))


def project_box_edges(corners: np.ndarray,
                      cam2img: np.ndarray,
                      img_hw: Tuple[int, int],
                      edges: np.ndarray = BOX_EDGES,
                      near: float = 0.1) -> Tuple[np.ndarray, np.ndarray]:
    """Image segments of 3D box edges, clipped to the near plane and to the
    image.

    Each edge is first clipped to the half-space of depth ``>= near`` (so
    boxes that cross the camera plane are drawn correctly, not mirrored
    through it), then projected and clipped to the image rectangle
    ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.

    Args:
        corners: ``(M, 8, 3)`` camera-frame corners.
        cam2img: ``(4, 4)`` projection.
        img_hw: ``(H, W)``.
        edges: ``(E, 2)`` corner index pairs.
        near: minimal depth (metres, third coordinate of ``cam2img @ X``).

    Returns:
        tuple: ``(K, 2, 2)`` pixel segments and the ``(K,)`` index of the box
        of each segment.
    """
    corners = np.asarray(corners, dtype=np.float64)
    if corners.ndim != 3 or corners.shape[1:] != (8, 3):
        raise ValueError(f'corners: expected (M, 8, 3), got {corners.shape}')
    mat = np.asarray(cam2img, dtype=np.float64)
    if mat.shape != (4, 4):
        raise ValueError(f'cam2img: expected (4, 4), got {mat.shape}')
    hom = corners @ mat[:3, :3].T + mat[:3, 3]  # (M, 8, 3): u*d, v*d, d
    ends = hom[:, edges]  # (M, E, 2, 3)
    ends = ends.reshape(-1, 2, 3)
    box_index = np.repeat(np.arange(len(corners)), len(edges))
    depth_a, depth_b = ends[:, 0, 2], ends[:, 1, 2]
    visible = (depth_a >= near) | (depth_b >= near)
    with np.errstate(divide='ignore', invalid='ignore'):
        # move the endpoint behind the near plane onto it (t is only used
        # where exactly one endpoint is behind it, so the depths differ)
        t = (near - depth_a) / (depth_b - depth_a)
        cut = ends[:, 0] + t[:, None] * (ends[:, 1] - ends[:, 0])
    ends[:, 0] = np.where((depth_a < near)[:, None], cut, ends[:, 0])
    ends[:, 1] = np.where((depth_b < near)[:, None], cut, ends[:, 1])
    ends, box_index = ends[visible], box_index[visible]
    pixels = ends[..., :2] / np.maximum(ends[..., 2:], near)
    segments, keep = clip_to_image(pixels, img_hw)
    return segments, box_index[keep]


def map_to_original_image(
        values: np.ndarray,
        img_aug_mat: np.ndarray,
        ori_hw: Tuple[int, int],
        stride: int = 1,
        valid_hw: Optional[Tuple[int, int]] = None,
        interpolation: int = cv2.INTER_LINEAR
) -> Tuple[np.ndarray, np.ndarray]:
    """Resample a map predicted on the augmented image (or a stride-``s``
    feature grid of it) onto the original image pixels.

    Feature pixel ``j`` of a stride-``s`` map is centred on augmented image
    coordinate ``s * j`` (conventions), so original pixel ``p`` reads the map
    at ``diag(1/s, 1/s, 1) @ img_aug_mat @ p``.

    Args:
        values: ``(h, w)`` map.
        img_aug_mat: ``(3, 3)`` original pixel -> augmented pixel.
        ori_hw: ``(H, W)`` of the original image.
        stride: stride of the map on the augmented image.
        valid_hw: ``(H', W')`` of the augmented image content (without
            padding); default: the map covers ``(h * s, w * s)``.
        interpolation: cv2 interpolation flag.

    Returns:
        tuple: ``(H, W)`` float32 map and ``(H, W)`` bool mask of the pixels
        that fall inside the augmented image content (False e.g. above a
        bottom crop).
    """
    values = np.asarray(values, dtype=np.float32)
    if values.ndim != 2:
        raise ValueError(f'values: expected an (h, w) map, got '
                         f'{values.shape}')
    aug = np.asarray(img_aug_mat, dtype=np.float64)
    if aug.shape != (3, 3):
        raise ValueError(f'img_aug_mat: expected (3, 3), got {aug.shape}')
    height, width = int(ori_hw[0]), int(ori_hw[1])
    ori2map = np.diag([1.0 / stride, 1.0 / stride, 1.0]) @ aug
    out = cv2.warpAffine(
        values,
        ori2map[:2], (width, height),
        flags=interpolation | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE)
    if valid_hw is None:
        valid_hw = (values.shape[0] * stride, values.shape[1] * stride)
    grid_u, grid_v = np.meshgrid(
        np.arange(width, dtype=np.float64),
        np.arange(height, dtype=np.float64))
    aug_u = aug[0, 0] * grid_u + aug[0, 1] * grid_v + aug[0, 2]
    aug_v = aug[1, 0] * grid_u + aug[1, 1] * grid_v + aug[1, 2]
    valid = (aug_u >= -0.5) & (aug_u
                               <= valid_hw[1] - 0.5) & (aug_v >= -0.5) & (
                                   aug_v <= valid_hw[0] - 0.5)
    return out, valid
