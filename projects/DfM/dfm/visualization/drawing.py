"""Pure geometry and colour helpers of the DfM visualizations.

Pixel convention (``projects/DfM/docs/conventions.md``): pixel centres at
integer coordinates, an image spans ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.
"""
from typing import Optional, Sequence, Tuple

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

#: Colour (RGB) of map pixels without a prediction (above a crop).
NO_DATA_RGB = (96, 96, 96)
#: Colour (RGB) of fusion-weight pixels without a prediction.
NO_WEIGHT_RGB = (128, 0, 0)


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
    height, width = img_hw
    segments, keep = clip_segments(pixels, (-0.5, width - 0.5),
                                   (-0.5, height - 0.5))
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
    low, high = float(depth_range[0]), float(depth_range[1])
    if not 0 < low < high:
        raise ValueError(f'depth_range: expected 0 < min < max, got '
                         f'{tuple(depth_range)}')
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


def class_palette(num_classes: int) -> Sequence[Tuple[int, int, int]]:
    """RGB colours of the classes (red, orange, blue for KITTI's
    Pedestrian, Cyclist, Car; 8 colours, repeated for more classes)."""
    base = [(230, 60, 60), (250, 170, 30), (40, 130, 250), (150, 80, 220),
            (23, 190, 207), (188, 189, 34), (227, 119, 194), (140, 86, 75)]
    return [base[i % len(base)] for i in range(num_classes)]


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


#: Colour (RGB) of the pixels of a colour bar's backing box.
COLORBAR_BACKING_RGB = (24, 24, 24)
#: Depths (metres) labelled on a depth colour bar, where inside its range.
DEPTH_TICKS = (1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 40.0, 60.0,
               80.0, 100.0)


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
    low, high = float(depth_range[0]), float(depth_range[1])
    if not 0 < low < high:
        raise ValueError(f'depth_range: expected 0 < min < max, got '
                         f'{tuple(depth_range)}')
    if num_rows < 2:
        raise ValueError(f'num_rows must be >= 2, got {num_rows}')
    inverse = np.linspace(1.0 / low, 1.0 / high, int(num_rows))
    depths = 1.0 / inverse
    depths[[0, -1]] = low, high  # exact ends despite rounding
    return depths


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


def put_text(rgb: np.ndarray, text: str, org: Tuple[int, int], scale: float,
             color: Tuple[int, int, int]) -> None:
    cv2.putText(rgb, text, (int(org[0]), int(org[1])),
                cv2.FONT_HERSHEY_SIMPLEX, scale, color,
                max(1, int(round(scale * 2))), cv2.LINE_AA)


def text_scale(picture_height: int) -> float:
    """cv2 font scale for labels of a ``picture_height``-row picture."""
    return float(np.clip(picture_height / 500.0, 0.2, 1.2))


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
    num_rows = max(int(rgb.shape[0] * 0.7), 2)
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
    num_rows = max(int(rgb.shape[0] * 0.7), 2)
    errors = np.linspace(max_error, 0.0, num_rows)
    colors = error_to_rgb(
        errors[:, None],
        np.ones((num_rows, 1), bool),
        max_error,
        colormap=colormap)[:, 0]
    ticks = [(0, f'>={max_error:g} m'),
             (num_rows // 2, f'{max_error / 2:g} m'), (num_rows - 1, '0 m')]
    return add_colorbar(rgb, colors, ticks, '|error|')
