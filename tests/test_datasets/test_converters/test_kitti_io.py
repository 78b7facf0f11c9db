"""Readers of KITTI files: values, and clear errors on bad input."""
import numpy as np
import pytest

from dfm.datasets.converters import (kitti_difficulty, read_calib,
                                     read_image_set, read_image_size,
                                     read_label, read_poses, read_raw_mapping,
                                     read_velodyne)

P2 = ('7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 '
      '7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 '
      '1.000000e+00 2.745884e-03')
EYE34 = '1 0 0 0 0 1 0 0 0 0 1 0'
VELO2CAM = '0 -1 0 0.1 0 0 -1 0.2 1 0 0 0.3'


def calib_lines(**override):
    lines = dict(
        P0=EYE34,
        P1=EYE34,
        P2=P2,
        P3=EYE34,
        R0_rect='1 0 0 0 1 0 0 0 1',
        Tr_velo_to_cam=VELO2CAM,
        Tr_imu_to_velo=EYE34)
    lines.update(override)
    return '\n'.join(f'{k}: {v}'
                     for k, v in lines.items() if v is not None) + '\n'


def test_read_calib_values(tmp_path):
    path = tmp_path / 'calib.txt'
    path.write_text(calib_lines())
    calib = read_calib(path)
    assert set(calib) == {
        'P0', 'P1', 'P2', 'P3', 'R0_rect', 'Tr_velo_to_cam', 'Tr_imu_to_velo'
    }
    for value in calib.values():
        assert value.shape == (4, 4) and value.dtype == np.float64
        np.testing.assert_array_equal(value[3], [0, 0, 0, 1])
    assert calib['P2'][0, 3] == pytest.approx(44.85728)
    assert calib['P2'][2, 3] == pytest.approx(2.745884e-03)
    np.testing.assert_array_equal(calib['Tr_velo_to_cam'][:3, 3],
                                  [0.1, 0.2, 0.3])


