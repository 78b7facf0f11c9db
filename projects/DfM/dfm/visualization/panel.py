"""One picture per frame, readable at a glance, and a video of them.

The panel puts the pictures of :meth:`DfMLocalVisualizer.render` side by
side::

    +----------------------+----------------------+-----------------+
    | 3D boxes on the image| depth (inverse)      |                 |
    +----------------------+----------------------+  bird's-eye     |
    | depth error (LiDAR)  | stereo weight        |  view           |
    +----------------------+----------------------+-----------------+

each under a title strip; a missing picture (no LiDAR, a model without a
fusion weight) is a grey tile that says why.
"""
from pathlib import Path
from typing import Optional, Sequence, Tuple, Union

import cv2
import numpy as np

from .legends import put_text

#: Colour (RGB) of the title strips and of the tiles of missing pictures.
TITLE_RGB = (32, 32, 32)
MISSING_RGB = (72, 72, 72)


def _check_rgb(rgb: np.ndarray, name: str) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f'{name}: expected an (H, W, 3) uint8 RGB picture, '
                         f'got {rgb.shape} {rgb.dtype}')
    return rgb


def _titled(rgb: np.ndarray, title: str, strip_h: int) -> np.ndarray:
    strip = np.empty((strip_h, rgb.shape[1], 3), dtype=np.uint8)
    strip[:] = TITLE_RGB
    scale = strip_h / 40.0
    put_text(strip, title, (6, int(strip_h * 0.72)), scale, (255, 255, 255))
    return np.concatenate([strip, rgb], axis=0)


def _tile(rgb: Optional[np.ndarray], missing: str, size: Tuple[int, int],
          name: str) -> np.ndarray:
    """``rgb`` resized to ``size`` ``(H, W)``, or a grey tile saying
    ``missing``."""
    height, width = size
    if rgb is None:
        tile = np.empty((height, width, 3), dtype=np.uint8)
        tile[:] = MISSING_RGB
        put_text(tile, missing, (10, height // 2), max(height / 500.0, 0.35),
                 (230, 230, 230))
        return tile
    rgb = _check_rgb(rgb, name)
    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)


def compose_panel(boxes: np.ndarray,
                  bev: np.ndarray,
                  depth: np.ndarray,
                  error: Optional[np.ndarray] = None,
                  weight: Optional[np.ndarray] = None,
                  tile_width: int = 640,
                  titles: Optional[Sequence[str]] = None) -> np.ndarray:
    """Compose the per-frame panel (module docstring).

    Args:
        boxes: ``(H, W, 3)`` uint8 RGB image with the boxes.
        bev: ``(H_bev, W_bev, 3)`` bird's-eye view.
        depth: ``(H, W, 3)`` depth picture.
        error: ``(H, W, 3)`` depth-error picture, or None (no LiDAR).
        weight: ``(H, W, 3)`` fusion-weight picture, or None (the model has
            no fusion weight).
        tile_width: width of the four image tiles (pixels); their height
            keeps the aspect of ``boxes``.
        titles: the five titles (boxes, depth, error, weight, BEV); default
            descriptive ones.

    Returns:
        ``(H_p, W_p, 3)`` uint8 RGB with even ``H_p`` and ``W_p`` (as video
        codecs need).
    """
    boxes = _check_rgb(boxes, 'boxes')
    bev = _check_rgb(bev, 'bev')
    if tile_width < 64:
        raise ValueError(f'tile_width must be >= 64, got {tile_width}')
    if titles is None:
        titles = ('3D boxes', 'depth (inverse depth colours)',
                  'absolute depth error vs LiDAR',
                  'stereo weight (white: multi-view,'
                  ' black: mono)', "bird's-eye view")
    if len(titles) != 5:
        raise ValueError(f'titles: expected 5, got {len(titles)}')
    height = max(int(round(tile_width * boxes.shape[0] / boxes.shape[1])), 1)
    size = (height, int(tile_width))
    strip_h = max(int(round(tile_width / 30)), 14)
    tiles = [
        _tile(boxes, '', size, 'boxes'),
        _tile(depth, 'no depth', size, 'depth'),
        _tile(error, 'no LiDAR depth for this frame', size, 'error'),
        _tile(weight, 'no fusion weight (model without one)', size, 'weight')
    ]
    tiles = [_titled(t, title, strip_h) for t, title in zip(tiles, titles)]
    left = np.concatenate(
        [np.concatenate(tiles[:2], axis=1),
         np.concatenate(tiles[2:], axis=1)],
        axis=0)
    bev_h = left.shape[0] - strip_h
    bev_w = max(int(round(bev_h * bev.shape[1] / bev.shape[0])), 1)
    right = _titled(
        cv2.resize(bev, (bev_w, bev_h), interpolation=cv2.INTER_AREA),
        titles[4], strip_h)
    panel = np.concatenate([left, right], axis=1)
    pad_h, pad_w = panel.shape[0] % 2, panel.shape[1] % 2
    if pad_h or pad_w:
        panel = np.pad(panel, ((0, pad_h), (0, pad_w), (0, 0)))
    return panel


class PanelVideoWriter:
    """Write panels (RGB) to an MP4 file with OpenCV's ``VideoWriter``.

    The video gets the size of the first panel; every later panel must
    have the same size. Use as a context manager, or call :meth:`close`.

    Args:
        path: output ``.mp4`` file (its folder is created).
        fps: frames per second.
        fourcc: codec of OpenCV's writer (``'mp4v'``: MPEG-4 part 2, in
            every OpenCV build with FFmpeg).
    """

    def __init__(self,
                 path: Union[str, Path],
                 fps: float = 10.0,
                 fourcc: str = 'mp4v') -> None:
        if not fps > 0:
            raise ValueError(f'fps must be positive, got {fps}')
        if len(fourcc) != 4:
            raise ValueError(f'fourcc: expected 4 characters, got {fourcc!r}')
        self.path = Path(path)
        self.fps = float(fps)
        self.fourcc = fourcc
        self.num_frames = 0
        self._size: Optional[Tuple[int, int]] = None
        self._writer: Optional[cv2.VideoWriter] = None

    def write(self, panel: np.ndarray) -> None:
        """Append one ``(H, W, 3)`` uint8 RGB panel."""
        panel = _check_rgb(panel, 'panel')
        size = (panel.shape[1], panel.shape[0])
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = cv2.VideoWriter(
                str(self.path), cv2.VideoWriter_fourcc(*self.fourcc), self.fps,
                size)
            if not self._writer.isOpened():
                raise RuntimeError(
                    f'{self.path}: OpenCV could not open a video writer '
                    f'({self.fourcc!r}, {size[0]}x{size[1]}); is this '
                    'OpenCV built with FFmpeg?')
            self._size = size
        elif size != self._size:
            raise ValueError(
                f'{self.path}: panel {self.num_frames} is {size[0]}x'
                f'{size[1]}, the video is {self._size[0]}x{self._size[1]} '
                '(all frames of a sequence must have one size)')
        self._writer.write(np.ascontiguousarray(panel[..., ::-1]))
        self.num_frames += 1

    def close(self) -> int:
        """Finish the file; returns the number of frames written."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        return self.num_frames

    def __enter__(self) -> 'PanelVideoWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()
