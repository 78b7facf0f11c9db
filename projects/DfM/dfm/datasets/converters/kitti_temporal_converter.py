"""KITTI (with ``prev_2`` and raw poses) -> mmdet3d v2 info files.

Writes ``{extra_tag}_infos_{train,val,trainval,test}.pkl`` in mmdet3d
1.4's v2 info format (``metainfo`` + ``data_list``; the per-sample fields
and their values are exactly those of mmdet3d's ``create_data.py kitti``
followed by ``update_infos_to_v2``), plus the temporal fields of
``projects/DfM/docs/conventions.md``:

- ``cam2global``: ``(4, 4)`` float64 pose of the current frame, or None,
- ``prev_frames``: the existing ``prev_2/XXXXXX_0k.png`` files, ordered by
  ``frame_offset`` k, each with ``img_path`` (file name, relative to the
  ``prev_img`` data prefix) and ``cam2global`` (or None),
- ``temporal``: ``drive``, ``frame`` (raw drive name and 0-based frame, or
  None) and ``notes``: one line for each thing that is missing and why.

Poses come from ``raw/<drive>/pose.txt`` via the devkit mapping
(``train_mapping.txt`` + ``train_rand.txt``): training sample ``i`` ->
line ``rand[i]`` -> (drive, frame) -> pose line ``frame`` for the current
image and ``frame - k`` for ``_0k``. What cannot be found (no mapping, no
pose file, a drive with fewer than k earlier frames, a missing ``prev_2``
file, the test split which has no mapping) is kept as far as it exists
and noted; what is malformed raises a ``ValueError`` naming the file.
Unlike mmdet3d 1.4's converter, an empty or absent test split converts
(to an empty ``data_list``).

One sample's info is built in ``kitti_infos``, its temporal fields and the
pose summary in ``kitti_poses``; this module converts the splits and
writes the files.
"""
import logging
from contextlib import ExitStack
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Set, Tuple

import mmengine
from mmengine.logging import print_log
from tqdm import tqdm

from dfm.utils.atomic_io import atomic_write
from .kitti_infos import KITTI_CLASSES, kitti_info_to_v2, read_kitti_sample
from .kitti_io import PathLike, read_image_set, read_raw_mapping
from .kitti_poses import (MAX_PREV_FRAMES, RawPoses, format_pose_summary,
                          pose_summary, temporal_fields)

SPLITS = ('train', 'val', 'trainval', 'test')


def convert_samples(root: PathLike,
                    sample_ids: Sequence[int],
                    training: bool,
                    raw_mapping: Optional[List[Tuple[str, int]]],
                    raw_poses: RawPoses,
                    num_prev_frames: int = MAX_PREV_FRAMES,
                    desc: str = 'kitti',
                    show_progress: bool = True) -> Tuple[List[dict], Set[str]]:
    """Convert samples to v2 infos with temporal fields.

    Returns:
        The ``data_list`` and the label names outside ``KITTI_CLASSES``.
    """
    data_list, ignored = [], set()
    for idx in tqdm(sample_ids, desc=desc, disable=not show_progress):
        info_v1 = read_kitti_sample(root, idx, training)
        info, names = kitti_info_to_v2(info_v1)
        info.update(
            temporal_fields(root, idx, training,
                            info_v1['image']['image_shape'], raw_mapping,
                            raw_poses, num_prev_frames))
        data_list.append(info)
        ignored |= names
    return data_list, ignored


def _metainfo(ignored: Set[str]) -> dict:
    categories = {name: i for i, name in enumerate(KITTI_CLASSES)}
    categories.update({name: -1 for name in sorted(ignored)})
    return dict(categories=categories, dataset='kitti', info_version='1.1')


