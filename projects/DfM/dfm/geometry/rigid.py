"""Rigid transforms (4x4, float64) for poses such as ``cam2global`` and
``cur2prev``. See ``projects/DfM/docs/conventions.md``."""
from typing import Union

import numpy as np
import torch

ArrayLike = Union[np.ndarray, torch.Tensor]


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


def rigid_inverse(mat: ArrayLike) -> ArrayLike:
    """Closed-form inverse ``(R^T, -R^T t)`` of rigid 4x4 transform(s).

    Args:
        mat: ``(..., 4, 4)`` numpy array or tensor (computed in its dtype;
            pass float64 for poses).

    Returns:
        The inverse, same type, shape and dtype.
    """
    if mat.shape[-2:] != (4, 4):
        raise ValueError(
            f'expected (..., 4, 4) transforms, got {tuple(mat.shape)}')
    if isinstance(mat, torch.Tensor):
        rot_t = mat[..., :3, :3].transpose(-1, -2)
        inv = torch.zeros_like(mat)
        inv[..., :3, :3] = rot_t
        inv[..., :3, 3] = -(rot_t @ mat[..., :3, 3:4]).squeeze(-1)
        inv[..., 3, 3] = 1
        return inv
    mat = np.asarray(mat)
    rot_t = np.swapaxes(mat[..., :3, :3], -1, -2)
    inv = np.zeros_like(mat)
    inv[..., :3, :3] = rot_t
    inv[..., :3, 3] = -(rot_t @ mat[..., :3, 3:4])[..., 0]
    inv[..., 3, 3] = 1
    return inv


def relative_pose(cam2global_cur: np.ndarray,
                  cam2global_prev: np.ndarray) -> np.ndarray:
    """``cur2prev = inv(cam2global_prev) @ cam2global_cur`` in float64.

    Args:
        cam2global_cur: ``(..., 4, 4)`` current camera pose.
        cam2global_prev: ``(..., 4, 4)`` preceding camera pose.

    Returns:
        ``(..., 4, 4)`` float64 transform from current to preceding camera.
    """
    cur = np.asarray(cam2global_cur, dtype=np.float64)
    prev = np.asarray(cam2global_prev, dtype=np.float64)
    return rigid_inverse(prev) @ cur
