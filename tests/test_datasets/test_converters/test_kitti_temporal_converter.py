"""The temporal KITTI converter on a tree built from the real sample."""
import importlib
import importlib.util
import logging
import pickle
import shutil
import sys
import types
from pathlib import Path

import cv2
import mmdet3d
import mmengine
import numpy as np
import pytest
from mmdet3d.datasets import KittiDataset
from mmengine.logging import MMLogger

from dfm.datasets.converters import create_kitti_temporal_infos
from dfm.datasets.converters import kitti_temporal_converter as converter
from dfm.datasets.converters.kitti_temporal_converter import SPLITS
from dfm.geometry import relative_pose, rotation_angle_deg

REPO = Path(__file__).resolve().parents[3]
DRIVE = '2011_09_26_drive_0064_sync'


def load_infos(root: Path, split: str = 'train', tag: str = 'kitti'):
    return mmengine.load(root / f'{tag}_infos_{split}.pkl')


@pytest.fixture
def mmdet3d_converters():
    """mmdet3d 1.4's own KITTI converter modules (shipped in .mim/tools,
    not an importable package), loaded under a private package name."""
    name = '_mmdet3d_dataset_converters'
    pkg = types.ModuleType(name)
    pkg.__path__ = [
        str(
            Path(mmdet3d.__file__).parent / '.mim' / 'tools' /
            'dataset_converters')
    ]
    sys.modules[name] = pkg
    try:
        yield (importlib.import_module(f'{name}.kitti_converter'),
               importlib.import_module(f'{name}.update_infos_to_v2'))
    finally:
        for mod in [m for m in sys.modules if m.startswith(name)]:
            del sys.modules[mod]


def assert_same(ref, ours, path='info'):
    """Exact, recursive equality of two info structures."""
    if isinstance(ref, dict):
        assert set(ref) == set(ours), f'{path}: keys {set(ref) ^ set(ours)}'
        for key in ref:
            assert_same(ref[key], ours[key], f'{path}.{key}')
    elif isinstance(ref, (list, tuple)) and ref and isinstance(ref[0], dict):
        assert len(ref) == len(ours), path
        for i, (a, b) in enumerate(zip(ref, ours)):
            assert_same(a, b, f'{path}[{i}]')
    else:
        assert np.array_equal(np.asarray(ref), np.asarray(ours)), path


def test_matches_mmdet3d_converter(kitti_tree, mmdet3d_converters, tmp_path):
    """Every field mmdet3d writes (create_kitti_info_file followed by
    update_infos_to_v2) is reproduced exactly; ours adds the temporal
    fields."""
    kitti_converter, update_infos = mmdet3d_converters
    root = kitti_tree(with_test=False)
    (root / 'ImageSets' / 'test.txt').write_text('')
    ref_v1, ref_v2 = tmp_path / 'ref_v1', tmp_path / 'ref_v2'
    ref_v1.mkdir()
    kitti_converter.create_kitti_info_file(
        str(root), 'kitti', save_path=str(ref_v1))
    update_infos.update_pkl_infos(
        'kitti',
        out_dir=str(ref_v2),
        pkl_path=str(ref_v1 / 'kitti_infos_train.pkl'))
    ref = mmengine.load(ref_v2 / 'kitti_infos_train.pkl')

    create_kitti_temporal_infos(root, tmp_path / 'ours', show_progress=False)
    ours = load_infos(tmp_path / 'ours')
    assert ours['metainfo'] == ref['metainfo']
    assert len(ours['data_list']) == len(ref['data_list']) == 1
    ref_info, our_info = ref['data_list'][0], ours['data_list'][0]
    assert set(our_info) - set(ref_info) == {
        'cam2global', 'prev_frames', 'temporal'
    }
    for key in ref_info:
        assert_same(ref_info[key], our_info[key], key)


