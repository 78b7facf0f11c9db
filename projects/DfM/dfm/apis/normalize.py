"""Validation and normalization of ``DfMInferencer`` inputs (their fields:
the ``dfm.apis.inferencer`` module docstring)."""
import logging
from pathlib import Path
from typing import List, Optional, Sequence, Union

import numpy as np
from mmdet3d.structures import CameraInstance3DBoxes
from mmengine.logging import print_log

from .inputs import as_cam2img, as_cur2prev

#: The fields of an input dict.
INPUT_FIELDS = ('img', 'prev_imgs', 'cam2img', 'cur2prev', 'frame_offsets',
                'name', 'gt_bboxes_3d', 'lidar_points', 'lidar2cam')


def normalize_inputs(inputs: Union[dict, Sequence[dict]], first_index: int,
                     pose_required: bool) -> List[dict]:
    """:func:`normalize_input` of one input dict or of each of a list.

    Args:
        inputs (dict | Sequence[dict]): The user's input(s).
        first_index (int): Running index of the first one.
        pose_required (bool): Whether the model reads ``cur2prev``.

    Returns:
        list[dict]: The normalized inputs.

    Raises:
        ValueError: ``inputs`` is not a dict or a list of dicts, or an input
            is malformed (:func:`normalize_input`).
    """
    if isinstance(inputs, dict):
        inputs = [inputs]
    if not isinstance(inputs, (list, tuple)) or not all(
            isinstance(x, dict) for x in inputs):
        raise ValueError('DfMInferencer: inputs must be a dict or a list '
                         'of dicts (img, prev_imgs, cam2img, cur2prev, '
                         '...)')
    return [
        normalize_input(item, first_index + i, pose_required)
        for i, item in enumerate(inputs)
    ]


def normalize_input(item: dict, index: int, pose_required: bool) -> dict:
    """Validate and normalize one input (fields: ``dfm.apis.inferencer``).

    Args:
        item (dict): The user's input.
        index (int): Its running index (messages, default name).
        pose_required (bool): Whether the model reads ``cur2prev``.

    Returns:
        dict: ``img``, ``prev_imgs`` (N >= 1; the static-camera fallback
        fills in the current image), ``cam2img`` (N + 1 ``(4, 4)``),
        ``cur2prev`` ``(N, 4, 4)``, ``pose_valid`` ``(N,)``,
        ``static_camera``, ``frame_offsets``, ``sample_name``,
        ``gt_bboxes_3d`` (or None) and ``lidar_points_cam`` ``(P, 3)`` (or
        None).

    Raises:
        ValueError: a field is missing or malformed: bad calibration, bad or
            missing pose, or inconsistent frame counts.
    """
    unknown = set(item) - set(INPUT_FIELDS)
    if unknown:
        raise ValueError(f'input {index}: unknown field(s) '
                         f'{sorted(unknown)}; expected {sorted(INPUT_FIELDS)}')
    for key in ('img', 'cam2img'):
        if item.get(key) is None:
            raise ValueError(f'input {index}: {key!r} is required')
    img = item['img']
    prev_imgs = item.get('prev_imgs')
    if prev_imgs is None:
        prev_imgs = []
    elif isinstance(prev_imgs, (str, Path, np.ndarray)):
        prev_imgs = [prev_imgs]
    prev_imgs = list(prev_imgs)
    static = len(prev_imgs) == 0
    cur2prev = item.get('cur2prev')
    if static:
        if cur2prev is not None:
            raise ValueError(f'input {index}: cur2prev given without a '
                             'preceding image')
        print_log(
            f'input {index}: no preceding image, the current image '
            'stands in with the identity motion (static camera)',
            logger='current',
            level=logging.WARNING)
        prev_imgs = [img]
        cur2prev = np.eye(4)[None]
        pose_valid = np.ones(1, dtype=bool)
        offsets = [0]
    else:
        num_prev = len(prev_imgs)
        offsets = list(item.get('frame_offsets') or range(1, num_prev + 1))
        if len(offsets) != num_prev:
            raise ValueError(f'input {index}: {len(offsets)} '
                             f'frame_offsets for {num_prev} preceding '
                             'image(s)')
        if cur2prev is None:
            if pose_required:
                raise ValueError(
                    f'input {index}: cur2prev (the ego-motion from the '
                    'current to each preceding camera) is required: the '
                    'model of this config warps the preceding frames '
                    'with it; give the pose, or use a pose-free config')
            cur2prev = np.tile(np.eye(4), (num_prev, 1, 1))
            pose_valid = np.zeros(num_prev, dtype=bool)
        else:
            cur2prev = as_cur2prev(cur2prev, num_prev,
                                   f'input {index}: cur2prev')
            pose_valid = np.ones(num_prev, dtype=bool)
    cam2img = _cam2img_list(item['cam2img'], len(prev_imgs) + 1, index)
    name = item.get('name')
    if name is None:
        name = (
            Path(img).stem if isinstance(img, (str, Path)) else f'{index:06d}')
    gt = item.get('gt_bboxes_3d')
    if gt is not None and not isinstance(gt, CameraInstance3DBoxes):
        array = np.asarray(gt, dtype=np.float32)
        if array.ndim != 2 or array.shape[1] != 7:
            raise ValueError(f'input {index}: gt_bboxes_3d must be '
                             'CameraInstance3DBoxes or (M, 7), got shape'
                             f' {array.shape}')
        gt = CameraInstance3DBoxes(array)
    return dict(
        lidar_points_cam=_lidar_points_cam(item, index),
        img=img,
        prev_imgs=prev_imgs,
        cam2img=cam2img,
        cur2prev=cur2prev,
        pose_valid=pose_valid,
        static_camera=static,
        frame_offsets=offsets,
        sample_name=str(name),
        gt_bboxes_3d=gt)


def _lidar_points_cam(item: dict, index: int) -> Optional[np.ndarray]:
    """``(P, 3)`` camera-frame LiDAR points of an input, or None."""
    points, lidar2cam = item.get('lidar_points'), item.get('lidar2cam')
    if points is None and lidar2cam is None:
        return None
    if points is None or lidar2cam is None:
        raise ValueError(f'input {index}: lidar_points and lidar2cam go '
                         'together (the points are drawn in the camera '
                         'frame)')
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f'input {index}: lidar_points: expected (P, 3+),'
                         f' got shape {points.shape}')
    lidar2cam = np.asarray(lidar2cam, dtype=np.float64)
    if lidar2cam.shape != (4, 4) or not np.isfinite(lidar2cam).all():
        raise ValueError(f'input {index}: lidar2cam: expected a finite '
                         f'(4, 4) matrix, got shape {lidar2cam.shape}')
    xyz = points[np.isfinite(points[:, :3]).all(axis=1), :3]
    return xyz @ lidar2cam[:3, :3].T + lidar2cam[:3, 3]


def _cam2img_list(value, num_frames: int, index: int) -> List[np.ndarray]:
    """N + 1 ``(4, 4)`` intrinsics from one matrix or one per frame."""
    array = np.asarray(
        value, dtype=np.float64) if not isinstance(
            value, np.ndarray) else value.astype(np.float64)
    name = f'input {index}: cam2img'
    if array.ndim == 2:
        return [as_cam2img(array, name)] * num_frames
    if array.ndim != 3 or len(array) != num_frames:
        raise ValueError(f'{name}: expected one camera matrix or '
                         f'{num_frames} (one per frame), got shape '
                         f'{array.shape}')
    return [as_cam2img(m, f'{name}[{i}]') for i, m in enumerate(array)]
