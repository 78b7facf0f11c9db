"""tools/train.py, tools/test.py, mmdet3d's shipped test tool, mim,
distributed CPU training (tools/dist_train.sh, gloo) and resume, on the quick
config and a tiny synthetic tree (runs shared through conftest fixtures)."""
import math
import re

import pytest
import torch

import dfm  # noqa: F401  (allow-lists mmengine's checkpoint content)

CLASSES = ('Pedestrian', 'Cyclist', 'Car')
DEPTH_KEYS = [
    f'depth/{part}_{name}' for part in ('all', 'fg')
    for name in ('median_err', 'err>0.2m', 'err>0.4m', 'err>0.8m', 'err>1.6m')
]


def assert_same_metrics(got: dict, expected: dict) -> None:
    """Every metric value of ``got`` equals ``expected``'s (mmengine writes
    integer metrics of test runs as null: those are not compared)."""
    compared = [k for k, v in got.items() if v is not None]
    assert set(compared) >= set(DEPTH_KEYS)
    assert sum(k.startswith('Kitti metric/') for k in compared) >= 100
    for key in compared:
        assert key in expected, f'{key} missing from the validation'
        assert got[key] == pytest.approx(
            expected[key], rel=1e-6, abs=1e-6), key


def test_train_validates_and_checkpoints(trained_run):
    assert 'Iter(train) [2/2]' in trained_run.output
    metrics = trained_run.val_metrics()
    for cls in CLASSES:
        for kind in ('3D', 'BEV'):
            key = (f'Kitti metric/pred_instances_3d/KITTI/{cls}_{kind}_'
                   'AP40_moderate_strict')
            assert 0.0 <= metrics[key] <= 100.0, key
    for key in DEPTH_KEYS:
        assert math.isfinite(metrics[key]), key
    assert metrics['depth/all_median_err'] > 0
    num_all, num_fg = (
        metrics[f'depth/{part}_num_pixels'] for part in ('all', 'fg'))
    assert num_all >= num_fg > 0
    checkpoint = torch.load(
        trained_run.work_dir / 'iter_2.pth',
        map_location='cpu',
        weights_only=True)
    assert checkpoint['meta']['iter'] == 2
    assert any(k.startswith('backbone.') for k in checkpoint['state_dict'])
    assert (trained_run.work_dir / 'last_checkpoint').read_text().strip() \
        .endswith('iter_2.pth')


def test_test_tool_reproduces_the_validation(trained_run, tool_runs):
    run = tool_runs['test']
    run.check()
    assert_same_metrics(run.test_metrics(), trained_run.val_metrics())


def test_mmdet3d_shipped_test_tool(trained_run, tool_runs):
    run = tool_runs['mmdet3d_test']
    run.check()
    assert_same_metrics(run.test_metrics(), trained_run.val_metrics())


def test_mim_test(trained_run, tool_runs, mim_unusable):
    if mim_unusable is not None:
        pytest.skip(mim_unusable)
    run = tool_runs['mim_test']
    run.check()
    shipped = r'Testing command is \S+ \S+/mmdet3d/\.mim/tools/test\.py'
    assert re.search(shipped, run.output)
    assert_same_metrics(run.test_metrics(), trained_run.val_metrics())


def test_distributed_cpu_training_resumes(trained_run, tool_runs):
    run = tool_runs['dist_resume']
    run.check()
    for rank in (0, 1):
        assert f'gloo process group, rank {rank} of 2' in run.output
    assert 'resumed epoch: 0, iter: 2' in run.output
    assert [r['iter'] for r in run.train_records()] == [3, 4]
    checkpoint = torch.load(
        run.work_dir / 'iter_4.pth', map_location='cpu', weights_only=True)
    assert checkpoint['meta']['iter'] == 4
    # the validation gathered every sample from both ranks
    metrics, single = run.val_metrics(), trained_run.val_metrics()
    for key in ('depth/all_num_pixels', 'depth/fg_num_pixels'):
        assert metrics[key] == single[key]


def test_resume_continues_the_schedule(tool_runs):
    run = tool_runs['resume']
    run.check()
    assert 'resumed epoch: 0, iter: 2' in run.output
    records = run.train_records()
    assert [r['iter'] for r in records] == [3]
    # MultiStepLR of the quick config: 1e-3, then 1e-4 from iteration 2 on
    assert records[0]['lr'] == pytest.approx(1e-4)
    checkpoint = torch.load(
        run.work_dir / 'iter_3.pth', map_location='cpu', weights_only=True)
    assert checkpoint['meta']['iter'] == 3
    assert 'Iter(val)' not in run.output