def test_paths_calib_boxes(converted_sample, sample_info):
    infos = load_infos(converted_sample)
    assert infos['metainfo']['dataset'] == 'kitti'
    assert infos['metainfo']['info_version'] == '1.1'
    assert infos['metainfo']['categories']['Car'] == 2
    assert infos['metainfo']['categories']['DontCare'] == -1
    info = infos['data_list'][0]
    assert info['sample_idx'] == 8
    cam2 = info['images']['CAM2']
    assert cam2['img_path'] == '000008.png'
    assert (cam2['height'], cam2['width']) == (375, 1242)
    assert info['lidar_points']['lidar_path'] == '000008.bin'
    assert info['lidar_points']['num_pts_feats'] == 4
    assert (converted_sample / 'training' / 'image_2' /
            cam2['img_path']).is_file()
    assert (converted_sample / 'training' / 'prev_2' /
            info['prev_frames'][0]['img_path']).is_file()

    calib = sample_info['calib']
    for i in range(4):
        np.testing.assert_array_equal(info['images'][f'CAM{i}']['cam2img'],
                                      calib[f'P{i}'])
    lidar2cam = calib['R0_rect'] @ calib['Tr_velo_to_cam']
    np.testing.assert_allclose(cam2['lidar2cam'], lidar2cam, atol=1e-6)
    np.testing.assert_allclose(
        cam2['lidar2img'], calib['P2'] @ lidar2cam, atol=1e-4)
    np.testing.assert_allclose(
        info['images']['R0_rect'], calib['R0_rect'], atol=1e-7)
    np.testing.assert_allclose(
        info['lidar_points']['Tr_imu_to_velo'],
        calib['Tr_imu_to_velo'],
        atol=1e-6)

    annos = sample_info['annos']
    instances = info['instances']
    assert len(instances) == len(annos['name']) == 10
    for i, inst in enumerate(instances):
        cared = annos['name'][i] != 'DontCare'
        assert inst['bbox_label'] == inst['bbox_label_3d'] == (2 if cared else
                                                               -1)
        np.testing.assert_allclose(inst['bbox'], annos['bbox'][i])
        np.testing.assert_allclose(inst['bbox_3d'], [
            *annos['location'][i], *annos['dimensions'][i],
            annos['rotation_y'][i]
        ])
        assert inst['difficulty'] == annos['difficulty'][i]
        assert inst['num_lidar_pts'] == annos['num_points_in_gt'][i]
        assert inst['index'] == annos['index'][i]
        assert inst['occluded'] == annos['occluded'][i]
        assert inst['truncated'] == pytest.approx(annos['truncated'][i])
        assert inst['alpha'] == pytest.approx(annos['alpha'][i])
        if cared:
            # depth / centre of the gravity centre (bottom + h/2 up)
            centre = annos['location'][i] - [
                0, annos['dimensions'][i][1] / 2, 0
            ]
            uvd = calib['P2'] @ np.append(centre, 1.0)
            np.testing.assert_allclose(
                inst['center_2d'], uvd[:2] / uvd[2], atol=1e-3)
            assert inst['depth'] == pytest.approx(uvd[2], abs=1e-4)
    assert len(info['cam_instances']['CAM2']) == 6


def test_poses_and_motion(converted_sample, sample_info):
    info = load_infos(converted_sample)['data_list'][0]
    poses = np.loadtxt(converted_sample / 'raw' / DRIVE / 'pose.txt')
    assert info['temporal']['drive'] == DRIVE
    assert info['temporal']['frame'] == 20
    cur = info['cam2global']
    assert cur.dtype == np.float64 and cur.shape == (4, 4)
    np.testing.assert_array_equal(cur[:3].ravel(), poses[20])
    np.testing.assert_array_equal(cur, sample_info['image']['cam2global'])
    assert [p['frame_offset'] for p in info['prev_frames']] == [3]
    prev = info['prev_frames'][0]
    assert prev['img_path'] == '000008_03.png'
    np.testing.assert_array_equal(prev['cam2global'][:3].ravel(), poses[17])
    sweep = sample_info['image']['sweeps'][2]
    assert sweep['data_path'].endswith('000008_03.png')
    np.testing.assert_array_equal(prev['cam2global'], sweep['cam2global'])

    cur2prev = relative_pose(cur, prev['cam2global'])
    assert rotation_angle_deg(cur2prev) == pytest.approx(7.3, abs=0.1)
    yaw = np.degrees(np.arctan2(cur2prev[0, 2], cur2prev[2, 2]))
    assert yaw == pytest.approx(7.3, abs=0.1)
    np.testing.assert_allclose(cur2prev[:3, 3], [0.21, 0.06, 0.96], atol=0.01)
    notes = ' '.join(info['temporal']['notes'])
    assert 'training/prev_2/000008_01.png not found' in notes
    assert 'training/prev_2/000008_02.png not found' in notes
    assert len(info['temporal']['notes']) == 2


def test_test_split(converted_sample):
    infos = load_infos(converted_sample, 'test')
    info = infos['data_list'][0]
    assert info['instances'] == []
    assert 'cam_instances' not in info
    assert info['cam2global'] is None
    assert info['temporal']['drive'] is None
    assert info['prev_frames'] == [
        dict(frame_offset=3, img_path='000008_03.png', cam2global=None)
    ]
    assert 'test split' in info['temporal']['notes'][0]
    trainval = load_infos(converted_sample, 'trainval')
    assert [i['sample_idx'] for i in trainval['data_list']] == [8]
    assert load_infos(converted_sample, 'val')['data_list'] == []


