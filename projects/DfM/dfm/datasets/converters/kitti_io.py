"""Readers for the KITTI files the temporal converter uses.

Every reader validates what it reads and raises ``FileNotFoundError`` or
``ValueError`` naming the file (and line) and the problem (a binary or
otherwise non-UTF-8 text file included), so a malformed
tree fails at conversion time instead of deep inside a training pipeline.

Formats:

- ``calib/XXXXXX.txt``: lines ``KEY: v1 v2 ...`` with ``P0``..``P3``
  (3x4), ``R0_rect`` (3x3), ``Tr_velo_to_cam`` and ``Tr_imu_to_velo``
  (3x4); extra keys are ignored.
- ``label_2/XXXXXX.txt``: one object a line, 15 values (16 with a
  score); an empty file is a valid frame with no objects.
- ``ImageSets/*.txt``: one integer sample index a line.
- ``devkit/mapping/train_mapping.txt``: lines ``date drive frame``;
  ``train_rand.txt``: one comma-separated, 1-based permutation. Training
  sample ``i`` is line ``rand[i]`` of the mapping.
- ``raw/<drive>/pose.txt``: one camera pose a raw frame (line ``f`` is
  frame ``f``, 0-based), 12 values a line (row-major 3x4 ``[R|t]``).
"""
from pathlib import Path
from typing import Dict, List, Tuple, Union

import numpy as np
from PIL import Image, UnidentifiedImageError

from dfm.geometry import check_rigid
from dfm.utils.text_io import read_utf8_text

PathLike = Union[str, Path]

CALIB_SHAPES = {
    'P0': (3, 4),
    'P1': (3, 4),
    'P2': (3, 4),
    'P3': (3, 4),
    'R0_rect': (3, 3),
    'Tr_velo_to_cam': (3, 4),
    'Tr_imu_to_velo': (3, 4),
}

# KITTI difficulty thresholds (easy, moderate, hard), as the official
# devkit and mmdet3d's ``add_difficulty_to_annos`` define them.
_MIN_HEIGHT = (40, 25, 25)
_MAX_OCCLUSION = (0, 1, 2)
_MAX_TRUNCATION = (0.15, 0.3, 0.5)


def kitti_split_dir(training: bool) -> str:
    """``training`` or ``testing``: the folder of a KITTI split's files."""
    return 'training' if training else 'testing'


def _require_file(path: PathLike, what: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'{what} not found: {path}')
    return path


def _to_4x4(mat: np.ndarray) -> np.ndarray:
    out = np.eye(4, dtype=np.float64)
    out[:mat.shape[0], :mat.shape[1]] = mat
    return out


