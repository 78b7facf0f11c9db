"""tools/demo.py: the real shared KITTI pair (tiny config, random weights)
with every output checked, a folder processed as a sequence, and the errors
of bad inputs (exit code 2 and a message naming the problem)."""
import copy
import json
import pickle
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from mmdet3d.registry import MODELS
from mmengine.config import Config
from mmengine.registry import init_default_scope

from dfm.datasets.converters.kitti_io import (format_calib, format_label,
                                              read_label)
from dfm.geometry import relative_pose

REPO = Path(__file__).resolve().parents[2]
TINY_CONFIG = REPO / 'configs' / '_base_' / 'models' / 'dfm_tiny_synthetic.py'
POSE_TXT = 'raw/2011_09_26_drive_0064_sync/pose.txt'
CLASSES = ['Pedestrian', 'Cyclist', 'Car']
#: random heads score ~0.01: keep every box, so the outputs have some
ALL_BOXES = ['--score-thr', '0', '--cfg-options', 'model.test_cfg.score_thr=0']
#: KITTI P2 at 1/5 scale, for the 75x248 frames
SMALL_P2 = [[144.30754, 0.0, 121.81186, 8.971456],
            [0.0, 144.30754, 34.4708, 0.04327582],
            [0.0, 0.0, 1.0, 0.002745884]]


@pytest.fixture(scope='module')
def checkpoint(tmp_path_factory) -> Path:
    """The tiny model, randomly initialized, as an mmengine checkpoint."""
    init_default_scope('mmdet3d')
    torch.manual_seed(0)
    model = MODELS.build(copy.deepcopy(Config.fromfile(TINY_CONFIG).model))
    model.init_weights()
    path = tmp_path_factory.mktemp('demo_checkpoint') / 'tiny.pth'
    torch.save(
        dict(
            state_dict=model.state_dict(),
            meta=dict(dataset_meta=dict(classes=CLASSES))), path)
    return path


@pytest.fixture(scope='module')
def kitti_files(shared_sample_dir, tmp_path_factory) -> dict:
    """A KITTI calibration file and a label file of sample 000008 written
    from the shared info file, and its cam2global poses."""
    with open(shared_sample_dir / 'kitti_000008_infos.pkl', 'rb') as f:
        info = pickle.load(f)[0]
    root = tmp_path_factory.mktemp('kitti_000008')
    (root / 'calib.txt').write_text(format_calib(info['calib']))
    (root / 'label.txt').write_text(format_label(info['annos']))
    return dict(
        calib=root / 'calib.txt',
        label=root / 'label.txt',
        cur2prev=relative_pose(info['image']['cam2global'],
                               info['image']['sweeps'][2]['cam2global']))


def test_demo_on_the_real_kitti_pair(demo_main, shared_sample_dir, kitti_files,
                                     checkpoint, tmp_path, capsys):
    out = tmp_path / 'out'
    code = demo_main([
        str(shared_sample_dir / '000008.png'),
        str(shared_sample_dir / '000008_03.png'), '--cam2img',
        str(kitti_files['calib']), '--pose',
        str(shared_sample_dir /
            POSE_TXT), '--frame', '20', '--frame-offsets', '3', '--gt-label',
        str(kitti_files['label']), '--config',
        str(TINY_CONFIG), '--checkpoint',
        str(checkpoint), '--out-dir',
        str(out), '--device', 'cpu'
    ] + ALL_BOXES)
    assert code == 0, capsys.readouterr().err
    assert '000008: ' in capsys.readouterr().out
    result = json.loads((out / 'preds' / '000008.json').read_text())
    np.testing.assert_allclose(result['cur2prev'][0], kitti_files['cur2prev'])
    assert result['static_camera'] is False and len(result['scores_3d']) > 0
    label = read_label(out / 'kitti' / '000008.txt')
    assert len(label['name']) == sum(b is not None
                                     for b in result['bboxes_2d']) > 0
    assert set(label['name']) <= set(CLASSES)
    assert (label['bbox'][:, 2] <= 1241).all() and (label['bbox'] >= 0).all()
    sizes = {
        kind: cv2.imread(str(out / 'vis' / f'000008_{kind}.png')).shape
        for kind in ('boxes', 'bev', 'depth', 'fusion')
    }
    # the BEV covers the model's +-30.4 m x [0, 59.6] m at 10 px/m
    assert sizes == dict(
        boxes=(375, 1242, 3),
        depth=(375, 1242, 3),
        fusion=(750, 1242, 3),
        bev=(596, 608, 3))
    # ground truth drawn in green in the bird's-eye view
    bev = cv2.imread(str(out / 'vis' / '000008_bev.png'))[..., ::-1]
    green = (bev[..., 1] > 180) & (bev[..., 0] < 120) & (bev[..., 2] < 120)
    assert green.sum() > 100


