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
"""
import copy
import logging
from contextlib import ExitStack
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Set, Tuple, Union

import mmengine
import numpy as np
from mmdet3d.datasets import KittiDataset
from mmdet3d.datasets.convert_utils import get_kitti_style_2d_boxes
from mmdet3d.structures import points_cam2img
from mmdet3d.structures.ops import box_np_ops
from mmengine.logging import print_log
from tqdm import tqdm

from dfm.utils.atomic_io import atomic_write
from .kitti_io import (kitti_difficulty, read_calib, read_image_set,
                       read_image_size, read_label, read_poses,
                       read_raw_mapping, read_velodyne)

PathLike = Union[str, Path]

KITTI_CLASSES: Tuple[str, ...] = tuple(KittiDataset.METAINFO['classes'])
MAX_PREV_FRAMES = 3
SPLITS = ('train', 'val', 'trainval', 'test')


class RawPoses:
    """Lazily loaded, cached ``raw/<drive>/pose.txt`` of a KITTI tree.

    Args:
        root: dataset root containing ``raw/``.
    """

    def __init__(self, root: PathLike) -> None:
        self.root = Path(root)
        self._cache: Dict[str, Optional[np.ndarray]] = {}

    def path(self, drive: str) -> Path:
        return self.root / 'raw' / drive / 'pose.txt'

    def get(self, drive: str) -> Optional[np.ndarray]:
        """``(F, 4, 4)`` float64 poses of ``drive``, None if it has no
        ``pose.txt``; a malformed file raises ``ValueError``."""
        if drive not in self._cache:
            path = self.path(drive)
            self._cache[drive] = read_poses(path) if path.is_file() else None
        return self._cache[drive]


def read_kitti_sample(root: PathLike, idx: int,
                      training: bool) -> Dict[str, dict]:
    """Read one sample into mmdet3d's v1 KITTI info layout.

    This is what mmdet3d's ``get_kitti_image_info`` (with velodyne and
    calib) and ``_calculate_num_points_in_gt`` produce, with validated
    readers.

    Args:
        root: dataset root (containing ``training/`` and ``testing/``).
        idx: sample index.
        training: read from ``training/`` (with labels) or ``testing/``.

    Returns:
        ``image`` (image_idx, image_path, image_shape), ``point_cloud``
        (num_features, velodyne_path), ``calib`` (4x4 arrays) and, for
        training, ``annos`` with ``difficulty`` and ``num_points_in_gt``.
    """
    root = Path(root)
    split_dir = Path('training' if training else 'testing')
    name = f'{idx:06d}'
    image_path = split_dir / 'image_2' / f'{name}.png'
    velodyne_path = split_dir / 'velodyne' / f'{name}.bin'
    info = dict(
        image=dict(
            image_idx=idx,
            image_path=str(image_path),
            image_shape=np.array(
                read_image_size(root / image_path), dtype=np.int32)),
        point_cloud=dict(num_features=4, velodyne_path=str(velodyne_path)),
        calib=read_calib(root / split_dir / 'calib' / f'{name}.txt'))
    points = read_velodyne(root / velodyne_path)
    if training:
        annos = read_label(root / split_dir / 'label_2' / f'{name}.txt')
        annos['difficulty'] = kitti_difficulty(annos)
        annos['num_points_in_gt'] = _num_points_in_gt(
            points, annos, info['calib'], info['image']['image_shape'])
        info['annos'] = annos
    return info


def _num_points_in_gt(points: np.ndarray, annos: Dict[str, np.ndarray],
                      calib: Dict[str, np.ndarray],
                      image_shape: np.ndarray) -> np.ndarray:
    """LiDAR points (inside the camera frustum) in each cared box, -1 for
    ``DontCare``, as mmdet3d's ``_calculate_num_points_in_gt``."""
    rect, velo2cam = calib['R0_rect'], calib['Tr_velo_to_cam']
    cared = annos['name'] != 'DontCare'
    counts = np.full(len(cared), -1, np.int32)
    if not cared.any():
        return counts
    points = box_np_ops.remove_outside_points(points, rect, velo2cam,
                                              calib['P2'], image_shape)
    boxes_cam = np.concatenate([
        annos['location'][cared], annos['dimensions'][cared],
        annos['rotation_y'][cared, None]
    ], 1)
    boxes_lidar = box_np_ops.box_camera_to_lidar(boxes_cam, rect, velo2cam)
    inside = box_np_ops.points_in_rbbox(points[:, :3], boxes_lidar)
    counts[cared] = inside.sum(0)
    return counts


