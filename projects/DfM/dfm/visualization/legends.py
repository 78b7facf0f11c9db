"""The legends of the DfM pictures: labelled colour bars (depth, error),
the small corner depth scale, and the cv2 text helpers they (and the
panel) write with."""
from typing import Sequence, Tuple

import cv2
import numpy as np

from .colors import check_depth_range, depth_to_rgb, error_to_rgb

#: Colour (RGB) of the pixels of a colour bar's backing box.
COLORBAR_BACKING_RGB = (24, 24, 24)
#: Depths (metres) labelled on a depth colour bar, where inside its range.
DEPTH_TICKS = (1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 40.0, 60.0,
               80.0, 100.0)


def put_text(rgb: np.ndarray, text: str, org: Tuple[int, int], scale: float,
             color: Tuple[int, int, int]) -> None:
    """Write ``text`` on ``rgb`` (in place) with its baseline starting at
    pixel ``org``, anti-aliased, the stroke growing with ``scale``."""
    cv2.putText(rgb, text, (int(org[0]), int(org[1])),
                cv2.FONT_HERSHEY_SIMPLEX, scale, color,
                max(1, int(round(scale * 2))), cv2.LINE_AA)


def text_scale(picture_height: int) -> float:
    """cv2 font scale for labels of a ``picture_height``-row picture."""
    return float(np.clip(picture_height / 500.0, 0.2, 1.2))


def _colorbar_rows(rgb: np.ndarray) -> int:
    """Rows of the colour bar of a picture: 70 % of its height."""
    return max(int(rgb.shape[0] * 0.7), 2)


