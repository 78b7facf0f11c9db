"""Readers and checks of the inference inputs: intrinsics and ego-motion.

Every function validates what it reads and raises ``FileNotFoundError`` or
``ValueError`` naming the file (or field) and what was expected.

Intrinsics (``cam2img``, ``projects/DfM/docs/conventions.md``):

- a KITTI calibration file: lines ``KEY: v1 v2 ...``; the projection of
  ``key`` (default ``P2``, 12 values, row-major 3x4) is used;
- a JSON file: a nested list (3x3, 3x4 or 4x4), or an object with one of the
  keys ``cam2img``, ``P2``, ``K`` holding one;
- a text file of 9, 12 or 16 numbers (3x3 ``K``, 3x4 ``P``, 4x4), in any
  line layout.

Ego-motion (``cur2prev``, current camera -> preceding camera):

- a JSON file: a 4x4 (or N x 4 x 4) nested list, or an object with
  ``cur2prev`` (4x4 or N x 4 x 4) or ``cam2global`` (a list of N + 1 poses,
  current first, each 4x4 or 12 values);
- a text file whose lines have 4 values: 4 * N lines (N stacked 4x4
  ``cur2prev``) or 3 lines (a 3x4 ``[R|t]``); a single line of 16 values is
  one 4x4;
- a text file whose lines have 12 values: KITTI ``pose.txt`` lines
  (``cam2global``, row-major 3x4): see :func:`cur2prev_from_cam2global`.
"""
import json
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from ..geometry import check_cam2img, check_rigid, relative_pose
from ..utils.text_io import read_utf8_text

PathLike = Union[str, Path]

#: Tolerance on the rigidity of poses typed or stored with ~6 decimals.
POSE_ATOL = 1e-3


def _require_file(path: PathLike, what: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'{what} not found: {path}')
    return path


def _numbers(text: str, path: Path) -> List[List[float]]:
    """Numeric lines of a text file (blank lines and ``#`` comments
    skipped)."""
    rows = []
    for line_no, line in enumerate(text.splitlines(), 1):
        line = line.split('#', 1)[0].replace(',', ' ').strip()
        if not line:
            continue
        try:
            rows.append([float(v) for v in line.split()])
        except ValueError:
            raise ValueError(f'{path}:{line_no}: expected numbers, got '
                             f'{line[:40]!r}') from None
    if not rows:
        raise ValueError(f'{path}: no numbers found')
    return rows


def _load_json(path: Path):
    try:
        return json.loads(read_utf8_text(path, 'numbers or JSON'))
    except json.JSONDecodeError as err:
        raise ValueError(f'{path}: not valid JSON ({err})') from None


def _as_array(value, name: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f'{name}: expected a numeric matrix, got '
                         f'{str(value)[:60]!r}') from None


def as_cam2img(mat, name: str = 'cam2img') -> np.ndarray:
    """A 3x3 ``K``, 3x4 ``P`` or 4x4 matrix as the 4x4 float64 ``cam2img``,
    validated.

    Args:
        mat: ``(3, 3)``, ``(3, 4)`` or ``(4, 4)`` array-like.
        name: what the matrix is (field or file), for error messages.

    Returns:
        ``(4, 4)`` float64.

    Raises:
        ValueError: wrong shape, non-finite values, non-positive focal
            lengths, a third row other than ``[0, 0, c, t]`` with ``c > 0``,
            a 4x4 whose last row is not ``[0, 0, 0, 1]``, or a singular
            matrix.
    """
    mat = _as_array(mat, name)
    if mat.shape not in ((3, 3), (3, 4), (4, 4)):
        raise ValueError(f'{name}: expected a 3x3, 3x4 or 4x4 camera matrix, '
                         f'got shape {mat.shape}')
    if not np.isfinite(mat).all():
        raise ValueError(f'{name}: contains non-finite values')
    out = np.eye(4)
    out[:mat.shape[0], :mat.shape[1]] = mat
    if out[0, 0] <= 0 or out[1, 1] <= 0:
        raise ValueError(f'{name}: focal lengths must be positive, got '
                         f'fx={out[0, 0]:g}, fy={out[1, 1]:g}')
    if out[2, 0] != 0 or out[2, 1] != 0 or out[2, 2] <= 0:
        raise ValueError(f'{name}: third row must be [0, 0, c, t] with c > 0 '
                         f'(a pinhole projection), got {out[2].tolist()}')
    check_cam2img(torch.from_numpy(out), name)
    return out


