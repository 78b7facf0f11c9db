"""The geometric pose estimator (PnP + direct photometric alignment)
against exact synthetic poses, on the shared real pair, and its bad-input
behaviour."""

import numpy as np
import pytest

from dfm.datasets.transforms.pose_noise import random_rigid_error
from dfm.geometry import (PoseEstimationError, estimate_cur2prev_geometric,
                          lidar_depth_map, refine_cur2prev_photometric,
                          rigid_inverse, rotation_angle_deg)


def _errors(pose, ref):
    return (float(rotation_angle_deg(rigid_inverse(ref) @ pose)),
            float(np.linalg.norm(pose[:3, 3] - ref[:3, 3])))


def test_recovers_the_exact_synthetic_pose(synthetic_pair):
    """Measured (``tools/pose_diagnosis.py estimator``, this pair): PnP
    0.015 deg / 0.80 cm, refined 0.012 deg / 0.51 cm of 2.11 m."""
    pair = synthetic_pair
    truth = pair['cur2prev']
    motion = np.linalg.norm(truth[:3, 3])
    pose, info = estimate_cur2prev_geometric(pair['img_cur'], pair['img_prev'],
                                             pair['depth'], pair['cam2img'])
    assert info['source'] == 'pnp' and np.isfinite(pose).all()
    rot, trans = _errors(pose, truth)
    # the targets on clean synthetic data with the true depth
    assert rot <= 0.2 and trans <= 0.05 * motion
    cand = info['candidates']['pnp']
    assert cand['cost_final'] <= cand['cost_initial']
    # the refinement does not undo PnP: at most as far from the truth
    _, trans_pnp = _errors(cand['start'], truth)
    assert trans <= trans_pnp + 0.005


def test_refines_a_noisy_given_pose(synthetic_pair):
    """A given pose with the study's 10x noise (1.3 deg / 0.5 m) refined by
    direct alignment alone ends at most half as far from the truth."""
    pair = synthetic_pair
    truth = pair['cur2prev']
    rng = np.random.default_rng(0)
    given = random_rigid_error(rng, 1, 1.3, 0.5)[0] @ truth
    rot0, trans0 = _errors(given, truth)
    refined, info = refine_cur2prev_photometric(pair['img_cur'],
                                                pair['img_prev'],
                                                pair['depth'], pair['cam2img'],
                                                given)
    rot, trans = _errors(refined, truth)
    assert rot <= 0.5 * rot0 and trans <= 0.5 * trans0
    assert info['cost_final'] < info['cost_initial']


def test_real_pair_with_lidar_matches_the_pnp_re_estimate(real_kitti_pair):
    """Full resolution, LiDAR depth: the refined pose stays within 0.05 deg
    / 2 cm of the PnP re-estimate (measured 0.019 deg / 0.28 cm), and the
    stored pose (0.12 deg / 5.7 cm off) is refined to within the same
    bounds."""
    pair = real_kitti_pair
    depth = lidar_depth_map(pair['points'],
                            pair['cam2img'] @ pair['lidar2cam'],
                            pair['img_cur'].shape[:2])
    ref = pair['cur2prev_re_estimated']
    pose, info = estimate_cur2prev_geometric(
        pair['img_cur'],
        pair['img_prev'],
        depth,
        pair['cam2img'],
        init_cur2prev=pair['cur2prev_stored'])
    for name in ('pnp', 'init'):
        rot, trans = _errors(info['candidates'][name]['cur2prev'], ref)
        assert rot <= 0.05 and trans <= 0.02, name
    rot, trans = _errors(pose, ref)
    assert rot <= 0.05 and trans <= 0.02


def test_static_pair_gives_the_identity_with_a_warning(synthetic_pair,
                                                       warnings_logged):
    img = synthetic_pair['img_cur']
    pose, info = estimate_cur2prev_geometric(img, img.copy(),
                                             synthetic_pair['depth'],
                                             synthetic_pair['cam2img'])
    np.testing.assert_array_equal(pose, np.eye(4))
    assert info['source'] == 'static'
    assert any('identical' in msg for msg in warnings_logged())


def test_too_few_features(synthetic_pair, warnings_logged):
    flat = np.full_like(synthetic_pair['img_cur'], 128)
    args = (flat, flat[:, ::-1].copy() + 1, synthetic_pair['depth'],
            synthetic_pair['cam2img'])
    with pytest.raises(PoseEstimationError) as err:
        estimate_cur2prev_geometric(*args)
    assert '\n' not in str(err.value) and 'matches' in str(err.value)
    pose, info = estimate_cur2prev_geometric(*args, on_failure='identity')
    np.testing.assert_array_equal(pose, np.eye(4))
    assert info['source'] == 'fallback' and info['features_error']
    assert any('PnP failed' in msg for msg in warnings_logged())


@pytest.mark.parametrize('case', [
    'depth_shape', 'depth_nan', 'float_image', 'channels', 'on_failure',
    'cur2prev'
])
def test_bad_input_one_line_errors(synthetic_pair, case):
    pair = dict(synthetic_pair)
    kwargs = {}
    if case == 'depth_shape':
        pair['depth'] = pair['depth'][:-1]
        match = 'depth_cur: expected the current image size'
    elif case == 'depth_nan':
        pair['depth'] = pair['depth'].copy()
        pair['depth'][0, 0] = np.nan
        match = 'non-finite'
    elif case == 'float_image':
        pair['img_cur'] = pair['img_cur'] / 255.
        match = 'img_cur: expected a uint8'
    elif case == 'channels':
        pair['img_prev'] = pair['img_prev'][..., 0]
        match = 'expected the same channels'
    elif case == 'on_failure':
        kwargs['on_failure'] = 'ignore'
        match = 'on_failure must be one of'
    else:
        kwargs['init_cur2prev'] = np.full((4, 4), 2.)
        match = 'cur2prev'
    with pytest.raises(ValueError, match=match) as err:
        estimate_cur2prev_geometric(pair['img_cur'], pair['img_prev'],
                                    pair['depth'], pair['cam2img'], **kwargs)
    assert '\n' not in str(err.value)


def test_refinement_bad_input_and_out_of_view(synthetic_pair):
    pair = synthetic_pair
    args = (pair['img_cur'], pair['img_prev'])
    with pytest.raises(ValueError, match='depth_cur: expected'):
        refine_cur2prev_photometric(*args, pair['depth'].T, pair['cam2img'],
                                    np.eye(4))
    with pytest.raises(ValueError, match='pixels with a depth > 0'):
        refine_cur2prev_photometric(*args, np.zeros_like(pair['depth']),
                                    pair['cam2img'], np.eye(4))
    # a pose that turns the camera around sees no point: every point costs
    # the out-of-view residual 1 (Huber 0.1: 0.095), no step lowers it, and
    # the pose comes back unchanged and finite
    away = np.diag([-1., 1., -1., 1.])
    pose, info = refine_cur2prev_photometric(
        *args, pair['depth'], pair['cam2img'], away, levels=2, iterations=3)
    np.testing.assert_allclose(pose, away, atol=1e-12)
    assert info['valid_fraction'] == 0
    assert info['cost_final'] == pytest.approx(0.1 * (1 - 0.05))