def add_depth_legend(rgb: np.ndarray,
                     depth_range: Tuple[float, float],
                     colormap: int = cv2.COLORMAP_MAGMA) -> np.ndarray:
    """Draw the colour scale of :func:`depth_to_rgb` (inverse depth) in the
    bottom-right corner of a depth picture.

    Args:
        rgb: ``(H, W, 3)`` uint8 picture (changed in place).
        depth_range: ``(min, max)`` metres.
        colormap: the colormap of the picture.

    Returns:
        The picture.
    """
    height, width = rgb.shape[:2]
    bar_w, bar_h = min(200, width // 3), max(min(12, height // 20), 2)
    if bar_w < 20:
        return rgb
    x0, y0 = width - bar_w - 10, height - bar_h - 10
    ramp = np.round(np.linspace(0, 255, bar_w)).astype(np.uint8)
    bar = cv2.applyColorMap(np.tile(ramp, (bar_h, 1)), colormap)[..., ::-1]
    rgb[y0:y0 + bar_h, x0:x0 + bar_w] = bar
    scale = max(bar_h / 30.0, 0.3)
    for text, x in ((f'{depth_range[1]:g} m', x0), (f'{depth_range[0]:g} m',
                                                    x0 + bar_w - 40)):
        cv2.putText(rgb, text, (x, y0 - 4), cv2.FONT_HERSHEY_SIMPLEX, scale,
                    (255, 255, 255), 1, cv2.LINE_AA)
    return rgb


def colorbar_depths(depth_range: Tuple[float, float],
                    num_rows: int) -> np.ndarray:
    """Depth of each row of the colour bar of :func:`depth_to_rgb`: inverse
    depth falls linearly from the top row (``min``, near) to the bottom row
    (``max``, far), so every row of the bar has the colour that the depth
    picture gives to that depth.

    Args:
        depth_range: ``(min, max)`` metres.
        num_rows: number of rows ``R >= 2``.

    Returns:
        ``(R,)`` float64 depths, increasing.
    """
    low, high = check_depth_range(depth_range)
    if num_rows < 2:
        raise ValueError(f'num_rows must be >= 2, got {num_rows}')
    inverse = np.linspace(1.0 / low, 1.0 / high, int(num_rows))
    depths = 1.0 / inverse
    depths[[0, -1]] = low, high  # exact ends despite rounding
    return depths


def add_colorbar(rgb: np.ndarray,
                 bar_colors: np.ndarray,
                 ticks: Sequence[Tuple[int, str]],
                 title: str = '') -> Tuple[np.ndarray, Tuple[int, int]]:
    """Draw a vertical, labelled colour bar at the right edge of a picture,
    on a dark backing box.

    Args:
        rgb: ``(H, W, 3)`` uint8 picture (changed in place).
        bar_colors: ``(R, 3)`` uint8 colour of each bar row, top first
            (``R <= H``).
        ticks: ``(row, label)`` pairs: a tick mark and its label at bar row
            ``row``.
        title: drawn above the bar.

    Returns:
        tuple: the picture and ``(x0, y0)``, the picture pixel of the bar's
        top-left corner (bar row ``r`` is picture row ``y0 + r``).
    """
    height, width = rgb.shape[:2]
    bar_colors = np.asarray(bar_colors, dtype=np.uint8)
    num_rows = len(bar_colors)
    scale = text_scale(height)
    (label_w, label_h), _ = cv2.getTextSize(
        max([text for _, text in ticks] + [title], key=len),
        cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    bar_w = max(6, width // 80)
    margin = max(3, label_h // 2)
    box_w = bar_w + label_w + 4 * margin
    x0 = width - margin - bar_w
    y0 = (height - num_rows) // 2
    if num_rows > height or box_w > width:
        raise ValueError(f'colour bar ({num_rows} rows, {box_w} px wide) '
                         f'does not fit a {height}x{width} picture')
    # the title's baseline sits above the top tick label
    title_y = y0 - label_h // 2 - 2 * margin
    top = max(title_y - label_h - margin if title else y0 - label_h, 0)
    bottom = min(y0 + num_rows + label_h, height)
    rgb[top:bottom, width - box_w:] = COLORBAR_BACKING_RGB
    rgb[y0:y0 + num_rows, x0:x0 + bar_w] = bar_colors[:, None]
    for row, text in ticks:
        y = y0 + int(row)
        rgb[y, x0 - margin:x0] = 255
        (text_w, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale,
                                         1)
        put_text(rgb, text, (x0 - 2 * margin - text_w, y + label_h // 2),
                 scale, (255, 255, 255))
    if title:
        put_text(rgb, title, (width - box_w + margin, title_y), scale,
                 (255, 255, 255))
    return rgb, (x0, y0)


def add_depth_colorbar(
    rgb: np.ndarray,
    depth_range: Tuple[float, float],
    colormap: int = cv2.COLORMAP_MAGMA
) -> Tuple[np.ndarray, Tuple[int, int], np.ndarray]:
    """Draw the labelled colour bar of :func:`depth_to_rgb` (inverse depth:
    near on top, bright) at the right edge of a depth picture, with ticks
    at the :data:`DEPTH_TICKS` inside the range and at both ends.

    Args:
        rgb: ``(H, W, 3)`` uint8 depth picture (changed in place).
        depth_range: ``(min, max)`` metres of the picture's colours.
        colormap: the colormap of the picture.

    Returns:
        tuple: the picture, ``(x0, y0)`` of the bar's top-left pixel and the
        ``(R,)`` depth of each bar row (:func:`colorbar_depths`).
    """
    num_rows = _colorbar_rows(rgb)
    depths = colorbar_depths(depth_range, num_rows)
    colors = depth_to_rgb(depths[:, None], np.ones((num_rows, 1), bool),
                          depth_range, colormap)[:, 0]
    low, high = depths[0], depths[-1]
    inner = [d for d in DEPTH_TICKS if low * 1.15 < d < high / 1.15]
    ticks = [(int(np.argmin(np.abs(depths - d))), f'{d:g} m')
             for d in [low, *inner, high]]
    # drop labels that would overlap the one above
    min_gap = max(int(12 * text_scale(rgb.shape[0]) / 0.4), 8)
    kept = [ticks[0]]
    for tick in ticks[1:]:
        if tick[0] - kept[-1][0] >= min_gap:
            kept.append(tick)
    if kept[-1] != ticks[-1]:
        kept[-1] = ticks[-1]
    rgb, origin = add_colorbar(rgb, colors, kept, 'depth')
    return rgb, origin, depths


def add_error_colorbar(rgb: np.ndarray,
                       max_error: float,
                       colormap: int = cv2.COLORMAP_TURBO
                       ) -> Tuple[np.ndarray, Tuple[int, int]]:
    """Draw the labelled colour bar of :func:`error_to_rgb` (0 m at the
    bottom, ``>= max_error`` on top) at the right edge of an error picture.

    Returns:
        tuple: the picture and ``(x0, y0)`` of the bar's top-left pixel.
    """
    num_rows = _colorbar_rows(rgb)
    errors = np.linspace(max_error, 0.0, num_rows)
    colors = error_to_rgb(
        errors[:, None],
        np.ones((num_rows, 1), bool),
        max_error,
        colormap=colormap)[:, 0]
    ticks = [(0, f'>={max_error:g} m'),
             (num_rows // 2, f'{max_error / 2:g} m'), (num_rows - 1, '0 m')]
    return add_colorbar(rgb, colors, ticks, '|error|')
