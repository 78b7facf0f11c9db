"""Validation of camera matrices and poses, run once where they enter (a
batch, a public entry point) rather than on every forward (there
``projection.pixel_transform`` only checks shapes), and the shape checks
shared by ``projection`` and ``reprojection``.

Conventions as in ``projects/DfM/docs/conventions.md``.
"""
from typing import Sequence, Tuple, Union

import numpy as np
import torch
from torch import Tensor

ArrayLike = Union[np.ndarray, Tensor]


def check_mat4_shape(mat: Tensor, name: str) -> None:
    """Raise ``ValueError`` unless ``mat`` is a ``(..., 4, 4)`` tensor (no
    device sync: cheap enough for every forward).

    Args:
        mat: the matrix.
        name: what the matrix is, used in the error message.
    """
    if not isinstance(mat, Tensor):
        raise ValueError(f'{name}: expected a torch.Tensor, got '
                         f'{type(mat).__name__}')
    if mat.dim() < 2 or tuple(mat.shape[-2:]) != (4, 4):
        raise ValueError(f'{name}: expected shape (..., 4, 4), got '
                         f'{tuple(mat.shape)}')


def check_mat4(mat: Tensor, name: str) -> None:
    """:func:`check_mat4_shape` and finite values.

    Args:
        mat: the matrix.
        name: what the matrix is, used in the error message.
    """
    check_mat4_shape(mat, name)
    if not torch.isfinite(mat).all():
        raise ValueError(f'{name}: contains non-finite values')


def check_hw(hw: Sequence[int], name: str, minimum: int) -> Tuple[int, int]:
    """Validate an image or feature-map size.

    Args:
        hw: ``(height, width)``.
        name: what the size is, used in the error message.
        minimum: smallest valid height and width.

    Returns:
        ``(height, width)`` as ints.
    """
    if len(hw) != 2 or any(int(x) != x or x < minimum for x in hw):
        raise ValueError(f'{name}: expected (height, width) integers >= '
                         f'{minimum}, got {tuple(hw)}')
    return int(hw[0]), int(hw[1])


def check_cam2img(cam2img: Tensor, name: str = 'cam2img') -> None:
    """Raise ``ValueError`` unless ``cam2img`` is a (batch of) finite,
    invertible 4x4 pinhole projection(s) with nonzero focal lengths and last
    row ``[0, 0, 0, 1]``.

    Validation at the edge: call it once where the matrices enter (a batch,
    a public entry point); ``projection.pixel_transform`` only checks shapes.

    Args:
        cam2img: ``(..., 4, 4)`` tensor.
        name: what the matrix is, used in the error message.
    """
    check_mat4(cam2img, name)
    mat = cam2img.detach().double()
    last = mat.new_tensor([0., 0., 0., 1.])
    if (mat[..., 3, :] - last).abs().max() > 1e-9:
        raise ValueError(f'{name}: last row must be [0, 0, 0, 1]')
    if (mat[..., 0, 0] == 0).any() or (mat[..., 1, 1] == 0).any():
        raise ValueError(f'{name}: zero focal length (cam2img[0, 0] and '
                         'cam2img[1, 1] must be nonzero)')
    cond = torch.linalg.cond(mat[..., :3, :3])
    if not (torch.isfinite(cond).all() and (cond < 1e12).all()):
        raise ValueError(f'{name}: not invertible (condition number of the '
                         f'3x3 part {cond.max().item():.3g})')


def check_rigid(mat: ArrayLike,
                name: str = 'pose',
                atol: float = 1e-4) -> None:
    """Raise ``ValueError`` unless ``mat`` is a (batch of) finite rigid 4x4
    transform(s).

    Args:
        mat: ``(..., 4, 4)`` array or tensor.
        name: what the matrix is, used in the error message (a field or file).
        atol: tolerance on ``R^T R = I``, ``det R = 1`` and the last row.
    """
    m = mat.detach().cpu().double().numpy() if isinstance(
        mat, torch.Tensor) else np.asarray(
            mat, dtype=np.float64)
    if m.shape[-2:] != (4, 4):
        raise ValueError(f'{name}: expected a (..., 4, 4) rigid transform, '
                         f'got shape {tuple(m.shape)}')
    if not np.isfinite(m).all():
        raise ValueError(f'{name}: contains non-finite values')
    rot = m[..., :3, :3]
    eye = np.broadcast_to(np.eye(3), rot.shape)
    ortho_err = np.abs(np.swapaxes(rot, -1, -2) @ rot - eye).max(initial=0.0)
    if ortho_err > atol:
        raise ValueError(f'{name}: rotation part is not orthonormal '
                         f'(max |R^T R - I| = {ortho_err:.2e})')
    det = np.linalg.det(rot)
    if np.any(np.abs(det - 1.0) > atol):
        raise ValueError(f'{name}: rotation part has determinant '
                         f'{np.asarray(det).ravel()[0]:.4f}, expected +1 '
                         '(a reflection or a scaled matrix is not a pose)')
    last = m[..., 3, :]
    if np.abs(last - np.array([0., 0., 0., 1.])).max(initial=0.0) > atol:
        raise ValueError(f'{name}: last row must be [0, 0, 0, 1]')
