"""Rigid transforms (4x4, float64) for poses such as ``cam2global`` and
``cur2prev``: inverse and relative pose (``validation.check_rigid``
validates them). See ``projects/DfM/docs/conventions.md``."""
from typing import Union

import numpy as np
import torch

ArrayLike = Union[np.ndarray, torch.Tensor]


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
