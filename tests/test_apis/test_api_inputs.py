"""Readers of the inference inputs: intrinsics from KITTI calibration /
JSON / text files and ego-motion from cur2prev matrices or KITTI pose.txt
lines, checked against the real shared sample, and their errors."""
import json
import pickle

import numpy as np
import pytest

from dfm.apis import (as_cam2img, as_cur2prev, cur2prev_from_cam2global,
                      read_cam2img, read_pose_file, select_cur2prev)
from dfm.geometry import relative_pose

DRIVE = 'raw/2011_09_26_drive_0064_sync/pose.txt'


@pytest.fixture(scope='module')
def sample_info(shared_sample_dir) -> dict:
    with open(shared_sample_dir / 'kitti_000008_infos.pkl', 'rb') as f:
        return pickle.load(f)[0]


def write_kitti_calib(path, calib: dict) -> None:
    """A KITTI calibration file from the info's 4x4 matrices."""
    lines = []
    for key in ('P0', 'P1', 'P2', 'P3', 'R0_rect', 'Tr_velo_to_cam',
                'Tr_imu_to_velo'):
        mat = np.asarray(calib[key])
        mat = mat[:3, :3] if key == 'R0_rect' else mat[:3]
        lines.append(f'{key}: ' + ' '.join(f'{v:.12e}' for v in mat.ravel()))
    path.write_text('\n'.join(lines) + '\n')


def test_kitti_calibration_gives_p2(tmp_path, sample_info):
    path = tmp_path / '000008.txt'
    write_kitti_calib(path, sample_info['calib'])
    np.testing.assert_allclose(read_cam2img(path), sample_info['calib']['P2'])
    np.testing.assert_allclose(
        read_cam2img(path, 'P3'), sample_info['calib']['P3'])
    with pytest.raises(ValueError, match='no "P5:" line'):
        read_cam2img(path, 'P5')


@pytest.mark.parametrize('shape', [(3, 3), (3, 4), (4, 4)])
def test_matrix_files(tmp_path, sample_info, shape):
    p2 = sample_info['calib']['P2']
    mat = p2[:shape[0], :shape[1]]
    expected = np.eye(4)
    expected[:shape[0], :shape[1]] = mat
    text = tmp_path / 'k.txt'
    text.write_text('\n'.join(' '.join(map(str, row)) for row in mat))
    np.testing.assert_allclose(read_cam2img(text), expected)
    plain = tmp_path / 'k.json'
    plain.write_text(json.dumps(mat.tolist()))
    np.testing.assert_allclose(read_cam2img(plain), expected)
    keyed = tmp_path / 'keyed.json'
    keyed.write_text(json.dumps(dict(K=mat.tolist())))
    np.testing.assert_allclose(read_cam2img(keyed), expected)


@pytest.mark.parametrize(
    'content, match',
    [('1 0 0\n0 1 0\n0 0 1\n5', 'expected 9'),
     ('0 0 100\n0 700 100\n0 0 1', 'focal lengths must be positive'),
     ('700 0 100\n0 700 100\n1 0 1', 'third row'),
     ('700 0 nan\n0 700 100\n0 0 1', 'non-finite'),
     ('700 0 100 x\n0 700 100\n0 0 1', 'expected numbers'),
     ('P2: 700 0 100 0 0 700 100 0 0 0 1', 'needs 12 values'),
     ('', 'no numbers')])
def test_bad_calibration_files(tmp_path, content, match):
    path = tmp_path / 'calib.txt'
    path.write_text(content)
    with pytest.raises(ValueError, match=match):
        read_cam2img(path)


def test_bad_calibration_json_and_missing_file(tmp_path):
    path = tmp_path / 'calib.json'
    path.write_text('{"P2": [[1, 2], [3')
    with pytest.raises(ValueError, match='not valid JSON'):
        read_cam2img(path)
    path.write_text('{"intrinsics": []}')
    with pytest.raises(ValueError, match='cam2img, P2, K'):
        read_cam2img(path)
    with pytest.raises(FileNotFoundError, match='calibration file'):
        read_cam2img(tmp_path / 'missing.txt')
    with pytest.raises(ValueError, match='3x3, 3x4 or 4x4'):
        as_cam2img(np.eye(2))