def test_mmdet3d_reads_the_infos(converted_sample):
    """mmdet3d's own KittiDataset and KittiMetric's annotation reader."""
    from mmdet3d.evaluation.metrics import KittiMetric
    dataset = KittiDataset(
        data_root=str(converted_sample),
        ann_file='kitti_infos_train.pkl',
        data_prefix=dict(pts='training/velodyne', img='training/image_2'),
        modality=dict(use_lidar=True, use_camera=True),
        pipeline=[])
    assert len(dataset) == 1
    info = dataset.get_data_info(0)
    assert info['img_path'].endswith('training/image_2/000008.png')
    assert Path(info['lidar_path']).is_file()
    ann = info['ann_info']
    assert len(ann['gt_labels_3d']) == 6 and (ann['gt_labels_3d'] == 2).all()
    metric = KittiMetric(
        ann_file=str(converted_sample / 'kitti_infos_train.pkl'))
    annos = metric.convert_annos_to_kitti_annos(
        mmengine.load(converted_sample / 'kitti_infos_train.pkl'))
    names = list(annos[0]['kitti_annos']['name'])
    assert names == ['Car'] * 6 + ['DontCare'] * 4
    test_set = KittiDataset(
        data_root=str(converted_sample),
        ann_file='kitti_infos_test.pkl',
        data_prefix=dict(pts='testing/velodyne', img='testing/image_2'),
        modality=dict(use_lidar=True, use_camera=True),
        test_mode=True,
        serialize_data=False,
        pipeline=[])
    assert len(test_set) == 1


def test_cli_and_empty_test_split(kitti_tree, tmp_path, capsys):
    root = kitti_tree(with_test=False)
    spec = importlib.util.spec_from_file_location(
        'dfm_create_data', REPO / 'tools' / 'create_data.py')
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    out = tmp_path / 'out'
    assert cli.main([
        'kitti', '--root-path',
        str(root), '--out-dir',
        str(out), '--extra-tag', 'mini', '--no-progress'
    ]) == 0
    for split in ('train', 'val', 'trainval', 'test'):
        assert (out / f'mini_infos_{split}.pkl').is_file()
    test = load_infos(out, 'test', 'mini')
    assert test['data_list'] == []
    assert test['metainfo']['dataset'] == 'kitti'
    assert load_infos(out, 'train', 'mini')['data_list'][0]['sample_idx'] == 8
    capsys.readouterr()
    assert cli.main(['kitti', '--root-path', str(tmp_path / 'none')]) == 1
    assert 'split file not found' in capsys.readouterr().err


def convert_train(root: Path) -> dict:
    create_kitti_temporal_infos(root, show_progress=False)
    return load_infos(root)['data_list'][0]


def test_drive_start_missing_raw_and_mapping(kitti_tree):
    """Frames before the drive start, no pose file, no mapping: what exists
    is kept and the notes say why the rest is missing."""
    root = kitti_tree(prev_offsets=(1, 2, 3))
    mapping = root / 'devkit' / 'mapping' / 'train_mapping.txt'
    lines = mapping.read_text().splitlines()
    lines[5862 - 1] = f'2011_09_26 {DRIVE} 0000000001'
    mapping.write_text('\n'.join(lines) + '\n')
    info = convert_train(root)
    assert info['temporal']['frame'] == 1
    prev = {p['frame_offset']: p['cam2global'] for p in info['prev_frames']}
    assert sorted(prev) == [1, 2, 3]
    poses = np.loadtxt(root / 'raw' / DRIVE / 'pose.txt')
    np.testing.assert_array_equal(prev[1][:3].ravel(), poses[0])
    assert prev[2] is None and prev[3] is None
    notes = info['temporal']['notes']
    assert any('_02: no pose' in n and 'only 1 frame(s)' in n for n in notes)
    assert any('_03: no pose' in n for n in notes)

    (root / 'raw' / DRIVE / 'pose.txt').unlink()
    info = convert_train(root)
    assert info['cam2global'] is None
    assert all(p['cam2global'] is None for p in info['prev_frames'])
    assert any(f'raw/{DRIVE}/pose.txt not found' in n
               for n in info['temporal']['notes'])

    shutil.rmtree(root / 'devkit')
    info = convert_train(root)
    assert info['temporal']['drive'] is None
    assert len(info['prev_frames']) == 3
    assert 'no devkit/mapping' in info['temporal']['notes'][0]


