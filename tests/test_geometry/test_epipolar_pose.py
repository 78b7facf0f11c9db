"""The epipolar pose estimator (rotation and direction from every match,
the length from the depth-backed ones): analytic cases, exact synthetic
poses with a depth known only in places, and its bad input."""

import numpy as np
import pytest

from dfm.geometry import (PoseEstimationError, epipolar_inliers,
                          estimate_cur2prev_epipolar,
                          estimate_cur2prev_geometric, rigid_inverse,
                          rotation_angle_deg)
from dfm.geometry.epipolar_pose import _scale, sampson_px


def _errors(pose, ref):
    return (float(rotation_angle_deg(rigid_inverse(ref) @ pose)),
            float(np.linalg.norm(pose[:3, 3] - ref[:3, 3])))


def test_sampson_distance_of_a_vertical_offset_in_a_rectified_pair():
    """Pure x translation (rectified): epipolar lines are image rows and a
    match ``d`` pixels off its row is ``d / sqrt(2)`` pixels (Sampson) from
    the geometry."""
    focal = 500.
    ray_cur = np.array([[0.1, 0.02, 1.], [0.3, -0.1, 1.]])
    ray_prev = ray_cur + np.array([[-0.05, 1 / focal, 0.], [-0.2, 0., 0.]])
    dist = sampson_px(
        np.eye(3), np.array([-0.5, 0., 0.]), ray_cur, ray_prev, focal)
    np.testing.assert_allclose(np.abs(dist), [1 / np.sqrt(2), 0.], atol=1e-12)
    cam2img = np.eye(4)
    cam2img[:3, :3] = [[focal, 0, 320], [0, focal, 96], [0, 0, 1]]
    uv_cur = ray_cur[:, :2] * focal + [320, 96]
    uv_prev = ray_prev[:, :2] * focal + [320, 96]
    pose = np.eye(4)
    pose[0, 3] = -0.5
    for threshold, expected in ((0.72, [True, True]), (0.70, [False, True])):
        np.testing.assert_array_equal(
            epipolar_inliers(pose, uv_cur, uv_prev, cam2img, cam2img,
                             threshold), expected)


def test_scale_of_exact_rays_is_exact():
    """Points moved by ``R X + s t`` with ``|t| = 1``: the weighted median
    of the per-point scales is ``s`` (float64, exact data)."""
    rng = np.random.default_rng(0)
    points = rng.uniform([-5, -2, 5], [5, 2, 30], size=(40, 3))
    angle = np.deg2rad(2.)
    rot = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0],
                    [-np.sin(angle), 0, np.cos(angle)]])
    direction = np.array([0.1, -0.02, -1.])
    direction /= np.linalg.norm(direction)
    moved = points @ rot.T + 2.5 * direction
    rays = moved / moved[:, 2:]
    assert _scale(rot, direction, points, rays) == pytest.approx(2.5, abs=1e-9)


def test_recovers_the_exact_pose_with_depth_only_nearby(synthetic_pair):
    """The depth is known only within 30 m (the far backdrop, where most
    matches are, has none: as a network is unsure there):
    the rotation comes from every match and the length from the backed
    ones; the issue's geometric targets hold (0.2 deg, 5 % of the motion),
    also after direct alignment."""
    pair = synthetic_pair
    truth = pair['cur2prev']
    motion = np.linalg.norm(truth[:3, 3])
    depth = pair['depth'].copy()
    depth[depth > 30] = 0
    pose, info = estimate_cur2prev_epipolar(pair['img_cur'], pair['img_prev'],
                                            depth, pair['cam2img'])
    assert info['num_depth_points'] < info['num_inliers']
    rot, trans = _errors(pose, truth)
    assert rot <= 0.2 and trans <= 0.05 * motion
    refined, info = estimate_cur2prev_geometric(
        pair['img_cur'],
        pair['img_prev'],
        depth,
        pair['cam2img'],
        features='epipolar')
    assert info['source'] == 'epipolar'
    rot, trans = _errors(refined, truth)
    assert rot <= 0.2 and trans <= 0.05 * motion


@pytest.mark.parametrize('ratio, accepted', [(0., True), (1.01, False)])
def test_refinement_rejected_when_it_loses_the_matches(synthetic_pair, ratio,
                                                       accepted):
    """``refine_min_inlier_ratio`` above 1 rejects every refinement (the
    start is returned as it is), 0 accepts every one."""
    pair = synthetic_pair
    pose, info = estimate_cur2prev_geometric(
        pair['img_cur'],
        pair['img_prev'],
        pair['depth'],
        pair['cam2img'],
        features='epipolar',
        refine_min_inlier_ratio=ratio)
    cand = info['candidates']['epipolar']
    assert cand['accepted'] is accepted
    if not accepted:
        np.testing.assert_array_equal(pose, cand['start'])
        assert cand['cost_final'] == cand['cost_initial']


@pytest.mark.parametrize('case', ['flat', 'no_depth'])
def test_too_little_evidence_one_line_errors(synthetic_pair, case):
    pair = synthetic_pair
    img_cur, img_prev, depth = pair['img_cur'], pair['img_prev'], pair['depth']
    if case == 'flat':
        img_cur = np.full_like(img_cur, 128)
        img_prev = img_cur[:, ::-1].copy() + 1
        expected = 'image matches'
    else:
        depth = np.zeros_like(depth)
        expected = 'have a depth'
    with pytest.raises(PoseEstimationError) as err:
        estimate_cur2prev_epipolar(img_cur, img_prev, depth, pair['cam2img'])
    assert '\n' not in str(err.value) and expected in str(err.value)


def test_bad_input(synthetic_pair):
    pair = synthetic_pair
    with pytest.raises(ValueError, match='depth_map_cur: expected'):
        estimate_cur2prev_epipolar(pair['img_cur'], pair['img_prev'],
                                   pair['depth'][:-1], pair['cam2img'])
    with pytest.raises(ValueError, match='features must be one of'):
        estimate_cur2prev_geometric(
            pair['img_cur'],
            pair['img_prev'],
            pair['depth'],
            pair['cam2img'],
            features='orb')