def kitti_info_to_v2(info: Dict[str, dict]) -> Tuple[dict, Set[str]]:
    """Convert a v1 sample (``read_kitti_sample``) to mmdet3d's v2 layout.

    Field for field what mmdet3d 1.4's ``update_kitti_infos`` writes: the
    ``images`` (``CAM0``..``CAM3`` with ``cam2img``, ``lidar2img``;
    ``CAM2`` also with ``img_path``, ``height``, ``width``, ``lidar2cam``;
    ``R0_rect``), ``lidar_points`` and, with labels, ``instances`` (all
    label lines, ``DontCare`` with ``bbox_label`` -1; ``bbox_3d`` is the
    bottom centre, dims l, h, w and yaw in the camera frame) and
    ``cam_instances['CAM2']``.

    Returns:
        The v2 sample and the label names outside ``KITTI_CLASSES``.
    """
    calib = info['calib']
    rect = calib['R0_rect'].astype(np.float32)
    velo2cam = calib['Tr_velo_to_cam'].astype(np.float32)
    lidar2cam = rect @ velo2cam
    images = {
        f'CAM{i}':
        dict(
            cam2img=calib[f'P{i}'].tolist(),
            lidar2img=(calib[f'P{i}'] @ lidar2cam).tolist())
        for i in range(4)
    }
    height, width = info['image']['image_shape']
    images['CAM2'].update(
        img_path=Path(info['image']['image_path']).name,
        height=int(height),
        width=int(width),
        lidar2cam=lidar2cam.tolist())
    images['R0_rect'] = rect.tolist()
    v2 = dict(
        sample_idx=info['image']['image_idx'],
        images=images,
        lidar_points=dict(
            num_pts_feats=info['point_cloud']['num_features'],
            lidar_path=Path(info['point_cloud']['velodyne_path']).name,
            Tr_velo_to_cam=velo2cam.tolist(),
            Tr_imu_to_velo=calib['Tr_imu_to_velo'].astype(
                np.float32).tolist()),
        instances=[])
    ignored: Set[str] = set()
    annos = info.get('annos')
    if annos is None:
        return v2, ignored
    v2['instances'] = _instances_v2(annos, calib['P2'])
    ignored = {str(n) for n in annos['name'] if n not in KITTI_CLASSES}
    v2['cam_instances'] = dict(
        CAM2=get_kitti_style_2d_boxes(
            info, occluded=[0, 1, 2, 3], annos=copy.deepcopy(annos)))
    return v2, ignored


def _instances_v2(annos: Dict[str, np.ndarray],
                  cam2img: np.ndarray) -> List[dict]:
    """``instances`` of a v2 sample (see ``kitti_info_to_v2``)."""
    loc, dims = annos['location'], annos['dimensions']
    gravity_center = loc + dims * (
        np.array([0.5, 0.5, 0.5]) - np.array([0.5, 1.0, 0.5]))
    bbox_3d = np.concatenate([loc, dims, annos['rotation_y'][:, None]], 1)
    instances = []
    for i, name in enumerate(annos['name']):
        label = KITTI_CLASSES.index(name) if name in KITTI_CLASSES else -1
        # one box at a time, as mmdet3d does (bit-identical float32 maths)
        center_2d = points_cam2img(
            gravity_center[i].reshape(1, 3), cam2img, with_depth=True)[0]
        instances.append(
            dict(
                bbox=annos['bbox'][i].tolist(),
                bbox_label=label,
                bbox_3d=bbox_3d[i].tolist(),
                bbox_label_3d=label,
                depth=float(center_2d[2]),
                center_2d=center_2d[:2].tolist(),
                num_lidar_pts=int(annos['num_points_in_gt'][i]),
                difficulty=int(annos['difficulty'][i]),
                truncated=float(annos['truncated'][i]),
                occluded=int(annos['occluded'][i]),
                alpha=float(annos['alpha'][i]),
                score=float(annos['score'][i]),
                index=int(annos['index'][i]),
                group_id=int(annos['group_ids'][i])))
    return instances


