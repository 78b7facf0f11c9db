"""Rotation parameterizations, vectorized over any leading dimensions: the
pose head's quaternions and Euler angles (torch), and the axis-angle
(Rodrigues) matrices and geodesic angles of the pose noise and the pose
metrics (numpy, float64).

Conventions:

- Quaternions are ``(w, x, y, z)``, scalar first (as pyquaternion), and act
  on column vectors: ``quaternion_to_matrix(q) @ p`` rotates ``p``. ``q`` and
  ``-q`` are the same rotation; :func:`matrix_to_quaternion` returns the
  representative with ``w >= 0``.
- Euler angles are ``(rx, ry, rz)`` in radians for
  ``R = Rz(rz) @ Ry(ry) @ Rx(rx)`` (extrinsic x, then y, then z; scipy's
  ``Rotation.from_euler('xyz', ...)``). In the camera frame of
  ``docs/conventions.md`` (y down) the yaw of a driving car is ``ry``.
- Axis-angle: a unit axis ``k`` and an angle ``theta`` in radians,
  counter-clockwise about ``k`` (right-hand rule).

Degenerate input: a quaternion whose squared norm is below ``eps**2`` (the
network can output one) is read as the identity rotation. The fallback is a
``torch.where`` on a safe denominator, so the value is exact and the
gradient is finite (zero through the degenerate samples).
"""
from typing import Union

import numpy as np
import torch
from torch import Tensor

#: Default threshold on the quaternion norm below which it is the identity.
QUATERNION_EPS = 1e-6


def _check_last(tensor: Tensor, size: int, name: str) -> None:
    if not isinstance(tensor, Tensor) or tensor.dim() < 1 or (tensor.shape[-1]
                                                              != size):
        raise ValueError(f'{name}: expected a (..., {size}) tensor, got '
                         f'{getattr(tensor, "shape", type(tensor).__name__)}')


def _check_matrix(mat: Tensor, name: str) -> None:
    if not isinstance(mat, Tensor) or mat.dim() < 2 or tuple(
            mat.shape[-2:]) != (3, 3):
        raise ValueError(f'{name}: expected a (..., 3, 3) tensor, got '
                         f'{getattr(mat, "shape", type(mat).__name__)}')


def _degenerate(quat: Tensor, eps: float):
    """Squared norm ``(...)`` made safe for division, and the degenerate
    mask ``(...)``."""
    norm_sq = (quat * quat).sum(dim=-1)
    small = norm_sq < eps * eps
    return torch.where(small, torch.ones_like(norm_sq), norm_sq), small


def normalize_quaternion(quat: Tensor, eps: float = QUATERNION_EPS) -> Tensor:
    """Unit quaternion of an unnormalized one.

    Args:
        quat: ``(..., 4)`` ``(w, x, y, z)``.
        eps: norms below ``eps`` give the identity ``(1, 0, 0, 0)``.

    Returns:
        ``(..., 4)`` unit quaternions, finite with finite gradients.
    """
    _check_last(quat, 4, 'quat')
    norm_sq, small = _degenerate(quat, eps)
    unit = quat * norm_sq.rsqrt().unsqueeze(-1)
    identity = torch.zeros_like(quat)
    identity[..., 0] = 1
    return torch.where(small.unsqueeze(-1), identity, unit)


def quaternion_to_matrix(quat: Tensor, eps: float = QUATERNION_EPS) -> Tensor:
    """Rotation matrices of (unnormalized) quaternions.

    ``R = I + s [[-(y2 + z2), xy - zw, xz + yw], ...]`` with
    ``s = 2 / |q|^2``: the rotation of ``q / |q|``, without a square root.

    Args:
        quat: ``(..., 4)`` ``(w, x, y, z)``, any nonzero norm.
        eps: norms below ``eps`` give the identity matrix.

    Returns:
        ``(..., 3, 3)`` rotation matrices (``R(q) == R(-q)``).
    """
    _check_last(quat, 4, 'quat')
    norm_sq, small = _degenerate(quat, eps)
    scale = torch.where(small, torch.zeros_like(norm_sq), 2.0 / norm_sq)
    w, x, y, z = quat.unbind(-1)
    rows = [
        1 - scale * (y * y + z * z), scale * (x * y - z * w),
        scale * (x * z + y * w), scale * (x * y + z * w),
        1 - scale * (x * x + z * z), scale * (y * z - x * w),
        scale * (x * z - y * w), scale * (y * z + x * w),
        1 - scale * (x * x + y * y)
    ]
    return torch.stack(rows, dim=-1).unflatten(-1, (3, 3))


