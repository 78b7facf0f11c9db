"""The pose-free diagnosis (tools/pose_diagnosis.py) on a small scale: a
free pose converges from the identity without the auto-mask, and
PoseFreeHead overfits one pair with the fixes the diagnosis supports while
the configured head does not; the issue's final pose sits on a plateau of the
photometric loss (no gradient).

The pair: the first synthetic pair of seed 99 rendered at 1/4 of KITTI's
size and halved once (155x47 pixels), its exact depth and pose (3.6 deg /
2.2 m of motion).
"""
import math
import sys
from pathlib import Path

import pytest
import torch

from dfm.geometry import pose_matrix, quaternion_to_matrix

TOOLS = Path(__file__).resolve().parents[2] / 'tools'
sys.path.insert(0, str(TOOLS))
import pose_diagnosis as diag  # noqa: E402
import pose_diagnosis_data as data  # noqa: E402


@pytest.fixture(scope='module')
def pair():
    raw = data.synthetic_raw_pairs(99, 1, 0.25)[0]
    return data.to_loss_pair(raw, downsample=1)


def _free(pair, variant, steps=150):
    levels = data.loss_levels(pair, data.VARIANTS[variant])
    pose = diag.optimize_free(levels, torch.eye(4, dtype=torch.float64), steps,
                              2e-3, 3e-2)
    return data.errors(pose, pair['cur2prev'])


def test_free_pose_converges_from_the_identity(pair):
    """Without the auto-mask, L1 reaches the pose from the identity; the
    configured loss (SSIM + L1, auto-masked) stays far from it."""
    motion = pair['cur2prev'][:3, 3].norm().item()
    rot, trans = _free(pair, 'l1 no-automask')
    assert rot < 0.3 and trans < 0.05 * motion
    rot, trans = _free(pair, 'ssim+l1')
    assert trans > 0.2 * motion


def test_head_overfits_one_pair_with_metric_translation(pair):
    """The fix the diagnosis supports: rotation at output scale 0.01, the
    translation at 0.1 m per raw unit, no auto-mask, the photometric loss
    averaged over 4 pyramid levels; before the fix (0.1 for both, auto-mask,
    one scale) the head does not learn the motion in the same steps."""
    feats = data.backbone_features([pair], 'random', 0)
    motion = pair['cur2prev'][:3, 3].norm().item()
    fixed = diag.overfit_head(
        [pair], feats, diag.HEAD_VARIANTS['rot 0.01 / trans 0.1 m, pyramid4'],
        200, 1e-3, 0)[-1]
    assert fixed['rot_deg'] < 0.5 and fixed['trans_m'] < 0.1 * motion
    before = diag.HEAD_VARIANTS['one scale 0.1 (before the fix)']
    configured = diag.overfit_head([pair], feats, before, 200, 1e-3, 0)[-1]
    assert configured['trans_m'] > 0.5 * motion


def test_issue_pose_is_on_the_identity_plateau(pair):
    """At the ~107 deg the fine-tuned head ended at, every pixel leaves the
    view: the loss is the identity error and its gradient is exactly 0."""
    levels = data.loss_levels(pair, data.VARIANTS['ssim+l1'])
    quat = torch.tensor(
        diag.ISSUE_QUATERNION, dtype=torch.float64, requires_grad=True)
    pose = pose_matrix(quaternion_to_matrix(quat), pair['cur2prev'][:3, 3])
    loss = levels(pose)
    loss.backward()
    # at the identity the float32 resampling can undercut the identity error
    # of a few pixels by rounding, hence the relative 1e-5
    assert loss.item() == pytest.approx(
        levels(torch.eye(4, dtype=torch.float64)).item(), rel=1e-5)
    assert quat.grad.abs().max() == 0


def test_parse_args_errors():
    with pytest.raises(SystemExit):
        diag.parse_args(['free', '--pairs', '-1'])
    with pytest.raises(SystemExit):
        diag.parse_args(['nonsense'])


def test_detector_diagnosis_on_a_small_split(synthetic_tree):
    """The ``detector`` subcommand on the released model's own inputs: the
    loss scan along each axis from the identity and a fresh head fitted
    with each loss; asking for more moving samples than the split has is a
    clear error."""
    import pose_diagnosis_detector as det
    args = diag.parse_args([
        'detector', '--data-root',
        str(synthetic_tree), '--detector-samples', '2', '--steps', '2',
        '--detector-scales', '0.1'
    ])
    out = det.detector(args)
    scan = out['landscape']
    assert out['samples'] == 2 and out['motion_median_m'] >= det.MIN_MOTION_M
    assert set(scan['axes']) == {'x', 'y', 'z'}
    values = [scan['identity'], scan['exact']] + sum(scan['axes'].values(), [])
    assert all(math.isfinite(v) and v > 0 for v in values)
    assert list(out['fits']) == [
        'photometric, 0.1 m per raw unit', 'l1 pose, 0.1 m per raw unit'
    ]
    for fit in out['fits'].values():
        assert [h['step'] for h in fit['history']] == [1, 2]
    assert out['fitted_samples'] == 1 and set(
        out['baseline']) == {'train', 'held_out'}
    args.detector_samples = 3
    with pytest.raises(ValueError, match='2 val samples of a camera moving'):
        det.detector(args)


def test_detector_mean_baseline_is_the_constant_prediction():
    """The baseline predicts the fitted samples' mean translation, no
    rotation: motions of 1 and 3 m give 2 m, 100 % and 33 % off them (the
    lower middle value is the median) and exact on a 2 m held-out pair."""
    import pose_diagnosis_detector as det

    def poses(*forward):
        out = torch.eye(4, dtype=torch.float64).repeat(len(forward), 1, 1, 1)
        out[:, 0, 2, 3] = torch.tensor(forward, dtype=torch.float64)
        return dict(gt=out)

    base = det.mean_baseline(poses(1., 3.), poses(2.))
    assert base['train'] == [0.0, pytest.approx(1 / 3)]
    assert base['held_out'] == [0.0, 0.0]


def test_geometric_diagnosis_on_a_small_split(synthetic_tree):
    """The ``geometric`` subcommand: every variant of the estimator on the
    released model's pass-1 depth, per moving frame (a frame the estimator
    cannot handle falls back to the identity: 100 % of its motion, never a
    NaN)."""
    import pose_diagnosis_geometric as geo
    args = diag.parse_args([
        'geometric', '--data-root',
        str(synthetic_tree), '--geometric-samples', '1'
    ])
    out = geo.geometric(args)
    assert out['frames'] == 1 and out['motion_median_m'] >= geo.MIN_MOTION_M
    assert list(out['variants']) == list(geo.VARIANTS)
    for row in out['variants'].values():
        assert math.isfinite(row['trans_rel_median'])
        assert math.isfinite(row['rot_median_deg'])
        assert 0 <= row['within_5_percent'] <= 1 and row['fallback'] in (0, 1)
    with pytest.raises(SystemExit):
        diag.parse_args(['geometric', '--max-depth-rel-std', '0'])
