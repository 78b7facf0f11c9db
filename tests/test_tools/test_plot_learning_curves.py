"""tools/plot_learning_curves.py on synthetic ``scalars.json`` files: the
resumed-run concatenation, the placement of validation lines logged at
``step = epoch``, the PNG, the markdown table and the input errors."""
import importlib.util
import json
import re
from pathlib import Path
from typing import List

import numpy as np
import pytest
from matplotlib.image import imread

REPO = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location(
    'dfm_tools_plot_learning_curves',
    REPO / 'tools' / 'plot_learning_curves.py')
curves = importlib.util.module_from_spec(spec)
spec.loader.exec_module(curves)

KITTI = 'Kitti metric/pred_instances_3d/KITTI/'


def train_line(it: int, loss: float) -> dict:
    return dict(
        lr=1e-3,
        loss=loss,
        loss_depth=loss / 2,
        loss_cls=0.5,
        iter=it,
        step=it)


def val_line(step: int, car: float, depth: float) -> dict:
    """A validation line without Cyclist metrics (a Car/Pedestrian run)."""
    return {
        f'{KITTI}Car_3D_AP40_moderate_loose': car,
        f'{KITTI}Car_3D_AP40_moderate_strict': car / 4,
        f'{KITTI}Pedestrian_3D_AP40_moderate_loose': 1.5,
        'depth/fg_median_err': depth,
        'fusion_weight/static_cam_mean': 0.6,
        'step': step,
    }


def write_run(work_dir: Path, timestamp: str, lines: List[dict]) -> Path:
    path = work_dir / timestamp / 'vis_data' / 'scalars.json'
    path.parent.mkdir(parents=True)
    path.write_text(''.join(json.dumps(line) + '\n' for line in lines))
    return path


@pytest.fixture
def resumed(tmp_path) -> Path:
    """A run validated at 40 (logged at epoch 0), interrupted after 60 and
    resumed from 40: the resumed part (written first here, so that only the
    folder names give the order) logs 60 again, 80, and a validation at 80
    (again at epoch 0). A test run's folder beside it is not read."""
    work_dir = tmp_path / 'fused'
    write_run(work_dir, '20261218_110000', [
        train_line(60, 6.0),
        train_line(80, 5.0),
        val_line(0, 20.0, 0.8),
    ])
    write_run(work_dir, '20261218_100000', [
        train_line(20, 10.0),
        train_line(40, 8.0),
        val_line(0, 10.0, 1.2),
        train_line(60, 7.0),
    ])
    write_run(work_dir / 'test', '20261218_120000', [val_line(0, 99., 9.)])
    return work_dir


def test_resumed_run_concatenated_in_time_order(resumed):
    train, val = curves.read_scalars(str(resumed))
    assert [row['step'] for row in train] == [20, 40, 60, 80]
    # 60 comes from the later (resumed) folder
    assert [row['loss'] for row in train] == [10.0, 8.0, 6.0, 5.0]
    assert [row['iter'] for row in train] == [20, 40, 60, 80]
    # validations logged at step 0 go to the preceding training iteration
    assert [row['step'] for row in val] == [40, 80]
    assert [row['depth/fg_median_err'] for row in val] == [1.2, 0.8]
    assert val[1]['fusion_weight/static_cam_mean'] == 0.6


def test_validation_at_its_iteration_kept(tmp_path):
    """A hook with ``log_metric_by_epoch=False`` logs the iteration itself;
    a later line at the same iteration replaces the earlier one, and a test
    run (no training lines) keeps step 0."""
    write_run(tmp_path / 'by_iter', '20261218_100000', [
        train_line(40, 8.0),
        val_line(50, 1.0, 2.0),
        val_line(50, 3.0, 4.0),
        train_line(60, 7.0),
    ])
    _, val = curves.read_scalars(str(tmp_path / 'by_iter'))
    assert [(row['step'], row['depth/fg_median_err'])
            for row in val] == [(50, 4.0)]
    write_run(tmp_path / 'test_only', '20261218_100000',
              [val_line(0, 1.0, 2.0)])
    train, val = curves.read_scalars(str(tmp_path / 'test_only'))
    assert train == [] and [row['step'] for row in val] == [0]


