"""DfMPoseMetric: known translation and rotation errors, the exact-pose target
and the given pose's errors, skipped frames, empty sets and bad input."""
import math

import numpy as np
import pytest
import torch
from mmdet3d.registry import METRICS
from mmdet3d.structures import Det3DDataSample
from scipy.spatial.transform import Rotation

from dfm.evaluation import DfMPoseMetric
from dfm.geometry import rigid_inverse


def _pose(rotvec_deg=(0., 0., 0.), t=(0., 0., 0.)):
    mat = np.eye(4)
    mat[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    mat[:3, 3] = t
    return mat


def _sample(pred, cur2prev, exact=None, pose_valid=None, static=False):
    meta = dict(
        cur2prev=np.stack(cur2prev).astype(np.float64), static_camera=static)
    if exact is not None:
        meta['cur2prev_exact'] = np.stack(exact).astype(np.float64)
    if pose_valid is not None:
        meta['pose_valid'] = np.array(pose_valid, dtype=bool)
    sample = Det3DDataSample(metainfo=meta)
    sample.pred_cur2prev = torch.tensor(np.stack(pred), dtype=torch.float32)
    return sample.to_dict()


# a forward-driving camera: the preceding camera is ~1 m behind, turned 2 deg
GT = _pose((0., 2., 0.), (0.1, 0., 1.0))
GT2 = _pose((1., -3., 0.5), (0.2, -0.05, 2.0))


def test_known_translation_and_rotation_errors():
    metric = METRICS.build(dict(type='DfMPoseMetric'))
    metric.dataset_meta = {}
    metric.process(
        {},
        [
            # t shifted by 0.3 m, R exact
            _sample([_pose(t=(0., 0.3, 0.)) @ GT], [GT]),
            # R_pred = R_gt Rz(5 deg), t exact: R_pred^T R_gt = Rz(-5 deg)
            _sample([GT @ _pose((0., 0., 5.))], [GT]),
        ])
    # exact, as float32 (rounding must not show as a rotation error)
    metric.process({}, [_sample([GT2], [GT2])])
    out = metric.evaluate(size=3)
    assert out['pose/num_frames'] == 3
    assert out['pose/trans_err_mean'] == pytest.approx(0.1, abs=1e-6)
    assert out['pose/trans_err_median'] == pytest.approx(0.0, abs=1e-6)
    assert out['pose/rot_err_mean'] == pytest.approx(5 / 3, abs=1e-5)
    assert out['pose/rot_err_median'] == pytest.approx(0.0, abs=1e-5)
    assert not any(k.startswith('pose/given') for k in out)
    # the motion's size: |t| and angle of GT (twice) and GT2
    norms = [np.linalg.norm(GT[:3, 3])] * 2 + [np.linalg.norm(GT2[:3, 3])]
    angle2 = np.degrees(Rotation.from_matrix(GT2[:3, :3]).magnitude())
    assert out['pose/motion_trans_mean'] == pytest.approx(np.mean(norms))
    assert out['pose/motion_rot_mean'] == pytest.approx(
        (2 * 2.0 + angle2) / 3, abs=1e-6)
    assert out['pose/trans_err_ratio'] == pytest.approx(0.1 / np.mean(norms))


def test_moving_frames_relative_errors():
    """Only frames moving >= min_motion_m enter the ``moving_*`` figures:
    a stopped frame (0.1 m) with a large relative error is left out."""
    stopped = _pose(t=(0., 0., 0.1))
    metric = METRICS.build(dict(type='DfMPoseMetric', min_motion_m=0.5))
    metric.dataset_meta = {}
    metric.process({}, [
        _sample([_pose(t=(0., 0.1, 0.)) @ GT2], [GT2]),
        _sample([_pose(t=(0.3, 0., 0.)) @ GT], [GT]),
        _sample([_pose(t=(0.3, 0., 0.)) @ GT @ _pose((0., 0., 4.))], [GT]),
        _sample([_pose()], [stopped]),
    ])
    out = metric.evaluate(size=4)
    assert out['pose/moving_num_frames'] == 3
    rel = sorted([0.1 / np.linalg.norm(GT2[:3, 3])] +
                 [0.3 / np.linalg.norm(GT[:3, 3])] * 2)
    assert out['pose/moving_trans_err_rel_median'] == pytest.approx(
        rel[1], abs=1e-6)
    assert out['pose/moving_rot_err_median'] == pytest.approx(0., abs=1e-4)
    with pytest.raises(ValueError, match='min_motion_m must be > 0'):
        METRICS.build(dict(type='DfMPoseMetric', min_motion_m=0))


def test_exact_target_and_given_errors():
    """With ``cur2prev_exact`` the target is the exact pose, and the given
    (noisy) ``cur2prev`` gets its own errors."""
    noisy = _pose(t=(0.4, 0., 0.)) @ GT @ _pose((0., 0., 3.))
    noisy2 = GT2 @ _pose((2., 0., 0.))
    metric = DfMPoseMetric()
    metric.process(
        {},
        [
            # the prediction removed the noise exactly
            _sample([GT, GT2], [noisy, noisy2], exact=[GT, GT2]),
            # the prediction copied the noisy pose of frame 0
            _sample([noisy], [noisy], exact=[GT]),
        ])
    out = metric.compute_metrics(metric.results)
    assert out['num_frames'] == 3
    assert out['trans_err_mean'] == pytest.approx(0.4 / 3, abs=1e-6)
    assert out['rot_err_mean'] == pytest.approx(1.0, abs=1e-5)
    assert out['rot_err_median'] == pytest.approx(0.0, abs=1e-5)
    assert out['given_num_frames'] == 3
    # given errors: (0.4 m, 3 deg), (0, 2 deg), (0.4 m, 3 deg)
    assert out['given_trans_err_mean'] == pytest.approx(0.8 / 3, abs=1e-9)
    assert out['given_trans_err_median'] == pytest.approx(0.4, abs=1e-9)
    assert out['given_rot_err_mean'] == pytest.approx(8 / 3, abs=1e-9)
    assert out['given_rot_err_median'] == pytest.approx(3.0, abs=1e-9)


def test_invalid_and_static_frames_are_skipped():
    far_off = _pose((0., 40., 0.), (5., 5., 5.))
    metric = DfMPoseMetric()
    metric.process(
        {},
        [
            # frame 1 has no pose: its prediction is not scored
            _sample([_pose(t=(0.2, 0., 0.)) @ GT, far_off], [GT, np.eye(4)],
                    pose_valid=[True, False]),
            # static camera (current frame standing in): nothing scored
            _sample([far_off], [np.eye(4)], static=True),
        ])
    out = metric.compute_metrics(metric.results)
    assert out['num_frames'] == 1
    assert out['trans_err_mean'] == pytest.approx(0.2, abs=1e-6)
    assert out['trans_err_median'] == pytest.approx(0.2, abs=1e-6)
    assert out['rot_err_mean'] == pytest.approx(0.0, abs=1e-5)


def test_no_frame_gives_nan_with_warning(warnings_logged):
    metric = DfMPoseMetric()
    metric.process({}, [_sample([GT], [np.eye(4)], static=True)])
    out = metric.compute_metrics(metric.results)
    assert any('no evaluated frame' in m for m in warnings_logged())
    assert out['num_frames'] == 0
    for key in ('trans_err_mean', 'trans_err_median', 'rot_err_mean',
                'rot_err_median'):
        assert math.isnan(out[key])


def test_direction_matters():
    """A prediction of prev2cur instead of cur2prev is scored as wrong: the
    errors are those of the inverse transform."""
    metric = DfMPoseMetric()
    metric.process({}, [_sample([rigid_inverse(GT)], [GT])])
    out = metric.compute_metrics(metric.results)
    inv = rigid_inverse(GT)
    assert out['trans_err_mean'] == pytest.approx(
        np.linalg.norm(inv[:3, 3] - GT[:3, 3]), abs=1e-6)
    assert out['rot_err_mean'] == pytest.approx(4.0, abs=1e-5)


@pytest.mark.parametrize('make, match', [
    (lambda s: s.pop('pred_cur2prev'), 'pred_cur2prev'),
    (lambda s: s.update(pred_cur2prev=torch.eye(4)), r'\(N, 4, 4\)'),
    (lambda s: s.update(pred_cur2prev=torch.eye(4).repeat(2, 1, 1)),
     'one \\(N, 4, 4\\) shape'),
    (lambda s: s.update(
        pred_cur2prev=torch.diag(torch.tensor([-1., 1., 1., 1.]))[None]),
     'determinant'),
    (lambda s: s.update(pred_cur2prev=torch.full(
        (1, 4, 4), np.nan)), 'non-finite'),
    (lambda s: s.update(pred_cur2prev='eye'), 'tensor or array'),
    (lambda s: s.update(pose_valid=np.array([1])), 'pose_valid'),
    (lambda s: s.update(pose_valid=np.array([True, True])), 'pose_valid'),
    (lambda s: s.update(cur2prev_exact=np.eye(4)[None] * 2), 'cur2prev_exact'),
])
def test_bad_input(make, match):
    sample = _sample([GT], [GT])
    make(sample)
    with pytest.raises(ValueError, match=match):
        DfMPoseMetric().process({}, [sample])
