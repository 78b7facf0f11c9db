"""Rotation parameterizations (dfm.geometry.rotation): scipy as the
reference, round trips, sign invariance, degenerate quaternions."""
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dfm.geometry.rotation import (axis_angle_to_matrix, euler_to_matrix,
                                   matrix_to_euler, matrix_to_quaternion,
                                   normalize_quaternion, pose_matrix,
                                   quaternion_multiply, quaternion_to_matrix,
                                   rotation_angle_deg)


def _random_quaternions(num, seed=0):
    """Unnormalized quaternions of random norms, plus rotations near 180 deg
    about each axis (w ~ 0: the other branches of Shepperd's method)."""
    gen = torch.Generator().manual_seed(seed)
    quat = torch.randn(num, 4, generator=gen, dtype=torch.float64)
    quat = quat * torch.rand(num, 1, generator=gen, dtype=torch.float64) * 5
    near_pi = torch.tensor([[1e-3, 1., 0.01, -0.02], [1e-3, 0.02, -1., 0.01],
                            [-1e-3, 0.01, 0.02, 1.]],
                           dtype=torch.float64)
    return torch.cat([quat + 0.1 * quat.sign(), near_pi])


def test_quaternion_to_matrix_matches_scipy():
    quat = _random_quaternions(64)
    mat = quaternion_to_matrix(quat)
    # scipy's quaternions are scalar last
    expected = Rotation.from_quat(quat[:, [1, 2, 3, 0]].numpy()).as_matrix()
    np.testing.assert_allclose(mat.numpy(), expected, atol=1e-12)
    eye = torch.eye(3, dtype=torch.float64).expand_as(mat)
    torch.testing.assert_close(mat.transpose(-1, -2) @ mat, eye)
    torch.testing.assert_close(
        torch.linalg.det(mat), torch.ones_like(mat[:, 0, 0]))


def test_quaternion_round_trip_and_sign_invariance():
    quat = _random_quaternions(64, seed=1).view(-1, 1, 4)  # leading dims
    unit = normalize_quaternion(quat)
    torch.testing.assert_close(
        unit.norm(dim=-1), torch.ones_like(unit[..., 0]))
    # q and -q: the same rotation
    torch.testing.assert_close(
        quaternion_to_matrix(-quat), quaternion_to_matrix(quat))
    back = matrix_to_quaternion(quaternion_to_matrix(quat))
    assert (back[..., 0] >= 0).all()
    canonical = torch.where(unit[..., :1] < 0, -unit, unit)
    torch.testing.assert_close(back, canonical, atol=1e-12, rtol=0)
    # and from matrices: scipy's random rotations
    mats = torch.from_numpy(Rotation.random(50, random_state=2).as_matrix())
    torch.testing.assert_close(
        quaternion_to_matrix(matrix_to_quaternion(mats)), mats)


def test_quaternion_multiply_composes_rotations():
    quat_a = _random_quaternions(20, seed=3)[:20]
    quat_b = _random_quaternions(20, seed=4)[:20]
    product = quaternion_multiply(quat_a, quat_b)
    torch.testing.assert_close(
        quaternion_to_matrix(product),
        quaternion_to_matrix(quat_a) @ quaternion_to_matrix(quat_b))


def test_euler_matches_scipy_and_round_trips():
    gen = torch.Generator().manual_seed(5)
    angles = (torch.rand(100, 3, generator=gen, dtype=torch.float64) * 2 -
              1) * torch.tensor([math.pi, math.pi / 2 - 1e-3, math.pi])
    mat = euler_to_matrix(angles)
    expected = Rotation.from_euler('xyz', angles.numpy()).as_matrix()
    np.testing.assert_allclose(mat.numpy(), expected, atol=1e-12)
    torch.testing.assert_close(matrix_to_euler(mat), angles)
    # the KITTI ego-motion scale: 7 deg of yaw is ry
    yaw = euler_to_matrix(torch.tensor([0., math.radians(7.3), 0.]))
    assert yaw[0, 2] == pytest.approx(math.sin(math.radians(7.3)))


def test_euler_gimbal_lock_is_defined():
    locked = torch.tensor([[0.3, math.pi / 2, -0.2], [0.1, -math.pi / 2, 0.4]],
                          dtype=torch.float64)
    mat = euler_to_matrix(locked)
    back = matrix_to_euler(mat)
    assert torch.isfinite(back).all()
    assert (back[:, 0] == 0).all()
    torch.testing.assert_close(euler_to_matrix(back), mat)


@pytest.mark.parametrize('scale', [0.0, 1e-9, 1e-30])
def test_degenerate_quaternion_is_identity_with_finite_gradient(scale):
    quat = (torch.tensor([[0.3, -0.2, 0.5, 0.1]], dtype=torch.float64) *
            scale).requires_grad_()
    mat = quaternion_to_matrix(quat)
    unit = normalize_quaternion(quat)
    torch.testing.assert_close(mat[0], torch.eye(3, dtype=torch.float64))
    torch.testing.assert_close(unit[0], unit.new_tensor([1., 0., 0., 0.]))
    (mat.sum() + unit.sum()).backward()
    assert torch.isfinite(quat.grad).all()
    # just above the threshold the ordinary formula applies
    tiny = torch.tensor([[0., 0., 1e-5, 0.]], dtype=torch.float64)
    torch.testing.assert_close(
        quaternion_to_matrix(tiny)[0],
        torch.diag(tiny.new_tensor([-1., 1., -1.])))


def test_pose_matrix_and_bad_input():
    rot = euler_to_matrix(torch.zeros(2, 5, 3))
    pose = pose_matrix(rot, torch.ones(2, 5, 3, dtype=torch.float64))
    assert pose.shape == (2, 5, 4, 4) and pose.dtype == torch.float64
    torch.testing.assert_close(pose[0, 0, 3], pose.new_tensor([0, 0, 0, 1.]))
    with pytest.raises(ValueError, match='translation'):
        pose_matrix(rot, torch.ones(2, 4, 3))
    with pytest.raises(ValueError, match='quat'):
        quaternion_to_matrix(torch.ones(3, 3))
    with pytest.raises(ValueError, match='mat'):
        matrix_to_quaternion(torch.ones(3, 4))
    with pytest.raises(ValueError, match='angles'):
        euler_to_matrix(torch.ones(4))


def test_axis_angle_to_matrix_matches_scipy():
    rng = np.random.default_rng(0)
    axis = rng.standard_normal((2, 5, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(-math.pi, math.pi, (2, 5))
    mats = axis_angle_to_matrix(axis, angle)
    assert mats.shape == (2, 5, 3, 3) and mats.dtype == np.float64
    expected = Rotation.from_rotvec(
        (axis * angle[..., None]).reshape(-1, 3)).as_matrix()
    np.testing.assert_allclose(mats.reshape(-1, 3, 3), expected, atol=1e-12)
    np.testing.assert_allclose(
        rotation_angle_deg(axis_angle_to_matrix(axis[0], 0.3)),
        np.full(5, math.degrees(0.3)),
        atol=1e-9)
    with pytest.raises(ValueError, match='axis'):
        axis_angle_to_matrix(np.ones(2), 0.1)