def temporal_fields(root: PathLike,
                    idx: int,
                    training: bool,
                    image_shape: Sequence[int],
                    raw_mapping: Optional[List[Tuple[str, int]]],
                    raw_poses: RawPoses,
                    num_prev_frames: int = MAX_PREV_FRAMES) -> dict:
    """The temporal fields of one sample (see the module docstring).

    Args:
        root: dataset root.
        idx: sample index.
        training: ``training/`` (mapped to raw drives) or ``testing/``.
        image_shape: ``(H, W)`` of the current image; every preceding
            image must have it.
        raw_mapping: ``read_raw_mapping`` output, None when the tree has no
            devkit mapping.
        raw_poses: pose files of the tree.
        num_prev_frames: look for ``_01`` up to ``_{num_prev_frames:02d}``.

    Returns:
        ``cam2global``, ``prev_frames`` and ``temporal``.

    Raises:
        ValueError: a preceding image has another size than the current
            one, or ``pose.txt`` has no line for the sample's frame.
    """
    root = Path(root)
    split_dir = 'training' if training else 'testing'
    notes: List[str] = []
    drive, frame, poses = None, None, None
    if not training:
        notes.append('test split: no raw mapping (the devkit maps training '
                     'samples only), so no poses')
    elif raw_mapping is None:
        notes.append('no devkit/mapping/train_mapping.txt + train_rand.txt, '
                     'so no poses')
    elif idx >= len(raw_mapping):
        notes.append(f'sample {idx} is not in devkit/mapping/train_rand.txt '
                     f'({len(raw_mapping)} entries), so no poses')
    else:
        drive, frame = raw_mapping[idx]
        poses = raw_poses.get(drive)
        if poses is None:
            notes.append(f'raw/{drive}/pose.txt not found, so no poses')
        elif frame >= len(poses):
            raise ValueError(
                f'{raw_poses.path(drive)}: {len(poses)} poses, but sample '
                f'{idx:06d} maps to frame {frame} of {drive} (wrong number '
                'of lines, or a pose file of another drive)')
    cam2global = None if poses is None else poses[frame].copy()

    image_shape = tuple(int(s) for s in image_shape)
    prev_frames = []
    for k in range(1, num_prev_frames + 1):
        rel_path = Path(split_dir) / 'prev_2' / f'{idx:06d}_{k:02d}.png'
        too_early = frame is not None and frame - k < 0
        reason = (f' ({drive} has only {frame} frame(s) before frame '
                  f'{frame})' if too_early else '')
        if not (root / rel_path).is_file():
            notes.append(f'prev frame _{k:02d}: {rel_path} not found{reason}')
            continue
        shape = read_image_size(root / rel_path)
        if shape != image_shape:
            raise ValueError(f'{root / rel_path}: image size {shape} (H, W) '
                             f'differs from the current image {image_shape}')
        prev_pose = None
        if too_early:
            notes.append(f'prev frame _{k:02d}: no pose{reason}')
        elif poses is not None:
            prev_pose = poses[frame - k].copy()
        prev_frames.append(
            dict(frame_offset=k, img_path=rel_path.name, cam2global=prev_pose))
    return dict(
        cam2global=cam2global,
        prev_frames=prev_frames,
        temporal=dict(drive=drive, frame=frame, notes=notes))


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


def pose_summary(data_list: Sequence[dict],
                 raw_poses: RawPoses) -> Dict[str, Union[int, List[str]]]:
    """What a split's infos know about motion.

    Args:
        data_list: infos of ``convert_samples``.
        raw_poses: the pose files the conversion read.

    Returns:
        ``samples``; ``prev_frames`` (preceding images found);
        ``prev_frames_with_pose`` (those whose ``cur2prev`` is known: both
        poses present); ``samples_without_pose`` (no current pose: every
        preceding frame of such a sample falls back to the static camera
        in ``MultiFrameKittiDataset`` with ``require_pose=True``) and
        ``drives_without_pose_file`` (sorted drive names the samples map
        to whose ``raw/<drive>/pose.txt`` does not exist).
    """
    drives = {i['temporal']['drive'] for i in data_list} - {None}
    return dict(
        samples=len(data_list),
        prev_frames=sum(len(i['prev_frames']) for i in data_list),
        prev_frames_with_pose=sum(
            i['cam2global'] is not None and p['cam2global'] is not None
            for i in data_list for p in i['prev_frames']),
        samples_without_pose=sum(i['cam2global'] is None for i in data_list),
        drives_without_pose_file=sorted(
            d for d in drives if raw_poses.get(d) is None))


def format_pose_summary(split: str, summary: dict) -> str:
    """One line of ``pose_summary`` for the log."""
    drives = summary['drives_without_pose_file']
    listed = ', '.join(drives[:5]) + (', ...' if len(drives) > 5 else '')
    return (f'{split}: {summary["samples"]} samples, '
            f'{summary["prev_frames"]} preceding frames found '
            f'({summary["prev_frames_with_pose"]} with poses), '
            f'{summary["samples_without_pose"]} samples without any pose, '
            f'{len(drives)} drives without pose.txt'
            f'{f" ({listed})" if drives else ""}')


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
        level = logging.INFO
        if split != 'test' and (summary['samples_without_pose']
                                or summary['drives_without_pose_file']):
            level = logging.WARNING
            missing.append(format_pose_summary(split, summary))
        print_log(
            'poses: ' + format_pose_summary(split, summary),
            'current',
            level=level)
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
