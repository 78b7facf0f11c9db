"""Pixel matrices of image transforms (flip, resize, crop) and their lift
to the homogeneous pixels of ``cam2img``.

Every transform is a 3x3 matrix ``A`` (original pixel -> transformed pixel)
acting on ``(u, v, 1)`` in the pixel convention of
``projects/DfM/docs/conventions.md`` (pixel centres at integer coordinates,
the image spans ``[-0.5, W - 0.5]``); :func:`lift_pixel_matrix` turns it into
the 4x4 matrix acting on ``(u*d, v*d, d, 1)``, so ``cam2img' = lift(A) @
cam2img``. A horizontal flip is also the world mirror :data:`MIRROR_X` in
``cam`` (``cam2img' = lift(A) @ cam2img @ MIRROR_X``), which keeps
``cam2img'`` a pinhole projection.
"""
from typing import Tuple

import numpy as np

#: The world mirror that represents a horizontal image flip in ``cam``.
MIRROR_X = np.diag([-1., 1., 1., 1.])


def flip_matrix(width: int) -> np.ndarray:
    """Pixel matrix of a horizontal flip of a ``width``-wide image,
    ``u' = W - 1 - u``.

    Args:
        width: image width ``W`` in pixels.

    Returns:
        ``(3, 3)`` float64 matrix acting on ``(u, v, 1)``.
    """
    return np.array([[-1., 0., width - 1.], [0., 1., 0.], [0., 0., 1.]])


def resize_matrix(src_hw: Tuple[int, int], dst_hw: Tuple[int,
                                                         int]) -> np.ndarray:
    """Pixel matrix of a half-pixel aligned (cv2 bilinear) resize from
    ``src_hw`` to ``dst_hw``, ``u' = (u + 0.5) * W'/W - 0.5``.

    Args:
        src_hw: ``(H, W)`` before the resize.
        dst_hw: ``(H', W')`` after the resize.

    Returns:
        ``(3, 3)`` float64 matrix acting on ``(u, v, 1)``.
    """
    scale_x = dst_hw[1] / src_hw[1]
    scale_y = dst_hw[0] / src_hw[0]
    return np.array([[scale_x, 0., 0.5 * (scale_x - 1.)],
                     [0., scale_y, 0.5 * (scale_y - 1.)], [0., 0., 1.]])


def crop_matrix(x0: int, y0: int) -> np.ndarray:
    """Pixel matrix of a crop whose top-left kept pixel is ``(x0, y0)``,
    ``u' = u - x0``, ``v' = v - y0``.

    Args:
        x0: first kept column.
        y0: first kept row.

    Returns:
        ``(3, 3)`` float64 matrix acting on ``(u, v, 1)``.
    """
    return np.array([[1., 0., -float(x0)], [0., 1., -float(y0)], [0., 0., 1.]])


def lift_pixel_matrix(mat: np.ndarray) -> np.ndarray:
    """Lift a 3x3 pixel matrix to the 4x4 matrix acting on the homogeneous
    pixels ``(u*d, v*d, d, 1)`` produced by ``cam2img``.

    Args:
        mat: ``(3, 3)`` affine pixel matrix (last row ``[0, 0, 1]``).

    Returns:
        ``(4, 4)`` float64 matrix.
    """
    lifted = np.eye(4)
    lifted[:3, :3] = mat
    return lifted
