"""KITTI-layout trees in temporary directories, built around the real
sample of ``../shared/data`` (copied into tmp only, never into the repo)."""
import pickle
import shutil
from pathlib import Path
from typing import Callable, Dict, Iterable

import numpy as np
import pytest
from mmengine.registry import init_default_scope

import dfm  # noqa: F401  (registers the DfM datasets and transforms)

DRIVE = '2011_09_26_drive_0064_sync'
SAMPLE = 8
CALIB_KEYS = ('P0', 'P1', 'P2', 'P3', 'R0_rect', 'Tr_velo_to_cam',
              'Tr_imu_to_velo')


@pytest.fixture(autouse=True)
def mmdet3d_scope():
    """Build transforms from mmdet3d's registry scope (as configs do)."""
    init_default_scope('mmdet3d')


def calib_text(calib: Dict[str, np.ndarray]) -> str:
    """KITTI calibration file text (floats written to round-trip)."""
    lines = []
    for key in CALIB_KEYS:
        mat = np.asarray(calib[key], np.float64)
        mat = mat[:3, :3] if key == 'R0_rect' else mat[:3, :4]
        values = ' '.join(repr(float(v)) for v in mat.ravel())
        lines.append(f'{key}: {values}')
    return '\n'.join(lines) + '\n'


def label_text(annos: Dict[str, np.ndarray]) -> str:
    """KITTI ``label_2`` text; dims go back to the file order h, w, l."""
    lines = []
    for i, name in enumerate(annos['name']):
        length, height, width = annos['dimensions'][i]
        values = [
            annos['truncated'][i], annos['alpha'][i], *annos['bbox'][i],
            height, width, length, *annos['location'][i],
            annos['rotation_y'][i]
        ]
        text = [repr(float(v)) for v in values]
        text.insert(1, str(int(annos['occluded'][i])))
        lines.append(' '.join([str(name)] + text))
    return '\n'.join(lines) + '\n'


@pytest.fixture(scope='session')
def sample_info(shared_sample_dir) -> dict:
    """The v1 info dict of the real sample (calib, annos, poses)."""
    with open(shared_sample_dir / 'kitti_000008_infos.pkl', 'rb') as f:
        return pickle.load(f)[0]


def _build_tree(sample_dir: Path, info: dict, root: Path, with_test: bool,
                prev_offsets: Iterable[int], with_raw: bool) -> Path:
    name = f'{SAMPLE:06d}'
    splits = [('training', True)]
    if with_test:
        splits.append(('testing', False))
    for split, labelled in splits:
        base = root / split
        for sub in ('image_2', 'prev_2', 'velodyne', 'calib', 'label_2'):
            (base / sub).mkdir(parents=True, exist_ok=True)
        shutil.copy(sample_dir / '000008.png',
                    base / 'image_2' / f'{name}.png')
        for k in prev_offsets:
            shutil.copy(sample_dir / '000008_03.png',
                        base / 'prev_2' / f'{name}_{k:02d}.png')
        shutil.copy(sample_dir / 'kitti_000008.bin',
                    base / 'velodyne' / f'{name}.bin')
        (base / 'calib' / f'{name}.txt').write_text(calib_text(info['calib']))
        if labelled:
            (base / 'label_2' / f'{name}.txt').write_text(
                label_text(info['annos']))
    sets = root / 'ImageSets'
    sets.mkdir(parents=True, exist_ok=True)
    (sets / 'train.txt').write_text(f'{name}\n')
    (sets / 'val.txt').write_text('')
    if with_test:
        (sets / 'test.txt').write_text(f'{name}\n')
    if with_raw:
        shutil.copytree(sample_dir / 'devkit', root / 'devkit')
        (root / 'raw' / DRIVE).mkdir(parents=True)
        shutil.copy(sample_dir / 'raw' / DRIVE / 'pose.txt',
                    root / 'raw' / DRIVE / 'pose.txt')
    return root


@pytest.fixture
def kitti_tree(shared_sample_dir, sample_info, tmp_path) -> Callable:
    """Factory: ``kitti_tree(with_test=True, prev_offsets=(3,),
    with_raw=True)`` builds a KITTI tree around sample 000008 in tmp
    (training, optionally testing with the same files, ImageSets with
    train = [8], an empty val, devkit mapping and raw pose). Only
    ``prev_2/000008_03.png`` is real; other offsets get copies of it."""

    def build(with_test: bool = True,
              prev_offsets: Iterable[int] = (3, ),
              with_raw: bool = True) -> Path:
        root = tmp_path / 'kitti'
        return _build_tree(shared_sample_dir, sample_info, root, with_test,
                           prev_offsets, with_raw)

    return build


@pytest.fixture(scope='session')
def converted_sample(shared_sample_dir, sample_info, tmp_path_factory) -> Path:
    """Default tree around the real sample, converted once per session;
    returns its root (infos as ``kitti_infos_*.pkl`` in it)."""
    from dfm.datasets.converters import create_kitti_temporal_infos

    root = tmp_path_factory.mktemp('converted') / 'kitti'
    _build_tree(shared_sample_dir, sample_info, root, True, (3, ), True)
    create_kitti_temporal_infos(root, show_progress=False)
    return root