def matrix_to_quaternion(mat: Tensor) -> Tensor:
    """Unit quaternions ``(w >= 0)`` of rotation matrices (Shepperd's method:
    of the four algebraically equivalent formulas, each matrix uses the one
    with the largest, best-conditioned denominator).

    Args:
        mat: ``(..., 3, 3)`` rotation matrices.

    Returns:
        ``(..., 4)`` ``(w, x, y, z)`` with ``w >= 0``.
    """
    _check_matrix(mat, 'mat')
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = mat.flatten(-2).unbind(-1)
    # 4 * (w^2, x^2, y^2, z^2), clamped against rounding below zero
    diag = torch.stack([
        1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
        1 - m00 - m11 + m22
    ], -1).clamp_min(0)
    # candidate k: the quaternion times 4 q_k, exact for any rotation
    from_w = [diag[..., 0], m21 - m12, m02 - m20, m10 - m01]
    from_x = [m21 - m12, diag[..., 1], m10 + m01, m02 + m20]
    from_y = [m02 - m20, m10 + m01, diag[..., 2], m21 + m12]
    from_z = [m10 - m01, m02 + m20, m21 + m12, diag[..., 3]]
    candidates = torch.stack(
        [torch.stack(c, -1) for c in (from_w, from_x, from_y, from_z)],
        -2)  # (..., 4, 4)
    best = diag.argmax(dim=-1)
    denom = 2 * diag.gather(-1, best.unsqueeze(-1)).clamp_min(1e-12).sqrt()
    index = best[..., None, None].expand(*best.shape, 1, 4)
    quat = candidates.gather(-2, index).squeeze(-2) / denom
    return torch.where(quat[..., :1] < 0, -quat, quat)


def quaternion_multiply(quat_a: Tensor, quat_b: Tensor) -> Tensor:
    """Hamilton product ``a * b``: ``R(a * b) = R(a) @ R(b)``.

    Args:
        quat_a: ``(..., 4)`` ``(w, x, y, z)``.
        quat_b: ``(..., 4)``, broadcasting with ``quat_a``.

    Returns:
        ``(..., 4)`` product (unit if both are).
    """
    _check_last(quat_a, 4, 'quat_a')
    _check_last(quat_b, 4, 'quat_b')
    aw, ax, ay, az = quat_a.unbind(-1)
    bw, bx, by, bz = quat_b.unbind(-1)
    prod_w = aw * bw - ax * bx - ay * by - az * bz
    prod_x = aw * bx + ax * bw + ay * bz - az * by
    prod_y = aw * by - ax * bz + ay * bw + az * bx
    prod_z = aw * bz + ax * by - ay * bx + az * bw
    return torch.stack([prod_w, prod_x, prod_y, prod_z], dim=-1)


def euler_to_matrix(angles: Tensor) -> Tensor:
    """``R = Rz(rz) @ Ry(ry) @ Rx(rx)``.

    Args:
        angles: ``(..., 3)`` ``(rx, ry, rz)`` in radians.

    Returns:
        ``(..., 3, 3)`` rotation matrices.
    """
    _check_last(angles, 3, 'angles')
    cos, sin = angles.cos(), angles.sin()
    cx, cy, cz = cos.unbind(-1)
    sx, sy, sz = sin.unbind(-1)
    rows = [
        cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx, sz * cy,
        sz * sy * sx + cz * cx, sz * sy * cx - cz * sx, -sy, cy * sx, cy * cx
    ]
    return torch.stack(rows, dim=-1).unflatten(-1, (3, 3))