def create_kitti_temporal_infos(root_path: PathLike,
                                out_dir: Optional[PathLike] = None,
                                extra_tag: str = 'kitti',
                                num_prev_frames: int = MAX_PREV_FRAMES,
                                show_progress: bool = True,
                                strict: bool = False) -> Dict[str, Path]:
    """Write ``{extra_tag}_infos_{train,val,trainval,test}.pkl``.

    Logs a pose summary per split (see :func:`pose_summary`). Each file is
    written to a temporary file first and all are renamed into place only
    once every split has been dumped, so an interrupted run never leaves a
    truncated info file (nor a mix of new and partial ones) under the final
    names.

    Args:
        root_path: KITTI root with ``ImageSets/{train,val}.txt`` (required)
            and ``test.txt`` (optional: absent means an empty test split),
            ``training/``, ``testing/``, ``devkit/mapping/`` and ``raw/``
            (both optional: without them there are no poses, noted).
        out_dir: where to write (default: ``root_path``).
        extra_tag: file name prefix.
        num_prev_frames: preceding frames to look for (``_01`` ..).
        show_progress: show a tqdm progress bar.
        strict: fail, writing nothing, when a train or val sample has no
            pose or maps to a drive without ``pose.txt`` (the test split,
            which KITTI's devkit does not map to raw drives, is exempt).

    Returns:
        The written file of each split.

    Raises:
        FileNotFoundError: a required file is missing.
        ValueError: ``root_path`` or ``out_dir`` is not a directory, an
            input file is malformed, or ``strict`` and poses are missing.
    """
    if not 1 <= num_prev_frames <= 99:
        raise ValueError('num_prev_frames must be in 1..99 (prev_2 files '
                         f'are named XXXXXX_kk.png), got {num_prev_frames}')
    root = Path(root_path)
    out = Path(out_dir) if out_dir is not None else root
    for path, expected in ((root,
                            'the KITTI root holding ImageSets/ and training/'),
                           (out, 'the directory to write the info files in')):
        if path.exists() and not path.is_dir():
            raise ValueError(f'{path} is a file; expected a directory '
                             f'({expected})')
    ids = {
        split: read_image_set(root / 'ImageSets' / f'{split}.txt')
        for split in ('train', 'val')
    }
    test_file = root / 'ImageSets' / 'test.txt'
    if test_file.is_file():
        ids['test'] = read_image_set(test_file)
    else:
        print_log(f'{test_file} not found: writing an empty test split',
                  'current')
        ids['test'] = []

    mapping_dir = root / 'devkit' / 'mapping'
    mapping_files = (mapping_dir / 'train_mapping.txt',
                     mapping_dir / 'train_rand.txt')
    raw_mapping = None
    if all(f.is_file() for f in mapping_files):
        raw_mapping = read_raw_mapping(*mapping_files)
    else:
        print_log(f'no raw mapping in {mapping_dir}: infos get no poses',
                  'current')
    raw_poses = RawPoses(root)

    results = {}
    missing = []
    for split in ('train', 'val', 'test'):
        results[split] = convert_samples(
            root,
            ids[split],
            split != 'test',
            raw_mapping,
            raw_poses,
            num_prev_frames,
            desc=f'{extra_tag} {split}',
            show_progress=show_progress)
        summary = pose_summary(results[split][0], raw_poses)
        line = format_pose_summary(split, summary)
        level = logging.INFO
        if split != 'test' and (summary['samples_without_pose']
                                or summary['drives_without_pose_file']):
            level = logging.WARNING
            missing.append(line)
        print_log('poses: ' + line, 'current', level=level)
    if strict and missing:
        raise ValueError('strict: poses are missing (nothing written): ' +
                         '; '.join(missing))
    results['trainval'] = (results['train'][0] + results['val'][0],
                           results['train'][1] | results['val'][1])

    out.mkdir(parents=True, exist_ok=True)
    written = {
        split: out / f'{extra_tag}_infos_{split}.pkl'
        for split in SPLITS
    }
    with ExitStack() as stack:
        temps = {}
        for split in SPLITS:
            data_list, ignored = results[split]
            temps[split] = stack.enter_context(atomic_write(written[split]))
            mmengine.dump(
                dict(metainfo=_metainfo(ignored), data_list=data_list),
                temps[split])
    for split in SPLITS:
        print_log(
            f'{split}: {len(results[split][0])} samples -> {written[split]}',
            'current')
    return written