def test_kitti_pose_file_gives_the_dataset_cur2prev(shared_sample_dir,
                                                    sample_info):
    expected = relative_pose(sample_info['image']['cam2global'],
                             sample_info['image']['sweeps'][2]['cam2global'])
    kind, poses = read_pose_file(shared_sample_dir / DRIVE)
    assert kind == 'cam2global' and poses.shape == (570, 4, 4)
    cur2prev = select_cur2prev(kind, poses, 1, frame=20, frame_offsets=[3])
    np.testing.assert_allclose(cur2prev[0], expected, atol=1e-12)
    # default offsets 1..N
    np.testing.assert_allclose(
        select_cur2prev(kind, poses, 2, frame=20),
        relative_pose(poses[20], poses[[19, 18]]))
    with pytest.raises(ValueError, match='frame 2 with offsets'):
        select_cur2prev(kind, poses, 1, frame=2, frame_offsets=[3])
    with pytest.raises(ValueError, match='exactly 2'):
        select_cur2prev(kind, poses, 1)


def test_two_pose_lines_and_matrix_files(tmp_path, sample_info):
    cur = sample_info['image']['cam2global']
    prev = sample_info['image']['sweeps'][2]['cam2global']
    expected = relative_pose(cur, prev)
    lines = tmp_path / 'poses.txt'
    lines.write_text('\n'.join(' '.join(f'{v:.9f}' for v in p[:3].ravel())
                               for p in (cur, prev)))
    kind, poses = read_pose_file(lines)
    np.testing.assert_allclose(
        select_cur2prev(kind, poses, 1)[0], expected, atol=1e-8)
    mat4 = tmp_path / 'cur2prev.txt'
    mat4.write_text('\n'.join(' '.join(f'{v:.12f}' for v in row)
                              for row in expected))
    mat34 = tmp_path / 'cur2prev_34.txt'
    mat34.write_text('\n'.join(' '.join(f'{v:.12f}' for v in row)
                               for row in expected[:3]))
    flat = tmp_path / 'cur2prev_16.txt'
    flat.write_text(' '.join(f'{v:.12f}' for v in expected.ravel()))
    as_json = tmp_path / 'cur2prev.json'
    as_json.write_text(json.dumps(dict(cur2prev=expected.tolist())))
    as_poses = tmp_path / 'cam2global.json'
    as_poses.write_text(
        json.dumps(dict(cam2global=[cur.tolist(), prev.tolist()])))
    for path in (mat4, mat34, flat, as_json):
        kind, mats = read_pose_file(path)
        assert kind == 'cur2prev'
        np.testing.assert_allclose(
            select_cur2prev(kind, mats, 1)[0], expected, atol=1e-10)
    kind, poses = read_pose_file(as_poses)
    assert kind == 'cam2global'
    np.testing.assert_allclose(
        select_cur2prev(kind, poses, 1)[0], expected, atol=1e-12)
    with pytest.raises(ValueError, match='frame index applies'):
        select_cur2prev('cur2prev', np.eye(4)[None], 1, frame=3)


@pytest.mark.parametrize(
    'content, match',
    [('2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1', 'not orthonormal'),
     ('1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1', 'non-finite'),
     ('1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n1 0 0', 'lines of'),
     ('1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1', 'lines of'),
     ('1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 -1 0', ':2: rotation')])
def test_bad_pose_files(tmp_path, content, match):
    path = tmp_path / 'pose.txt'
    path.write_text(content)
    with pytest.raises(ValueError, match=match):
        read_pose_file(path)


def test_cur2prev_checks():
    assert as_cur2prev(np.eye(4), 1).shape == (1, 4, 4)
    with pytest.raises(ValueError, match='expected 2 4x4'):
        as_cur2prev(np.eye(4), 2)
    bad = np.eye(4)
    bad[0, 3] = np.inf
    with pytest.raises(ValueError, match=r'cur2prev\[0\]: contains non-'):
        as_cur2prev(bad, 1)
    with pytest.raises(ValueError, match='at least one preceding'):
        cur2prev_from_cam2global(np.eye(4)[None])


@pytest.mark.parametrize('name', ['calib.txt', 'calib.json', 'pose.txt'])
def test_binary_calibration_and_pose_files_are_named(tmp_path, name):
    """A binary file given as --cam2img / --pose made the demo print a bare
    ``'utf-8' codec can't decode`` without the file: the error must name
    it and say that text was expected."""
    path = tmp_path / name
    path.write_bytes(b'P2: \xb1\xb2\x00\n')
    reader = read_pose_file if name == 'pose.txt' else read_cam2img
    with pytest.raises(ValueError) as err:
        reader(path)
    assert str(err.value) == (f'{path}: not a UTF-8 text file (byte 0xb1 at '
                              'offset 4); expected numbers or JSON in text '
                              'form')
