"""PerturbCur2Prev: the error has exactly the requested magnitude, is
reproducible per sample with a seed, leaves placeholders and static cameras
alone, survives a flip consistently and is packed into the metainfo."""
import numpy as np
import pytest
import torch

from dfm.datasets.transforms import (MultiFrameRandomFlip, PackDfMInputs,
                                     PerturbCur2Prev, random_rigid_error)
from dfm.geometry import check_rigid, rigid_inverse, rotation_angle_deg


def motion(num: int = 2) -> np.ndarray:
    """Forward motion with some yaw, per preceding frame."""
    out = np.tile(np.eye(4), (num, 1, 1))
    for k in range(num):
        yaw = 0.05 * (k + 1)
        out[k, :3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0],
                          [-np.sin(yaw), 0, np.cos(yaw)]]
        out[k, :3, 3] = [0.1, 0.02, 1.0 * (k + 1)]
    return out


def error_of(results: dict) -> np.ndarray:
    """``cur2prev @ inv(cur2prev_exact)``: the error applied."""
    return results['cur2prev'] @ rigid_inverse(results['cur2prev_exact'])


@pytest.mark.parametrize('rotation_deg, translation', [(0.13, 0.05),
                                                       (2.0, 0.0), (0.0, 0.3)])
def test_error_has_the_requested_magnitude(rotation_deg, translation):
    errors = random_rigid_error(
        np.random.default_rng(0), 64, rotation_deg, translation)
    check_rigid(errors, 'errors')
    np.testing.assert_allclose(
        rotation_angle_deg(errors), rotation_deg, atol=1e-6)
    np.testing.assert_allclose(
        np.linalg.norm(errors[:, :3, 3], axis=1), translation, atol=1e-12)
    results = PerturbCur2Prev(rotation_deg, translation)(
        dict(cur2prev=motion(), sample_idx=3))
    np.testing.assert_array_equal(results['cur2prev_exact'], motion())
    np.testing.assert_allclose(
        rotation_angle_deg(error_of(results)), rotation_deg, atol=1e-6)
    np.testing.assert_allclose(
        np.linalg.norm(error_of(results)[:, :3, 3], axis=1),
        translation,
        atol=1e-9)


def test_directions_are_spread():
    errors = random_rigid_error(np.random.default_rng(1), 2000, 1.0, 1.0)
    # uniform directions: mean ~0, each axis squared ~1/3
    directions = errors[:, :3, 3]
    assert np.abs(directions.mean(0)).max() < 0.06
    np.testing.assert_allclose((directions**2).mean(0), 1 / 3, atol=0.03)


def test_seeded_per_sample_and_fresh_without_seed():
    seeded = PerturbCur2Prev(seed=5)
    first = seeded(dict(cur2prev=motion(), sample_idx=7))['cur2prev']
    again = seeded(dict(cur2prev=motion(), sample_idx=7))['cur2prev']
    other = seeded(dict(cur2prev=motion(), sample_idx=8))['cur2prev']
    np.testing.assert_array_equal(first, again)
    assert not np.allclose(first, other)
    fresh = PerturbCur2Prev(seed=None)
    draws = [fresh(dict(cur2prev=motion()))['cur2prev'] for _ in range(2)]
    assert not np.allclose(*draws)


def test_placeholders_and_static_camera_untouched():
    out = PerturbCur2Prev()(
        dict(
            cur2prev=motion(),
            pose_valid=np.array([True, False]),
            sample_idx=0))
    assert not np.allclose(out['cur2prev'][0], motion()[0])
    np.testing.assert_array_equal(out['cur2prev'][1], motion()[1])
    static = PerturbCur2Prev()(
        dict(cur2prev=np.eye(4)[None], static_camera=True, sample_idx=0))
    np.testing.assert_array_equal(static['cur2prev'], np.eye(4)[None])


def test_flip_mirrors_the_exact_pose_too():
    """After a flip, cur2prev and cur2prev_exact are the mirrored pair, so
    the error between them keeps its magnitude."""
    img = np.zeros((8, 12, 3), np.uint8)
    results = PerturbCur2Prev(0.5, 0.1)(
        dict(
            img=[img, img.copy()],
            cam2img=[np.eye(4), np.eye(4)],
            cur2prev=motion(1),
            sample_idx=2,
            img_shape=(8, 12),
            ori_shape=(8, 12)))
    before = error_of(results).copy()
    flipped = MultiFrameRandomFlip(prob=1.0)(results)
    mirror = np.diag([-1.0, 1, 1, 1])
    np.testing.assert_allclose(flipped['cur2prev_exact'],
                               mirror @ motion(1) @ mirror)
    np.testing.assert_allclose(
        error_of(flipped), mirror @ before @ mirror, atol=1e-12)


def test_packed_into_the_metainfo():
    img = np.zeros((8, 12, 3), np.uint8)
    results = PerturbCur2Prev()(
        dict(
            img=[img, img.copy()],
            cam2img=[np.eye(4), np.eye(4)],
            cur2prev=motion(1),
            sample_idx=0,
            img_shape=(8, 12)))
    packed = PackDfMInputs(keys=['img'])(results)
    meta = packed['data_samples'].metainfo
    np.testing.assert_array_equal(meta['cur2prev_exact'], motion(1))
    assert not np.allclose(meta['cur2prev'], motion(1))
    assert isinstance(packed['inputs']['img'], torch.Tensor)


def test_bad_input():
    with pytest.raises(ValueError, match='rotation_deg'):
        PerturbCur2Prev(rotation_deg=-1)
    with pytest.raises(ValueError, match='translation'):
        PerturbCur2Prev(translation=float('nan'))
    with pytest.raises(ValueError, match='seed'):
        PerturbCur2Prev(seed=-2)
    with pytest.raises(ValueError, match='"cur2prev"'):
        PerturbCur2Prev()(dict(sample_idx=0))
    with pytest.raises(ValueError, match='sample_idx'):
        PerturbCur2Prev()(dict(cur2prev=motion()))
    with pytest.raises(ValueError, match=r'\(N, 4, 4\)'):
        PerturbCur2Prev()(dict(cur2prev=np.eye(4), sample_idx=0))
    with pytest.raises(ValueError, match='pose_valid'):
        PerturbCur2Prev()(
            dict(cur2prev=motion(), pose_valid=[True], sample_idx=0))
    twice = PerturbCur2Prev()(dict(cur2prev=motion(), sample_idx=0))
    with pytest.raises(ValueError, match='twice'):
        PerturbCur2Prev()(twice)
