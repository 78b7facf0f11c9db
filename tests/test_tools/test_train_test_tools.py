"""tools/train.py, tools/test.py, mmdet3d's shipped test tool, mim,
distributed CPU training (tools/dist_train.sh, gloo) and resume, on the quick
config and a tiny synthetic tree (runs shared through conftest fixtures)."""
import math
import re
import socket
import sys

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


def test_train_validates_and_checkpoints(trained_run, val_split_pixels):
    """Training, then validation over the whole val split, then the
    checkpoint. The validation's depth pixel counts equal those of the val
    split (its 2 samples, counted here on the config's val dataset), and
    KittiMetric reports every class, box kind, difficulty and threshold.

    Catches (verified) foreground pixels without LiDAR counted by the depth
    metric (``err[fg]`` instead of ``err[valid & fg]``), which the former
    ``num_all >= num_fg > 0`` and ``0 <= AP <= 100`` checks let through;
    a validation over part of the split would change the counts too. (The
    APs of the 2-iteration model are 0: only their presence is checked.)"""
    assert 'Iter(train) [2/2]' in trained_run.output
    metrics = trained_run.val_metrics()
    prefix = 'Kitti metric/pred_instances_3d/KITTI/'
    for cls in CLASSES:
        for kind in ('3D', 'BEV', '2D'):
            for ap in ('AP11', 'AP40'):
                for difficulty in ('easy', 'moderate', 'hard'):
                    for level in ('strict', 'loose'):
                        key = f'{prefix}{cls}_{kind}_{ap}_{difficulty}_{level}'
                        assert math.isfinite(metrics[key]), key
    for key in DEPTH_KEYS:
        assert math.isfinite(metrics[key]), key
    assert metrics['depth/all_median_err'] > 0
    expected = val_split_pixels
    assert expected['all'] > expected['fg'] > 0
    for part in ('all', 'fg'):
        assert metrics[f'depth/{part}_num_pixels'] == expected[part], part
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


def test_port_clash_is_retried_on_a_new_port(port_clash_retry, tmp_path):
    """A process that listens on the port it is given, started on a port
    another socket holds (as when another process takes a port between its
    choice and the bind), fails with "Address already in use"; the retry
    starts it again on a newly chosen free port, where it succeeds.

    Catches (verified) the retry left out (the distributed run, which needs
    a known master port, then fails whenever its port is taken first)."""
    retry, start, finish = port_clash_retry
    listen = ('import socket, sys; s = socket.socket(); '
              's.bind(("127.0.0.1", int(sys.argv[1]))); s.listen(); '
              'print("listening on", sys.argv[1])')
    ports = []

    def start_on(port: int):
        ports.append(port)
        return start([sys.executable, '-c', listen,
                      str(port)], tmp_path, tmp_path / f'{len(ports)}.log',
                     tmp_path, None)

    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen()
        busy = taken.getsockname()[1]
        failed = finish(start_on(busy))
        assert failed.returncode != 0
        assert 'Address already in use' in failed.output
        run = retry(failed, start_on)
    run.check()
    assert len(ports) == 2 and ports[1] != busy
    assert f'listening on {ports[1]}' in run.output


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