def _small_frames(root: Path, count: int) -> list:
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(
        rng.random((75, 248 + 2 * count, 3)).astype(np.float32), (0, 0), 2.0)
    texture = np.round(texture / texture.max() * 255).astype(np.uint8)
    paths = []
    for i in range(count):
        paths.append(root / f'{i:06d}.png')
        cv2.imwrite(str(paths[-1]), texture[:, 2 * i:2 * i + 248])
    return paths


def test_demo_on_a_sequence_folder(demo_main, checkpoint, tmp_path):
    frames = tmp_path / 'frames'
    frames.mkdir()
    _small_frames(frames, 3)
    calib = tmp_path / 'calib.json'
    calib.write_text(json.dumps(dict(P2=SMALL_P2)))
    # poses of frames 0..2 at lines 1..3 of the file: 1 m forward each
    poses = tmp_path / 'pose.txt'
    poses.write_text('\n'.join(f'1 0 0 0 0 1 0 0 0 0 1 {float(z)}'
                               for z in (-5, 0, 1, 2)))
    out = tmp_path / 'out'
    assert demo_main([
        str(frames), '--cam2img',
        str(calib), '--pose',
        str(poses), '--frame', '1', '--config',
        str(TINY_CONFIG), '--checkpoint',
        str(checkpoint), '--out-dir',
        str(out)
    ] + ALL_BOXES) == 0
    results = [
        json.loads((out / 'preds' / f'{i:06d}.json').read_text())
        for i in range(3)
    ]
    assert [r['static_camera'] for r in results] == [True, False, False]
    forward = np.eye(4)
    forward[2, 3] = 1.0
    for result in results[1:]:
        np.testing.assert_allclose(result['cur2prev'][0], forward)
    assert results[2]['prev_img_paths'] == [str(frames / '000001.png')]
    assert len(list((out / 'vis').glob('*_fusion.png'))) == 3
    assert len(list((out / 'kitti').glob('*.txt'))) == 3


@pytest.fixture
def small_pair(tmp_path) -> dict:
    paths = _small_frames(tmp_path, 2)
    calib = tmp_path / 'calib.txt'
    calib.write_text('\n'.join(' '.join(map(str, row)) for row in SMALL_P2))
    pose = tmp_path / 'cur2prev.txt'
    pose.write_text('1 0 0 0\n0 1 0 0\n0 0 1 1\n0 0 0 1\n')
    return dict(cur=paths[1], prev=paths[0], calib=calib, pose=pose)


def _edit(path: Path, old: str, new: str) -> Path:
    edited = path.with_name('edited_' + path.name)
    edited.write_text(path.read_text().replace(old, new, 1))
    return edited


@pytest.mark.parametrize('case, message', [
    pytest.param(
        'size', r'has size \(75, 200\) \(H, W\), but the current '
        r'image',
        id='mismatched-sizes'),
    pytest.param('focal', 'focal lengths must be positive', id='zero-focal'),
    pytest.param('unparsable', 'expected numbers', id='unparsable-calib'),
    pytest.param(
        'no_pose',
        r'cur2prev \(the ego-motion .*\) is required',
        id='missing-pose'),
    pytest.param('nan_pose', 'contains non-finite values', id='nan-pose'),
    pytest.param(
        'checkpoint', r'does not fit the model .* mismatched '
        r'shapes, e\.g\. bev_backbone',
        id='checkpoint-mismatch'),
])
def test_demo_errors(demo_main, checkpoint, small_pair, tmp_path, capsys, case,
                     message):
    cur, prev = small_pair['cur'], small_pair['prev']
    calib, pose = small_pair['calib'], small_pair['pose']
    extra = []
    if case == 'size':
        prev = tmp_path / 'narrow.png'
        cv2.imwrite(str(prev), cv2.imread(str(small_pair['prev']))[:, :200])
    elif case == 'focal':
        calib = _edit(calib, '144.30754', '0.0')
    elif case == 'unparsable':
        calib = _edit(calib, '144.30754', 'f=144')
    elif case == 'nan_pose':
        pose = _edit(pose, '0 0 1 1', '0 0 1 nan')
    elif case == 'checkpoint':
        extra = [
            '--cfg-options', 'model.bev_backbone.channels=24',
            'model.bbox_head.in_channels=24'
        ]
    args = [str(cur), str(prev), '--cam2img', str(calib)]
    if case != 'no_pose':
        args += ['--pose', str(pose)]
    code = demo_main(args + [
        '--config',
        str(TINY_CONFIG), '--checkpoint',
        str(checkpoint), '--out-dir',
        str(tmp_path / 'out')
    ] + extra)
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith('demo.py: error: ')
    assert re.search(message, err), err