def read_cam2img(path: PathLike, calib_key: str = 'P2') -> np.ndarray:
    """Read the intrinsics of a camera (formats: module docstring).

    Args:
        path: KITTI calibration, JSON or text file.
        calib_key: projection used from a KITTI calibration file.

    Returns:
        ``(4, 4)`` float64 ``cam2img``.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file cannot be parsed or the matrix is not a valid
            pinhole projection (see :func:`as_cam2img`).
    """
    path = _require_file(path, 'calibration file')
    text = read_utf8_text(path, 'numbers or JSON')
    if path.suffix.lower() == '.json':
        data = _load_json(path)
        if isinstance(data, dict):
            keys = [k for k in ('cam2img', 'P2', 'K') if k in data]
            if not keys:
                raise ValueError(f'{path}: JSON object needs one of the keys '
                                 f'cam2img, P2, K; got {sorted(data)}')
            data = data[keys[0]]
        return as_cam2img(data, str(path))
    if ':' in text:
        return _kitti_projection(text, path, calib_key)
    values = [v for row in _numbers(text, path) for v in row]
    shapes = {9: (3, 3), 12: (3, 4), 16: (4, 4)}
    if len(values) not in shapes:
        raise ValueError(f'{path}: expected 9 (3x3), 12 (3x4) or 16 (4x4) '
                         f'numbers, got {len(values)}')
    return as_cam2img(np.reshape(values, shapes[len(values)]), str(path))


def _kitti_projection(text: str, path: Path, key: str) -> np.ndarray:
    for line_no, line in enumerate(text.splitlines(), 1):
        name, sep, rest = line.partition(':')
        if not sep or name.strip() != key:
            continue
        try:
            values = [float(v) for v in rest.split()]
        except ValueError:
            raise ValueError(f'{path}:{line_no}: {key} has a non-numeric '
                             'value') from None
        if len(values) != 12:
            raise ValueError(f'{path}:{line_no}: {key} needs 12 values (a '
                             f'3x4 projection), got {len(values)}')
        return as_cam2img(np.reshape(values, (3, 4)), f'{path}: {key}')
    raise ValueError(f'{path}: no "{key}:" line (a KITTI calibration file '
                     f'with the {key} projection was expected)')


def as_cur2prev(mat, num_prev: int, name: str = 'cur2prev') -> np.ndarray:
    """Validate the motion to the preceding frames.

    Args:
        mat: ``(4, 4)`` (one preceding frame) or ``(N, 4, 4)``.
        num_prev: number of preceding frames N.
        name: field or file, for error messages.

    Returns:
        ``(N, 4, 4)`` float64.

    Raises:
        ValueError: wrong shape or count, or not finite rigid transforms.
    """
    mat = _as_array(mat, name)
    if mat.shape == (4, 4):
        mat = mat[None]
    if mat.ndim != 3 or mat.shape[1:] != (4, 4) or len(mat) != num_prev:
        raise ValueError(f'{name}: expected {num_prev} 4x4 rigid transform(s) '
                         f'(one per preceding frame), got shape {mat.shape}')
    for i, pose in enumerate(mat):
        check_rigid(pose, f'{name}[{i}]', atol=POSE_ATOL)
    return mat


def cur2prev_from_cam2global(cam2global: np.ndarray,
                             name: str = 'cam2global') -> np.ndarray:
    """``cur2prev`` of each preceding frame from camera poses.

    Args:
        cam2global: ``(N + 1, 4, 4)``, the current frame first.
        name: field or file, for error messages.

    Returns:
        ``(N, 4, 4)`` float64, ``inv(cam2global[i]) @ cam2global[0]``.
    """
    cam2global = _as_array(cam2global, name)
    if cam2global.ndim != 3 or cam2global.shape[1:] != (
            4, 4) or len(cam2global) < 2:
        raise ValueError(f'{name}: expected the poses of the current and at '
                         'least one preceding frame, (N + 1, 4, 4), got '
                         f'shape {cam2global.shape}')
    for i, pose in enumerate(cam2global):
        check_rigid(pose, f'{name}[{i}]', atol=POSE_ATOL)
    return relative_pose(cam2global[:1], cam2global[1:])


def _pose_lines(rows: List[List[float]], path: Path) -> np.ndarray:
    """KITTI ``pose.txt`` rows (12 values each) as ``(F, 4, 4)``."""
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = np.asarray(rows).reshape(-1, 3, 4)
    for i, pose in enumerate(poses):
        check_rigid(pose, f'{path}:{i + 1}', atol=POSE_ATOL)
    return poses