def test_empty_label_file(kitti_tree):
    root = kitti_tree(with_test=False)
    (root / 'training' / 'label_2' / '000008.txt').write_text('')
    info = convert_train(root)
    assert info['instances'] == []
    assert info['cam_instances'] == dict(CAM2=[])
    assert info['prev_frames'][0]['cam2global'] is not None


def test_bad_pose_file(kitti_tree):
    root = kitti_tree(with_test=False)
    pose_file = root / 'raw' / DRIVE / 'pose.txt'
    lines = pose_file.read_text().splitlines()
    pose_file.write_text('\n'.join(lines[:15]) + '\n')
    with pytest.raises(ValueError) as err:
        convert_train(root)
    assert str(pose_file) in str(err.value)
    assert '15 poses' in str(err.value) and 'frame 20' in str(err.value)

    bad = lines.copy()
    bad[17] = ' '.join(bad[17].split()[:11])
    pose_file.write_text('\n'.join(bad) + '\n')
    with pytest.raises(ValueError, match=r'pose.txt:18: expected 12 values'):
        convert_train(root)

    bad = lines.copy()
    bad[3] = '1 0 0 0 0 1 0 0 0 0 1 nan'
    pose_file.write_text('\n'.join(bad) + '\n')
    with pytest.raises(ValueError, match=r'pose.txt:4: contains non-finite'):
        convert_train(root)

    bad = lines.copy()
    bad[19] = '1.1 0 0 0 0 1 0 0 0 0 1 0'
    pose_file.write_text('\n'.join(bad) + '\n')
    with pytest.raises(ValueError, match=r'pose.txt:20: rotation part is not'):
        convert_train(root)


def test_bad_images_and_calib(kitti_tree):
    root = kitti_tree(with_test=False)
    prev = root / 'training' / 'prev_2' / '000008_03.png'
    cv2.imwrite(str(prev), np.zeros((370, 1224, 3), np.uint8))
    with pytest.raises(ValueError) as err:
        convert_train(root)
    assert str(prev) in str(err.value) and '(370, 1224)' in str(err.value)
    prev.unlink()

    calib = root / 'training' / 'calib' / '000008.txt'
    text = calib.read_text()
    calib.write_text(text.replace('P2:', 'P9:'))
    with pytest.raises(
            ValueError, match=r"000008.txt: missing calibration "
            r"keys \['P2'\]"):
        convert_train(root)
    calib.unlink()
    with pytest.raises(FileNotFoundError, match='calibration file not found'):
        convert_train(root)
    calib.write_text(text)
    (root / 'training' / 'velodyne' / '000008.bin').unlink()
    with pytest.raises(FileNotFoundError, match='velodyne file not found'):
        convert_train(root)
    (root / 'ImageSets' / 'val.txt').unlink()
    with pytest.raises(FileNotFoundError, match='val.txt'):
        convert_train(root)


@pytest.fixture
def logged():
    """Messages of mmengine's current logger during the test (the converter
    logs through it; the logger does not propagate to pytest's caplog)."""
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logger = MMLogger.get_current_instance()
    logger.addHandler(handler)
    yield records
    logger.removeHandler(handler)


def _create_data_cli():
    spec = importlib.util.spec_from_file_location(
        'dfm_create_data', REPO / 'tools' / 'create_data.py')
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    return cli


@pytest.mark.parametrize(
    'case',
    ['binary_calib', 'negative_height', 'root_is_file', 'out_dir_is_file'])
def test_cli_bad_inputs_give_one_line(kitti_tree, tmp_path, capsys, case):
    """Each probe of the converter gives exit code 1 and one stderr line
    naming the file and what was expected (before: a codec error without
    the file, a silently stored h = -1.5, a FileExistsError traceback)."""
    root = kitti_tree(with_test=False)
    args = ['kitti', '--root-path', str(root), '--no-progress']
    if case == 'binary_calib':
        bad = root / 'training' / 'calib' / '000008.txt'
        bad.write_bytes(b'P0: \xb1\xb2\x00')
        expected = f'{bad}: not a UTF-8 text file (byte 0xb1 at offset 4)'
    elif case == 'negative_height':
        bad = root / 'training' / 'label_2' / '000008.txt'
        fields = bad.read_text().splitlines()[0].split()
        fields[8] = '-1.5'
        bad.write_text(' '.join(fields) + '\n')
        expected = f'{bad}:1: Car has dimensions height -1.5'
    elif case == 'root_is_file':
        bad = tmp_path / 'kitti.tar'
        bad.write_bytes(b'')
        args[2] = str(bad)
        expected = f'{bad} is a file; expected a directory (the KITTI root'
    else:
        bad = tmp_path / 'out.pkl'
        bad.write_bytes(b'')
        args += ['--out-dir', str(bad)]
        expected = f'{bad} is a file; expected a directory (the directory'
    capsys.readouterr()
    assert _create_data_cli().main(args) == 1
    err = capsys.readouterr().err
    assert err.startswith(f'create_data.py: error: {expected}'), err
    assert err.count('\n') == 1, err
    assert not list(root.glob('*.pkl'))


