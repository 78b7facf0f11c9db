"""Writers of KITTI's 3D-object and raw-drive file formats.

The formats follow the real files (see ``../shared/data/README.md``):
calibration lines ``NAME: v v ...`` (``%.12e``), 15-field labels with 2
decimals, float32 ``x y z reflectance`` Velodyne scans, ``pose.txt`` with 12
``%.6f`` values (row-major ``3x4`` cam2global) per raw frame, and the devkit
mapping ``date drive frame`` plus the 1-based comma-separated
``train_rand.txt`` permutation. Every file is written atomically (a
temporary file, then a rename: :mod:`dfm.utils.atomic_io`), so an
interrupted generation never leaves a truncated file under a final name.
"""
from pathlib import Path
from typing import Iterable, List, Sequence, Tuple

import cv2
import numpy as np

from dfm.utils.atomic_io import atomic_write, atomic_write_text
from .calib import KittiCalib
from .labels import KittiObjectLabel


def format_calib(calib: KittiCalib) -> str:
    """The calibration in the text format of KITTI's ``calib/XXXXXX.txt``."""
    rows = [('P0', calib.P0), ('P1', calib.P1), ('P2', calib.P2),
            ('P3', calib.P3), ('R0_rect', calib.R0_rect),
            ('Tr_velo_to_cam', calib.Tr_velo_to_cam),
            ('Tr_imu_to_velo', calib.Tr_imu_to_velo)]
    return ''.join(f'{name}: ' + ' '.join(f'{v:.12e}'
                                          for v in np.ravel(mat)) + '\n'
                   for name, mat in rows)


def write_calib(path: Path, calib: KittiCalib) -> None:
    atomic_write_text(path, format_calib(calib))


def write_labels(path: Path, labels: Iterable[KittiObjectLabel]) -> None:
    """A ``label_2`` file (empty when there is no label)."""
    atomic_write_text(path,
                      ''.join(label.to_line() + '\n' for label in labels))


def write_velodyne(path: Path, points: np.ndarray) -> None:
    """A ``velodyne/XXXXXX.bin`` scan from ``(N, 4)`` float32 points."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 4:
        raise ValueError(f'{path}: expected (N, 4) points, got '
                         f'{points.shape}')
    with atomic_write(path) as tmp:
        points.astype(np.float32).tofile(str(tmp))


def write_image(path: Path, image_rgb: np.ndarray) -> None:
    """An 8-bit RGB PNG."""
    with atomic_write(path) as tmp:
        if not cv2.imwrite(
                str(tmp), np.ascontiguousarray(image_rgb[..., ::-1])):
            raise OSError(f'{path}: could not write the image')


def format_poses(cam2global: np.ndarray) -> str:
    """``pose.txt`` text: one row-major ``3x4`` pose per line."""
    poses = np.asarray(cam2global, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f'cam2global: expected (F, 4, 4), got {poses.shape}')
    return ''.join(' '.join(f'{v:.6f}' for v in pose[:3].ravel()) + '\n'
                   for pose in poses)


def write_poses(path: Path, cam2global: np.ndarray) -> None:
    atomic_write_text(path, format_poses(cam2global))


def write_image_sets(root: Path, splits: Sequence[Tuple[str,
                                                        List[int]]]) -> None:
    """``ImageSets/<name>.txt`` files of 6-digit sample indices."""
    image_sets = Path(root) / 'ImageSets'
    image_sets.mkdir(parents=True, exist_ok=True)
    for name, indices in splits:
        atomic_write_text(image_sets / f'{name}.txt',
                          ''.join(f'{i:06d}\n' for i in indices))


def write_mapping(root: Path, lines: Sequence[Tuple[str, str, int]],
                  rand: Sequence[int]) -> None:
    """``devkit/mapping/train_mapping.txt`` (``date drive frame`` lines) and
    ``train_rand.txt`` (sample ``i`` maps to line ``rand[i]``, 1-based)."""
    if sorted(rand) != list(range(1, len(lines) + 1)):
        raise ValueError('rand: expected a 1-based permutation of the '
                         f'{len(lines)} mapping lines')
    mapping = Path(root) / 'devkit' / 'mapping'
    mapping.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        mapping / 'train_mapping.txt',
        ''.join(f'{date} {drive} {frame:010d}\n'
                for date, drive, frame in lines))
    atomic_write_text(mapping / 'train_rand.txt',
                      ','.join(str(int(r)) for r in rand) + '\n')