@pytest.mark.parametrize('override, message', [
    (dict(P2=None), "missing calibration keys ['P2']"),
    (dict(P2='1 2 3'), 'P2 needs 12 values, got 3'),
    (dict(R0_rect='1 0 0 0 1 0 0 0 x'), 'R0_rect has a non-numeric'),
    (dict(P0=EYE34.replace('1', 'nan', 1)), 'P0 has non-finite'),
    (dict(Tr_velo_to_cam='2 0 0 0 0 1 0 0 0 0 1 0'), 'not orthonormal'),
    (dict(P3='1 0 0 0 0 1 0 0 0 0 -1 0'), 'P3[2, 2] must be positive'),
])
def test_read_calib_malformed(tmp_path, override, message):
    path = tmp_path / '000001.txt'
    path.write_text(calib_lines(**override))
    with pytest.raises(ValueError) as err:
        read_calib(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_read_calib_missing_file_and_duplicate_key(tmp_path):
    with pytest.raises(FileNotFoundError, match='calibration file'):
        read_calib(tmp_path / 'nope.txt')
    path = tmp_path / 'dup.txt'
    path.write_text(calib_lines() + f'P2: {P2}\n')
    with pytest.raises(ValueError, match='P2 appears twice'):
        read_calib(path)


LABEL = ('Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 '
         '-0.65 1.71 46.70 -1.59\n'
         'Pedestrian 0.50 2 0.21 100.00 150.00 130.00 240.00 1.80 0.60 '
         '0.80 -8.00 1.70 12.00 -0.30\n'
         'DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 '
         '-1000 -1000 -10\n')


def test_read_label_layout(tmp_path):
    path = tmp_path / 'label.txt'
    path.write_text(LABEL)
    annos = read_label(path)
    assert list(annos['name']) == ['Car', 'Pedestrian', 'DontCare']
    # file h, w, l -> l, h, w
    np.testing.assert_allclose(annos['dimensions'][0], [3.64, 1.65, 1.67])
    np.testing.assert_allclose(annos['location'][0], [-0.65, 1.71, 46.70])
    np.testing.assert_allclose(annos['bbox'][1], [100, 150, 130, 240])
    np.testing.assert_array_equal(annos['occluded'], [0, 2, -1])
    np.testing.assert_array_equal(annos['index'], [0, 1, -1])
    np.testing.assert_array_equal(annos['group_ids'], [0, 1, 2])
    np.testing.assert_array_equal(annos['score'], [0, 0, 0])
    # Car: 26.8 px high, not occluded -> moderate; Pedestrian: truncated
    # 0.5, occluded 2 -> hard; DontCare is 20 px high -> none.
    np.testing.assert_array_equal(kitti_difficulty(annos), [1, 2, -1])


def test_read_label_with_score_and_empty(tmp_path):
    path = tmp_path / 'scored.txt'
    path.write_text(LABEL.splitlines()[0] + ' 0.75\n')
    assert read_label(path)['score'][0] == pytest.approx(0.75)
    empty = tmp_path / 'empty.txt'
    empty.write_text('')
    annos = read_label(empty)
    assert annos['name'].shape == (0, )
    assert annos['bbox'].shape == (0, 4)
    assert annos['dimensions'].shape == (0, 3)
    assert kitti_difficulty(annos).shape == (0, )


@pytest.mark.parametrize('text, message', [
    ('Car 0 0 0 1 2 3 4 5 6 7 8 9\n', ':1: expected 15 values'),
    (LABEL.splitlines()[0] + ' 0.5\n' + LABEL.splitlines()[1] + '\n',
     ':2: 15 values, but earlier lines have 16'),
    (LABEL.replace('46.70', 'abc'), 'non-numeric label value'),
    (LABEL.replace('46.70', 'inf'), 'object 0 has non-finite'),
])
def test_read_label_malformed(tmp_path, text, message):
    path = tmp_path / '000002.txt'
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        read_label(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_read_label_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match='label file not found'):
        read_label(tmp_path / '000003.txt')


def pose_line(yaw: float, t=(0.0, 0.0, 0.0)) -> str:
    c, s = np.cos(yaw), np.sin(yaw)
    mat = [[c, 0, s, t[0]], [0, 1, 0, t[1]], [-s, 0, c, t[2]]]
    return ' '.join(f'{v:.9f}' for v in np.ravel(mat))


def test_read_poses(tmp_path):
    path = tmp_path / 'pose.txt'
    path.write_text(
        '\n'.join([pose_line(0.0), pose_line(0.1, (1, 2, 3))]) + '\n')
    poses = read_poses(path)
    assert poses.shape == (2, 4, 4) and poses.dtype == np.float64
    np.testing.assert_allclose(poses[0], np.eye(4))
    np.testing.assert_allclose(poses[1][:3, 3], [1, 2, 3])
    np.testing.assert_allclose(poses[1][0, 0], np.cos(0.1), atol=1e-9)


@pytest.mark.parametrize('lines, message', [
    ([pose_line(0.0), '1 0 0 0 0 1 0 0 0 0 1'], ':2: expected 12 values'),
    ([pose_line(0.0),
      pose_line(0.1).replace('0.000000000', 'x', 1)], ':2: non-numeric'),
    ([pose_line(0.0), '2 0 0 0 0 1 0 0 0 0 1 0'], ':2: rotation part'),
    ([pose_line(0.0),
      pose_line(0.2), 'nan 0 0 0 0 1 0 0 0 0 1 0'], ':3: contains non-finite'),
    ([pose_line(0.0), '-1 0 0 0 0 1 0 0 0 0 1 0'], ':2: rotation part has '
     'determinant'),
    ([], 'no poses'),
])
def test_read_poses_malformed(tmp_path, lines, message):
    path = tmp_path / 'pose.txt'
    path.write_text(''.join(line + '\n' for line in lines))
    with pytest.raises(ValueError) as err:
        read_poses(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_read_raw_mapping(tmp_path):
    mapping = tmp_path / 'train_mapping.txt'
    rand = tmp_path / 'train_rand.txt'
    mapping.write_text('2011_09_26 2011_09_26_drive_0001_sync 0000000005\n'
                       '2011_09_26 2011_09_26_drive_0002_sync 0000000010\n')
    rand.write_text('2,1,\n')
    assert read_raw_mapping(mapping,
                            rand) == [('2011_09_26_drive_0002_sync', 10),
                                      ('2011_09_26_drive_0001_sync', 5)]
    rand.write_text('3,1')
    with pytest.raises(ValueError, match=r'1-based line numbers .*\(1\.\.2\)'):
        read_raw_mapping(mapping, rand)
    rand.write_text('1,a')
    with pytest.raises(ValueError, match='comma-separated positive'):
        read_raw_mapping(mapping, rand)
    mapping.write_text('2011_09_26 drive_0001\n')
    with pytest.raises(ValueError, match='train_mapping.txt:1: expected'):
        read_raw_mapping(mapping, rand)
    with pytest.raises(FileNotFoundError, match='raw mapping'):
        read_raw_mapping(tmp_path / 'none.txt', rand)


def test_read_image_set(tmp_path):
    path = tmp_path / 'train.txt'
    path.write_text('000003\n000010\n\n')
    assert read_image_set(path) == [3, 10]
    path.write_text('000003\nfoo\n')
    with pytest.raises(ValueError, match='train.txt:2: expected a sample'):
        read_image_set(path)
    path.write_text('3\n3\n')
    with pytest.raises(ValueError, match='repeated'):
        read_image_set(path)
    with pytest.raises(FileNotFoundError, match='split file'):
        read_image_set(tmp_path / 'val.txt')


def test_read_velodyne_and_image_size(tmp_path):
    points = np.arange(8, dtype=np.float32)
    path = tmp_path / 'scan.bin'
    points.tofile(path)
    np.testing.assert_array_equal(read_velodyne(path), points.reshape(2, 4))
    points[:7].tofile(path)
    with pytest.raises(ValueError, match='not a multiple of 4'):
        read_velodyne(path)
    import cv2
    img_path = tmp_path / 'img.png'
    cv2.imwrite(str(img_path), np.zeros((7, 11, 3), np.uint8))
    assert read_image_size(img_path) == (7, 11)
    bad = tmp_path / 'bad.png'
    bad.write_bytes(b'not an image')
    with pytest.raises(ValueError, match='not a readable image'):
        read_image_size(bad)
    with pytest.raises(FileNotFoundError, match='image not found'):
        read_image_size(tmp_path / 'none.png')


@pytest.mark.parametrize('reader, name, what', [
    (read_calib, '000004.txt', 'calibration file'),
    (read_label, '000004.txt', 'label file'),
    (read_poses, 'pose.txt', 'pose file'),
    (read_image_set, 'train.txt', 'split file'),
])
def test_non_utf8_text_files_are_named(tmp_path, reader, name, what):
    """A binary file given as KITTI text raised a bare ``'utf-8' codec
    can't decode`` without the file's name; the error must name the file
    and say a text file was expected."""
    path = tmp_path / name
    path.write_bytes(b'P2: 7.2\xb1\x00\xff binary\n')
    with pytest.raises(ValueError) as err:
        reader(path)
    message = str(err.value)
    assert message == (f'{path}: not a UTF-8 text file (byte 0xb1 at offset '
                       f'7); expected a KITTI {what} in text form')


@pytest.mark.parametrize('column, value', [(8, '-1.5'), (9, '0'),
                                           (10, '-0.01')])
def test_read_label_rejects_non_positive_dimensions(tmp_path, column, value):
    """A cared object with height/width/length <= 0 was stored silently
    (h = -1.5 reached training and KittiMetric); it must raise naming the
    line, while DontCare's placeholder -1 dimensions stay accepted."""
    lines = LABEL.splitlines()
    fields = lines[1].split()
    fields[column] = value
    lines[1] = ' '.join(fields)
    path = tmp_path / '000005.txt'
    path.write_text('\n'.join(lines) + '\n')
    with pytest.raises(ValueError) as err:
        read_label(path)
    assert str(
        err.value).startswith(f'{path}:2: Pedestrian has dimensions height ')
    assert 'expected all > 0 metres (only DontCare lines carry -1)' in str(
        err.value)
    valid = tmp_path / '000006.txt'
    valid.write_text(LABEL)
    annos = read_label(valid)
    assert annos['name'][2] == 'DontCare'
    np.testing.assert_array_equal(annos['dimensions'][2], [-1, -1, -1])


def test_format_calib_and_label_round_trip(tmp_path):
    """Catches a writer that reorders KITTI's columns (``h w l`` in the file,
    ``l h w`` in ``annos``), drops a key or rounds a value: what
    ``format_calib`` / ``format_label`` write reads back identically."""
    from dfm.datasets.converters.kitti_io import format_calib, format_label

    rng = np.random.default_rng(0)
    calib = {key: np.eye(4) for key in ('R0_rect', 'Tr_velo_to_cam')}
    calib['Tr_velo_to_cam'][:3, 3] = [0.27, -0.08, -0.06]
    for key in ('P0', 'P1', 'P2', 'P3', 'Tr_imu_to_velo'):
        calib[key] = np.vstack([rng.random((3, 4)) + 0.5, [0, 0, 0, 1]])
    path = tmp_path / 'calib.txt'
    path.write_text(format_calib(calib))
    back = read_calib(path)
    for key, value in calib.items():
        np.testing.assert_array_equal(back[key], value, err_msg=key)
    label = tmp_path / 'label.txt'
    label.write_text('Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 '
                     '3.64 -0.65 1.71 46.70 -1.59\n'
                     'Pedestrian 0.31 2 0.25 10.5 20.25 30.75 40.125 1.75 '
                     '0.6 0.8 1.0 1.5 8.25 0.125\n')
    annos = read_label(label)
    label_back = tmp_path / 'label_back.txt'
    label_back.write_text(format_label(annos))
    again = read_label(label_back)
    for key, value in annos.items():
        np.testing.assert_array_equal(again[key], value, err_msg=key)