def matrix_to_euler(mat: Tensor, gimbal_eps: float = 1e-6) -> Tensor:
    """Inverse of :func:`euler_to_matrix`, with ``ry`` in
    ``[-pi/2, pi/2]`` and ``rx``, ``rz`` in ``(-pi, pi]``.

    At gimbal lock (``|cos ry| < gimbal_eps``) only ``rz -/+ rx`` is defined;
    then ``rx = 0`` and ``rz`` carries the whole rotation about the locked
    axis.

    Args:
        mat: ``(..., 3, 3)`` rotation matrices.
        gimbal_eps: threshold on ``cos ry``.

    Returns:
        ``(..., 3)`` ``(rx, ry, rz)`` in radians.
    """
    _check_matrix(mat, 'mat')
    m00, m01, _, m10, m11, _, m20, m21, m22 = mat.flatten(-2).unbind(-1)
    cos_y = torch.sqrt(m00 * m00 + m10 * m10)
    locked = cos_y < gimbal_eps
    ry = torch.atan2(-m20, cos_y)
    rx = torch.where(locked, torch.zeros_like(m21), torch.atan2(m21, m22))
    rz = torch.where(locked, torch.atan2(-m01, m11), torch.atan2(m10, m00))
    return torch.stack([rx, ry, rz], dim=-1)


def pose_matrix(rotation: Tensor, translation: Tensor) -> Tensor:
    """``(..., 4, 4)`` rigid transforms ``[[R, t], [0, 1]]``.

    Args:
        rotation: ``(..., 3, 3)``.
        translation: ``(..., 3)``, same leading dims.

    Returns:
        ``(..., 4, 4)`` in the promoted dtype of the inputs.
    """
    _check_matrix(rotation, 'rotation')
    _check_last(translation, 3, 'translation')
    if rotation.shape[:-2] != translation.shape[:-1]:
        raise ValueError(f'rotation {tuple(rotation.shape)} and translation '
                         f'{tuple(translation.shape)} leading dims differ')
    dtype = torch.promote_types(rotation.dtype, translation.dtype)
    top = torch.cat([rotation.to(dtype),
                     translation.to(dtype).unsqueeze(-1)],
                    dim=-1)
    bottom = top.new_tensor([0., 0., 0., 1.]).expand(*top.shape[:-2], 1, 4)
    return torch.cat([top, bottom], dim=-2)


def axis_angle_to_matrix(axis: np.ndarray,
                         angle: Union[float, np.ndarray]) -> np.ndarray:
    """Rodrigues' formula ``R = I + sin(theta) K + (1 - cos(theta)) K^2``,
    ``K`` the cross-product matrix of the axis, in float64.

    Args:
        axis: ``(..., 3)`` unit rotation axes.
        angle: rotation angles in radians, a scalar or ``(...)`` broadcasting
            with the leading dims of ``axis``.

    Returns:
        ``(..., 3, 3)`` float64 rotation matrices.
    """
    axis = np.asarray(axis, dtype=np.float64)
    if axis.shape[-1:] != (3, ):
        raise ValueError(
            f'axis: expected a (..., 3) array, got shape {axis.shape}')
    angle = np.asarray(angle, dtype=np.float64)[..., None, None]
    skew = np.zeros(axis.shape + (3, ))
    skew[..., 0, 1], skew[..., 0, 2] = -axis[..., 2], axis[..., 1]
    skew[..., 1, 0], skew[..., 1, 2] = axis[..., 2], -axis[..., 0]
    skew[..., 2, 0], skew[..., 2, 1] = -axis[..., 1], axis[..., 0]
    return np.eye(3) + (
        np.sin(angle) * skew + (1 - np.cos(angle)) * (skew @ skew))


def rotation_angle_deg(mat: np.ndarray) -> np.ndarray:
    """Geodesic rotation angle of the rotation part of matrices.

    Args:
        mat: ``(..., 4, 4)`` or ``(..., 3, 3)`` matrices.

    Returns:
        ``(...)`` float64 angles in degrees, in ``[0, 180]``.
    """
    rot = np.asarray(mat, dtype=np.float64)[..., :3, :3]
    cos = (np.trace(rot, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
