"""The colours of the DfM pictures: per-class box colours, depth (inverse
depth), fusion weight and absolute error colour maps, and the spreading
of sparse (LiDAR) pixels so they stay visible."""
from typing import List, Optional, Sequence, Tuple

import cv2
import numpy as np

#: Colour (RGB) of map pixels without a prediction (above a crop).
NO_DATA_RGB = (96, 96, 96)
#: Colour (RGB) of fusion-weight pixels without a prediction.
NO_WEIGHT_RGB = (128, 0, 0)
#: Colour (RGB) of the ground-truth boxes (all classes).
GT_RGB = (60, 220, 60)


def class_palette(num_classes: int) -> Sequence[Tuple[int, int, int]]:
    """RGB colours of the classes (red, orange, blue for KITTI's
    Pedestrian, Cyclist, Car; 8 colours, repeated for more classes)."""
    base = [(230, 60, 60), (250, 170, 30), (40, 130, 250), (150, 80, 220),
            (23, 190, 207), (188, 189, 34), (227, 119, 194), (140, 86, 75)]
    return [base[i % len(base)] for i in range(num_classes)]


def class_colors(labels: np.ndarray,
                 num_classes: int) -> List[Tuple[int, int, int]]:
    """The :func:`class_palette` colour of each label.

    Args:
        labels: ``(M,)`` class indices (may exceed ``num_classes``).
        num_classes: number of named classes.

    Returns:
        ``M`` RGB colours.
    """
    palette = class_palette(max(num_classes, int(labels.max(initial=0)) + 1))
    return [palette[int(label)] for label in labels]


def check_depth_range(depth_range: Tuple[float, float]) -> Tuple[float, float]:
    """``(min, max)`` of a depth colour range as floats.

    Raises:
        ValueError: unless ``0 < min < max``.
    """
    low, high = float(depth_range[0]), float(depth_range[1])
    if not 0 < low < high:
        raise ValueError(f'depth_range: expected 0 < min < max, got '
                         f'{tuple(depth_range)}')
    return low, high


def depth_to_rgb(depth: np.ndarray,
                 valid: np.ndarray,
                 depth_range: Tuple[float, float],
                 colormap: int = cv2.COLORMAP_MAGMA) -> np.ndarray:
    """Colour a depth map by inverse depth (near = bright).

    Args:
        depth: ``(H, W)`` metres.
        valid: ``(H, W)`` bool; other pixels get ``NO_DATA_RGB``.
        depth_range: ``(min, max)`` metres mapped to the ends of the
            colormap.
        colormap: cv2 colormap.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    low, high = check_depth_range(depth_range)
    depth = np.clip(np.asarray(depth, dtype=np.float64), low, high)
    scaled = (1.0 / depth - 1.0 / high) / (1.0 / low - 1.0 / high)
    gray = np.round(scaled * 255).astype(np.uint8)
    rgb = cv2.applyColorMap(gray, colormap)[..., ::-1].copy()
    rgb[~np.asarray(valid, dtype=bool)] = NO_DATA_RGB
    return rgb


def weight_to_rgb(weight: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Grey levels of a fusion weight in ``[0, 1]`` (as the paper's Fig. 5:
    lighter = more weight on stereo matching).

    Args:
        weight: ``(H, W)`` in ``[0, 1]``.
        valid: ``(H, W)`` bool; other pixels get ``NO_WEIGHT_RGB``.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    gray = np.round(np.clip(weight, 0.0, 1.0) * 255).astype(np.uint8)
    rgb = np.repeat(gray[..., None], 3, axis=2)
    rgb[~np.asarray(valid, dtype=bool)] = NO_WEIGHT_RGB
    return rgb


def error_to_rgb(error: np.ndarray,
                 valid: np.ndarray,
                 max_error: float,
                 background: Optional[np.ndarray] = None,
                 colormap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """Colour an absolute-error map, clipped to ``[0, max_error]`` (0 =
    the colormap's low end, dark blue for turbo; ``max_error`` and above =
    its high end, dark red).

    Args:
        error: ``(H, W)`` metres (read where ``valid``).
        valid: ``(H, W)`` bool: the pixels with an error (e.g. LiDAR).
        max_error: clip value (metres, > 0).
        background: ``(H, W, 3)`` uint8 RGB shown elsewhere (default black).
        colormap: cv2 colormap.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    if not max_error > 0:
        raise ValueError(f'max_error must be positive, got {max_error}')
    error = np.asarray(error, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if error.ndim != 2 or valid.shape != error.shape:
        raise ValueError(f'error {error.shape} and valid {valid.shape}: '
                         'expected the same (H, W)')
    scaled = np.clip(np.where(valid, error, 0.0) / max_error, 0.0, 1.0)
    gray = np.round(scaled * 255).astype(np.uint8)
    rgb = cv2.applyColorMap(gray, colormap)[..., ::-1]
    if background is None:
        out = np.zeros((*error.shape, 3), dtype=np.uint8)
    else:
        out = np.array(background, dtype=np.uint8, copy=True)
        if out.shape != (*error.shape, 3):
            raise ValueError(f'background: expected {(*error.shape, 3)}, '
                             f'got {out.shape}')
    out[valid] = rgb[valid]
    return out


def dilate_sparse(values: np.ndarray, valid: np.ndarray,
                  radius: int) -> Tuple[np.ndarray, np.ndarray]:
    """Spread a sparse map (e.g. LiDAR pixels) to its ``(2r+1)^2``
    neighbourhood so it stays visible when the picture is shrunk: each
    pixel takes the largest value of the valid pixels around it.

    Args:
        values: ``(H, W)`` non-negative values, read where ``valid``.
        valid: ``(H, W)`` bool.
        radius: ``r >= 0`` (0: unchanged).

    Returns:
        tuple: ``(H, W)`` float32 values and bool validity.
    """
    values = np.where(valid, np.asarray(values, dtype=np.float32), -1.0)
    if radius > 0:
        kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
        values = cv2.dilate(values.astype(np.float32), kernel)
    spread = values >= 0
    return np.where(spread, values, 0.0).astype(np.float32), spread