def read_calib(path: PathLike) -> Dict[str, np.ndarray]:
    """Read a KITTI object calibration file.

    Args:
        path: ``calib/XXXXXX.txt``.

    Returns:
        ``P0``..``P3``, ``R0_rect``, ``Tr_velo_to_cam``, ``Tr_imu_to_velo``
        as ``(4, 4)`` float64 arrays (padded with ``[0, 0, 0, 1]``, as
        mmdet3d's converter stores them).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not UTF-8 text, a key is missing or
            repeated, has the wrong number of values or non-numeric/
            non-finite values, or ``R0_rect`` / ``Tr_velo_to_cam`` is not a
            rigid transform.
    """
    path = _require_file(path, 'calibration file')
    values: Dict[str, np.ndarray] = {}
    for line_no, line in enumerate(
            read_utf8_text(path, 'a KITTI calibration file').splitlines(), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(':')
        key = key.strip()
        if not sep:
            raise ValueError(f'{path}:{line_no}: expected "KEY: values", '
                             f'got {line.strip()[:40]!r}')
        if key not in CALIB_SHAPES:
            continue
        if key in values:
            raise ValueError(f'{path}:{line_no}: key {key} appears twice')
        try:
            vec = np.array([float(v) for v in rest.split()], np.float64)
        except ValueError as err:
            raise ValueError(f'{path}:{line_no}: {key} has a non-numeric '
                             f'value ({err})') from None
        shape = CALIB_SHAPES[key]
        if vec.size != shape[0] * shape[1]:
            raise ValueError(f'{path}:{line_no}: {key} needs '
                             f'{shape[0] * shape[1]} values, got {vec.size}')
        if not np.isfinite(vec).all():
            raise ValueError(f'{path}:{line_no}: {key} has non-finite '
                             'values')
        values[key] = _to_4x4(vec.reshape(shape))
    missing = [k for k in CALIB_SHAPES if k not in values]
    if missing:
        raise ValueError(f'{path}: missing calibration keys {missing}')
    check_rigid(values['R0_rect'], f'{path}: R0_rect', atol=1e-3)
    check_rigid(values['Tr_velo_to_cam'], f'{path}: Tr_velo_to_cam', atol=1e-3)
    for key in ('P0', 'P1', 'P2', 'P3'):
        if values[key][2, 2] <= 0:
            raise ValueError(f'{path}: {key}[2, 2] must be positive (a '
                             'pinhole projection), got '
                             f'{values[key][2, 2]}')
    return values


def read_label(path: PathLike) -> Dict[str, np.ndarray]:
    """Read a KITTI ``label_2`` file into mmdet3d's v1 ``annos`` layout.

    Args:
        path: ``label_2/XXXXXX.txt``. An empty file is a frame without
            objects.

    Returns:
        ``name`` (M,) str, ``truncated`` (M,), ``occluded`` (M,) int,
        ``alpha`` (M,), ``bbox`` (M, 4) ``x1, y1, x2, y2``,
        ``dimensions`` (M, 3) **l, h, w** (reordered from the file's
        h, w, l, as mmdet3d does), ``location`` (M, 3) bottom centre in
        the camera frame, ``rotation_y`` (M,), ``score`` (M,) (0 without
        a score column), ``index`` (M,) int32 (running index of the cared
        objects, -1 for ``DontCare``) and ``group_ids`` (M,) int32.

    A cared object (any class but ``DontCare``, whose lines carry the
    placeholder dimensions -1) with a height, width or length <= 0 is an
    error, not a skipped line: no real KITTI object has one, so it means a
    corrupt file or swapped columns, and skipping it would silently change
    the ground truth that training and ``KittiMetric`` (which reads the
    same info file) see; the error names the line so it can be fixed.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not UTF-8 text, a line has neither 15 nor
            16 values, lines disagree on the score column, a value is not a
            finite number, or a cared object's dimensions are not positive.
    """
    path = _require_file(path, 'label file')
    rows: List[List[str]] = []
    line_nos: List[int] = []
    for line_no, line in enumerate(
            read_utf8_text(path, 'a KITTI label file').splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) not in (15, 16):
            raise ValueError(f'{path}:{line_no}: expected 15 values (16 '
                             f'with a score), got {len(fields)}')
        if rows and len(fields) != len(rows[0]):
            raise ValueError(f'{path}:{line_no}: {len(fields)} values, but '
                             f'earlier lines have {len(rows[0])}')
        rows.append(fields)
        line_nos.append(line_no)
    names = np.array([r[0] for r in rows], dtype=str)
    num_values = len(rows[0]) - 1 if rows else 14
    try:
        nums = np.array([[float(v) for v in r[1:]] for r in rows],
                        np.float64).reshape(len(rows), num_values)
    except ValueError as err:
        raise ValueError(f'{path}: non-numeric label value ({err})') from None
    if not np.isfinite(nums).all():
        bad = int(np.nonzero(~np.isfinite(nums).all(1))[0][0])
        raise ValueError(f'{path}: object {bad} has non-finite values')
    cared = names != 'DontCare'
    bad_dims = cared & (nums[:, 7:10] <= 0).any(1)
    if bad_dims.any():
        bad = int(np.nonzero(bad_dims)[0][0])
        height, width, length = nums[bad, 7:10]
        raise ValueError(
            f'{path}:{line_nos[bad]}: {names[bad]} has dimensions height '
            f'{height:g}, width {width:g}, length {length:g}; expected all '
            '> 0 metres (only DontCare lines carry -1)')
    index = np.full(len(rows), -1, np.int32)
    index[cared] = np.arange(int(cared.sum()), dtype=np.int32)
    has_score = nums.shape[1] == 15
    return dict(
        name=names,
        truncated=nums[:, 0].copy(),
        occluded=nums[:, 1].astype(np.int64),
        alpha=nums[:, 2].copy(),
        bbox=nums[:, 3:7].copy(),
        dimensions=nums[:, 7:10][:, [2, 0, 1]].copy(),
        location=nums[:, 10:13].copy(),
        rotation_y=nums[:, 13].copy(),
        score=nums[:, 14].copy() if has_score else np.zeros(len(rows)),
        index=index,
        group_ids=np.arange(len(rows), dtype=np.int32))


def kitti_difficulty(annos: Dict[str, np.ndarray]) -> np.ndarray:
    """KITTI difficulty (0 easy, 1 moderate, 2 hard, -1 none) of each
    object, with the devkit's thresholds on 2D height, occlusion and
    truncation (the same as mmdet3d's ``add_difficulty_to_annos``).

    Args:
        annos: ``bbox`` (M, 4), ``occluded`` (M,), ``truncated`` (M,).

    Returns:
        ``(M,)`` int32.
    """
    height = annos['bbox'][:, 3] - annos['bbox'][:, 1]
    occ = annos['occluded']
    trunc = annos['truncated']
    ok = [(occ <= o) & (height > h) & (trunc <= t)
          for h, o, t in zip(_MIN_HEIGHT, _MAX_OCCLUSION, _MAX_TRUNCATION)]
    easy, moderate, hard = ok
    diff = np.full(len(height), -1, np.int32)
    diff[np.logical_xor(hard, moderate)] = 2
    diff[np.logical_xor(easy, moderate)] = 1
    diff[easy] = 0
    return diff


def read_image_set(path: PathLike) -> List[int]:
    """Read an ``ImageSets/*.txt`` split file (one sample index a line).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not UTF-8 text, a line is not a
            non-negative integer, or an index repeats.
    """
    path = _require_file(path, 'split file')
    ids = []
    for line_no, line in enumerate(
            read_utf8_text(path, 'a KITTI split file').splitlines(), 1):
        text = line.strip()
        if not text:
            continue
        if not text.isdigit():
            raise ValueError(f'{path}:{line_no}: expected a sample index, '
                             f'got {text[:20]!r}')
        ids.append(int(text))
    if len(set(ids)) != len(ids):
        raise ValueError(f'{path}: repeated sample indices')
    return ids


def read_raw_mapping(mapping_path: PathLike,
                     rand_path: PathLike) -> List[Tuple[str, int]]:
    """Map training sample indices to raw drives and frames.

    Args:
        mapping_path: ``devkit/mapping/train_mapping.txt``.
        rand_path: ``devkit/mapping/train_rand.txt``.

    Returns:
        ``mapping[i] = (drive, frame)`` for training sample ``i``: the
        drive folder name (e.g. ``2011_09_26_drive_0064_sync``) and the
        0-based raw frame index.

    Raises:
        FileNotFoundError: a file does not exist.
        ValueError: a file is not UTF-8 text, a mapping line is not
            ``date drive frame``, or the permutation has non-integers or
            entries outside ``1..len(mapping)``.
    """
    mapping_path = _require_file(mapping_path, 'raw mapping file')
    rand_path = _require_file(rand_path, 'raw mapping permutation')
    lines = []
    mapping_text = read_utf8_text(mapping_path, 'a KITTI raw mapping file')
    for line_no, line in enumerate(mapping_text.splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 3 or not fields[2].isdigit():
            raise ValueError(f'{mapping_path}:{line_no}: expected '
                             f'"date drive frame", got {line.strip()!r}')
        lines.append((fields[1], int(fields[2])))
    rand_text = read_utf8_text(rand_path, 'a KITTI raw mapping permutation')
    entries = [e.strip() for e in rand_text.split(',')]
    entries = [e for e in entries if e]
    if not all(e.isdigit() for e in entries):
        raise ValueError(f'{rand_path}: expected comma-separated positive '
                         'integers')
    rand = [int(e) for e in entries]
    if rand and (min(rand) < 1 or max(rand) > len(lines)):
        raise ValueError(f'{rand_path}: entries must be 1-based line '
                         f'numbers of {mapping_path} (1..{len(lines)}), '
                         f'got range {min(rand)}..{max(rand)}')
    return [lines[r - 1] for r in rand]


def read_poses(path: PathLike) -> np.ndarray:
    """Read a raw drive's ``pose.txt``.

    Args:
        path: ``raw/<drive>/pose.txt``.

    Returns:
        ``(F, 4, 4)`` float64 ``cam2global`` of frames ``0..F-1``.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not UTF-8 text or is empty, a line does
            not have 12 numbers, or a pose is non-finite or not rigid (the
            line is named).
    """
    path = _require_file(path, 'pose file')
    rows = []
    for line_no, line in enumerate(
            read_utf8_text(path, 'a KITTI pose file').splitlines(), 1):
        fields = line.split()
        if len(fields) != 12:
            raise ValueError(f'{path}:{line_no}: expected 12 values (a '
                             f'row-major 3x4 [R|t]), got {len(fields)}')
        try:
            rows.append([float(v) for v in fields])
        except ValueError as err:
            raise ValueError(f'{path}:{line_no}: non-numeric pose value '
                             f'({err})') from None
    if not rows:
        raise ValueError(f'{path}: no poses')
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = np.array(rows, np.float64).reshape(-1, 3, 4)
    try:
        check_rigid(poses, str(path), atol=1e-3)
    except ValueError:
        for i, pose in enumerate(poses):
            check_rigid(pose, f'{path}:{i + 1}', atol=1e-3)
        raise
    return poses


def read_image_size(path: PathLike) -> Tuple[int, int]:
    """``(height, width)`` of an image file, from its header.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not a readable image.
    """
    path = _require_file(path, 'image')
    try:
        with Image.open(path) as img:
            width, height = img.size
    except UnidentifiedImageError:
        raise ValueError(f'{path}: not a readable image') from None
    return int(height), int(width)


def read_velodyne(path: PathLike, num_features: int = 4) -> np.ndarray:
    """Read a KITTI velodyne scan.

    Returns:
        ``(P, num_features)`` float32 (x, y, z, reflectance).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: its size is not a multiple of ``num_features`` float32.
    """
    path = _require_file(path, 'velodyne file')
    raw = np.fromfile(path, dtype=np.float32)
    if raw.size % num_features:
        raise ValueError(f'{path}: {raw.size} float32 values is not a '
                         f'multiple of {num_features} (x, y, z, r)')
    return raw.reshape(-1, num_features)


def format_calib(calib: Dict[str, np.ndarray]) -> str:
    """The text of a KITTI calibration file (the inverse of
    :func:`read_calib`; values written losslessly).

    Args:
        calib: ``P0``..``P3``, ``R0_rect``, ``Tr_velo_to_cam``,
            ``Tr_imu_to_velo``, each ``(3, 3)``/``(3, 4)`` or padded
            ``(4, 4)`` (as :func:`read_calib` and the info files hold them).

    Returns:
        str: ``KEY: values`` lines.
    """
    lines = []
    for key, (rows, cols) in CALIB_SHAPES.items():
        mat = np.asarray(calib[key], dtype=np.float64)[:rows, :cols]
        lines.append(f'{key}: ' +
                     ' '.join(repr(float(v)) for v in mat.ravel()))
    return '\n'.join(lines) + '\n'


def format_label(annos: Dict[str, np.ndarray]) -> str:
    """The text of a KITTI ``label_2`` file from mmdet3d's v1 ``annos``
    (the inverse of :func:`read_label`).

    Args:
        annos: ``name``, ``truncated``, ``occluded``, ``alpha``, ``bbox``
            (M, 4), ``dimensions`` (M, 3) as ``(l, h, w)``, ``location`` (M,
            3), ``rotation_y``.

    Returns:
        str: one line per object (KITTI's column order, ``h w l``).
    """
    rows = []
    for i, name in enumerate(annos['name']):
        length, height, width = annos['dimensions'][i]
        values = [
            float(annos['truncated'][i]),
            int(annos['occluded'][i]),
            float(annos['alpha'][i]), *(float(v) for v in annos['bbox'][i]),
            float(height),
            float(width),
            float(length), *(float(v) for v in annos['location'][i]),
            float(annos['rotation_y'][i])
        ]
        rows.append(' '.join([str(name)] + [repr(v) for v in values]))
    return '\n'.join(rows) + '\n'