def test_missing_poses_are_summarized_and_strict_fails(kitti_tree, logged,
                                                       capsys):
    """A drive without pose.txt converted with exit 0 and no word (the
    samples silently became static-camera at test time): the summary per
    split must say so, and --strict must fail without writing infos."""
    root = kitti_tree(prev_offsets=(1, 3))
    create_kitti_temporal_infos(root, show_progress=False, strict=True)
    lines = [r.getMessage() for r in logged if 'poses: ' in r.getMessage()]
    assert lines == [
        'poses: train: 1 samples, 2 preceding frames found (2 with poses), '
        '0 samples without any pose, 0 drives without pose.txt',
        'poses: val: 0 samples, 0 preceding frames found (0 with poses), '
        '0 samples without any pose, 0 drives without pose.txt',
        'poses: test: 1 samples, 2 preceding frames found (0 with poses), '
        '1 samples without any pose, 0 drives without pose.txt'
    ]
    assert all(r.levelno == logging.INFO for r in logged
               if 'poses: ' in r.getMessage())

    for path in root.glob('*.pkl'):
        path.unlink()
    (root / 'raw' / DRIVE / 'pose.txt').unlink()
    logged.clear()
    cli = _create_data_cli()
    assert cli.main(['kitti', '--root-path', str(root), '--no-progress']) == 0
    train = [r for r in logged if 'poses: train' in r.getMessage()]
    assert len(train) == 1 and train[0].levelno == logging.WARNING
    assert train[0].getMessage() == (
        'poses: train: 1 samples, 2 preceding frames found (0 with poses), '
        f'1 samples without any pose, 1 drives without pose.txt ({DRIVE})')
    assert load_infos(root)['data_list'][0]['cam2global'] is None

    for path in root.glob('*.pkl'):
        path.unlink()
    capsys.readouterr()
    assert cli.main(
        ['kitti', '--root-path',
         str(root), '--no-progress', '--strict']) == 1
    err = capsys.readouterr().err
    assert err == ('create_data.py: error: strict: poses are missing '
                   '(nothing written): train: 1 samples, 2 preceding frames '
                   'found (0 with poses), 1 samples without any pose, 1 '
                   f'drives without pose.txt ({DRIVE})\n')
    assert not list(root.glob('*.pkl'))


def test_interrupted_conversion_leaves_no_partial_info_file(
        kitti_tree, monkeypatch):
    """An exception while the second split is dumped (after the first file
    is written) must leave no truncated ``kitti_infos_*.pkl`` that a later
    run or training would read as valid: the previous files stay intact,
    no new or temporary file remains."""
    root = kitti_tree(with_test=False)
    create_kitti_temporal_infos(root, show_progress=False)
    before = {p.name: p.read_bytes() for p in root.iterdir() if p.is_file()}
    assert set(before) == {f'kitti_infos_{s}.pkl' for s in SPLITS}
    real_dump = converter.mmengine.dump
    calls = []

    def dump_then_fail(obj, file):
        calls.append(Path(file))
        if len(calls) == 2:
            Path(file).write_bytes(pickle.dumps(obj)[:100])
            raise KeyboardInterrupt
        real_dump(obj, file)

    monkeypatch.setattr(converter.mmengine, 'dump', dump_then_fail)
    with pytest.raises(KeyboardInterrupt):
        create_kitti_temporal_infos(
            root, show_progress=False, extra_tag='kitti')
    assert len(calls) == 2
    after = {p.name: p.read_bytes() for p in root.iterdir() if p.is_file()}
    assert after == before
    calls.clear()
    with pytest.raises(KeyboardInterrupt):
        create_kitti_temporal_infos(root, show_progress=False, extra_tag='new')
    assert not [
        p for p in root.iterdir() if p.is_file() and p.name not in before
    ]