def test_incomplete_last_line_skipped_bad_line_rejected(tmp_path, capsys):
    path = write_run(tmp_path / 'running', '20261218_100000',
                     [train_line(20, 9.0)])
    path.write_text(path.read_text() + '{"lr": 0.001, "loss": 8.')
    train, _ = curves.read_scalars(str(tmp_path / 'running'))
    assert [row['step'] for row in train] == [20]
    assert f'{path}:2: incomplete last line skipped' in capsys.readouterr().err
    path.write_text('{"loss": 8.\n' + json.dumps(train_line(20, 9.0)) + '\n')
    with pytest.raises(
            ValueError, match=re.escape(f'{path}:1: expected one JSON')):
        curves.read_scalars(str(tmp_path / 'running'))
    path.write_text(json.dumps(dict(loss=1.0)) + '\n')
    with pytest.raises(ValueError, match='integer "step" or "iter"'):
        curves.read_scalars(str(tmp_path / 'running'))


def test_png_and_table(resumed, tmp_path, capsys):
    other = tmp_path / 'mono'
    write_run(
        other, '20261218_100000',
        [train_line(20, 12.0), val_line(0, 5.0, 2.5)])
    out = tmp_path / 'curves.png'
    assert curves.main([
        str(resumed),
        str(other), '--out',
        str(out), '--labels', 'fused', 'mono', '--title', 'synthetic',
        '--target', 'Car_3D_loose=60', '--target', 'fg_median_err=0.5'
    ]) == 0
    image = imread(str(out))
    # 3 panels of 6 x 4.8 inches at 100 dpi, RGBA
    assert image.shape == (480, 1800, 4)
    assert np.ptp(image[..., :3]) > 0.5  # not a blank canvas
    captured = capsys.readouterr()
    assert captured.out.splitlines() == [
        '| run | iter | Car 3D M loose | Car 3D M strict | Ped 3D M loose '
        '| Cyc 3D M loose | fg median depth (m) |',
        '|:--|---:|---:|---:|---:|---:|---:|',
        '| fused | 40 | 10.00 | 2.50 | 1.50 | - | 1.200 |',
        '| fused | 80 | 20.00 | 5.00 | 1.50 | - | 0.800 |',
        '| mono | 20 | 5.00 | 1.25 | 1.50 | - | 2.500 |',
    ]
    assert ('fused (' in captured.err and "'KITTI/Cyclist_3D_AP40_moderate_"
            "loose'; Cyc 3D M loose skipped" in captured.err)


def test_single_run_table_has_no_run_column(resumed, tmp_path, capsys):
    assert curves.main([str(resumed), '--out', str(tmp_path / 'c.png')]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith('| iter | Car 3D M loose |')
    assert lines[2] == '| 40 | 10.00 | 2.50 | 1.50 | - | 1.200 |'


def test_missing_work_dir_is_one_error_line(tmp_path, capsys):
    missing = tmp_path / 'nope'
    with pytest.raises(
            FileNotFoundError, match=re.escape(f'{missing} does not exist')):
        curves.read_scalars(str(missing))
    (tmp_path / 'empty' / '20261218_100000').mkdir(parents=True)
    with pytest.raises(
            FileNotFoundError, match='no .*scalars.json in .*empty'):
        curves.read_scalars(str(tmp_path / 'empty'))
    out = tmp_path / 'c.png'
    assert curves.main([str(missing), '--out', str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == '' and captured.err == (
        f'plot_learning_curves.py: error: work dir {missing} does not '
        'exist\n')
    assert not out.exists()


@pytest.mark.parametrize('bad', [
    ['--target', 'Car=60'],
    ['--target', 'Car_3D_loose=high'],
    ['--labels', 'a', 'b'],
])
def test_bad_arguments(bad, resumed, tmp_path):
    with pytest.raises(SystemExit):
        curves.parse_args([str(resumed), '--out',
                           str(tmp_path / 'c.png')] + bad)


def test_run_without_validation_draws_only_losses(resumed, tmp_path, capsys):
    """A training before its first validation: one message, and only the
    losses are curves (no empty validation series in the legends)."""
    early = tmp_path / 'early'
    write_run(early, '20261218_100000', [train_line(20, 9.0)])
    run = curves.load_run(str(early), 'early')
    assert set(run.scalars) == {'loss', 'loss_depth'}
    assert run.curve(curves.SERIES_BY_KEY['loss_depth']) == ([20], [4.5])
    assert capsys.readouterr().err == (
        f'early ({early}): no validation lines; its validation curves '
        'skipped\n')
    run = curves.load_run(str(resumed), 'fused')
    assert set(run.scalars) == set(curves.SERIES_BY_KEY) - {'Cyc_3D_loose'}
    assert run.scalars['Car_3D_loose'] == (
        f'{KITTI}Car_3D_AP40_moderate_loose')