def read_pose_file(path: PathLike) -> Tuple[str, np.ndarray]:
    """Read a pose file (formats: module docstring).

    Returns:
        tuple: ``('cur2prev', (N, 4, 4))`` or ``('cam2global', (F, 4, 4))``
        (KITTI ``pose.txt`` lines, or a JSON ``cam2global`` list).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: it cannot be parsed, or a pose is not a finite rigid
            transform (the line is named).
    """
    path = _require_file(path, 'pose file')
    if path.suffix.lower() == '.json':
        data = _load_json(path)
        if isinstance(data, dict):
            if 'cur2prev' in data:
                mats = _as_array(data['cur2prev'], f'{path}: cur2prev')
                return 'cur2prev', as_cur2prev(
                    mats, 1 if mats.ndim == 2 else len(mats),
                    f'{path}: cur2prev')
            if 'cam2global' in data:
                poses = _as_array(data['cam2global'], f'{path}: cam2global')
                if poses.ndim == 2 and poses.shape[1] == 12:
                    return 'cam2global', _pose_lines(poses.tolist(), path)
                if poses.ndim != 3 or poses.shape[1:] != (4, 4):
                    raise ValueError(
                        f'{path}: cam2global must be a list of 4x4 poses or '
                        f'of 12-value rows, got shape {poses.shape}')
                for i, pose in enumerate(poses):
                    check_rigid(
                        pose, f'{path}: cam2global[{i}]', atol=POSE_ATOL)
                return 'cam2global', poses
            raise ValueError(f'{path}: JSON object needs a cur2prev or '
                             f'cam2global key, got {sorted(data)}')
        mats = _as_array(data, str(path))
        return 'cur2prev', as_cur2prev(mats,
                                       1 if mats.ndim == 2 else len(mats),
                                       str(path))
    rows = _numbers(read_utf8_text(path, 'numbers or JSON'), path)
    widths = {len(r) for r in rows}
    if widths == {12}:
        return 'cam2global', _pose_lines(rows, path)
    if widths == {16} and len(rows) == 1:
        return 'cur2prev', as_cur2prev(
            np.reshape(rows[0], (4, 4)), 1, str(path))
    if widths == {4} and len(rows) == 3:
        mat = np.eye(4)
        mat[:3] = rows
        return 'cur2prev', as_cur2prev(mat, 1, str(path))
    if widths == {4} and len(rows) % 4 == 0:
        mats = np.reshape(rows, (-1, 4, 4))
        return 'cur2prev', as_cur2prev(mats, len(mats), str(path))
    raise ValueError(
        f'{path}: expected 4x4 matrices (lines of 4 values, 4 per matrix), '
        'a 3x4 [R|t] (3 lines of 4), one line of 16 values, or KITTI '
        f'pose.txt lines of 12 values; got {len(rows)} line(s) of '
        f'{sorted(widths)} values')


def select_cur2prev(kind: str,
                    poses: np.ndarray,
                    num_prev: int,
                    frame: Optional[int] = None,
                    frame_offsets: Optional[Sequence[int]] = None,
                    name: str = 'pose') -> np.ndarray:
    """``cur2prev`` for one sample from what :func:`read_pose_file` read.

    Args:
        kind: ``'cur2prev'`` or ``'cam2global'``.
        poses: the matrices read.
        num_prev: number of preceding frames N of the sample.
        frame: with ``cam2global`` poses, the index (0-based line) of the
            current frame; None: the poses are exactly the current frame
            followed by its N preceding frames.
        frame_offsets: with ``frame``, the offset ``k`` of each preceding
            frame (its pose is line ``frame - k``); default ``1..N``.
        name: the file, for error messages.

    Returns:
        ``(N, 4, 4)`` float64.
    """
    if kind == 'cur2prev':
        if frame is not None:
            raise ValueError(f'{name}: holds cur2prev matrices; a frame '
                             'index applies to cam2global poses (pose.txt)')
        return as_cur2prev(poses, num_prev, name)
    if kind != 'cam2global':
        raise ValueError(f'kind must be cur2prev or cam2global, got {kind!r}')
    if frame is None:
        if len(poses) != num_prev + 1:
            raise ValueError(
                f'{name}: {len(poses)} cam2global poses; without a frame '
                f'index exactly {num_prev + 1} are expected (the current '
                'frame first, then each preceding frame)')
        return cur2prev_from_cam2global(poses, name)
    offsets = list(range(
        1, num_prev +
        1)) if frame_offsets is None else [int(k) for k in frame_offsets]
    if len(offsets) != num_prev:
        raise ValueError(f'{name}: {len(offsets)} frame offsets for '
                         f'{num_prev} preceding frame(s)')
    indices = [frame] + [frame - k for k in offsets]
    bad = [i for i in indices if not 0 <= i < len(poses)]
    if bad:
        raise ValueError(f'{name}: has {len(poses)} poses (lines 0..'
                         f'{len(poses) - 1}); frame {frame} with offsets '
                         f'{offsets} needs lines {indices}')
    return cur2prev_from_cam2global(poses[indices], name)
