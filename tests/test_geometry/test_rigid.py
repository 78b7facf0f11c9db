import numpy as np
import pytest
import torch

from dfm.geometry import (check_rigid, relative_pose, rigid_inverse,
                          rotation_angle_deg)


def _pose(yaw_deg, t):
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    mat = np.eye(4)
    mat[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    mat[:3, 3] = t
    return mat


def test_rigid_inverse_numpy_and_torch_round_trip():
    pose = _pose(7.3, [0.21, 0.06, 0.96])
    np.testing.assert_allclose(
        rigid_inverse(pose) @ pose, np.eye(4), atol=1e-12)
    batch = torch.from_numpy(np.stack([pose, _pose(-3, [1, 2, 3])]))
    inv = rigid_inverse(batch)
    assert inv.dtype == torch.float64 and inv.shape == (2, 4, 4)
    torch.testing.assert_close(
        inv @ batch,
        torch.eye(4, dtype=torch.float64).expand(2, 4, 4))


def test_relative_pose_recovers_motion():
    cur2prev = _pose(7.3, [0.21, 0.06, 0.96])
    prev2global = _pose(40.0, [10.0, 0.5, -3.0])
    cur2global = prev2global @ cur2prev
    np.testing.assert_allclose(
        relative_pose(cur2global, prev2global), cur2prev, atol=1e-12)
    assert rotation_angle_deg(cur2prev) == pytest.approx(7.3)


@pytest.mark.parametrize('bad, message', [
    (np.full((4, 4), np.nan), 'non-finite'),
    (np.diag([2.0, 1, 1, 1]), 'not orthonormal'),
    (np.diag([-1.0, 1, 1, 1]), 'determinant'),
    (np.eye(3), 'shape'),
])
def test_check_rigid_rejects(bad, message):
    with pytest.raises(ValueError, match=message):
        check_rigid(bad, name='pose.txt line 3')
    with pytest.raises(ValueError, match='pose.txt line 3'):
        check_rigid(bad, name='pose.txt line 3')


def test_check_rigid_accepts_batches():
    check_rigid(np.stack([_pose(1, [0, 0, 1]), np.eye(4)]))
    bad_last_row = np.eye(4)
    bad_last_row[3, 0] = 0.5
    with pytest.raises(ValueError, match='last row'):
        check_rigid(bad_last_row)
