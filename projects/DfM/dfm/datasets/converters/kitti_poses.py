"""Motion of KITTI samples: the raw drives' pose files, the temporal
fields of one sample (its pose, its preceding ``prev_2`` frames with
theirs, and notes on what is missing; see
``projects/DfM/docs/conventions.md``) and the per-split pose summary the
conversion logs.
"""
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from .kitti_io import PathLike, kitti_split_dir, read_image_size, read_poses

MAX_PREV_FRAMES = 3


class RawPoses:
    """Lazily loaded, cached ``raw/<drive>/pose.txt`` of a KITTI tree.

    Args:
        root: dataset root containing ``raw/``.
    """

    def __init__(self, root: PathLike) -> None:
        self.root = Path(root)
        self._cache: Dict[str, Optional[np.ndarray]] = {}

    def path(self, drive: str) -> Path:
        """``raw/<drive>/pose.txt`` under the root (it may not exist)."""
        return self.root / 'raw' / drive / 'pose.txt'

    def get(self, drive: str) -> Optional[np.ndarray]:
        """``(F, 4, 4)`` float64 poses of ``drive``, None if it has no
        ``pose.txt``; a malformed file raises ``ValueError``."""
        if drive not in self._cache:
            path = self.path(drive)
            self._cache[drive] = read_poses(path) if path.is_file() else None
        return self._cache[drive]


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
    split_dir = kitti_split_dir(training)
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
