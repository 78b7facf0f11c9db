"""One KITTI sample -> its mmdet3d info: the v1 layout of mmdet3d's
``create_data.py kitti`` (image, point cloud, calibration, labels with
difficulty and LiDAR point counts) and its v2 conversion
(``update_infos_to_v2``), field for field.
"""
import copy
from pathlib import Path
from typing import Dict, List, Set, Tuple

import numpy as np
from mmdet3d.datasets import KittiDataset
from mmdet3d.datasets.convert_utils import get_kitti_style_2d_boxes
from mmdet3d.structures import points_cam2img
from mmdet3d.structures.ops import box_np_ops

from .kitti_io import (PathLike, kitti_difficulty, kitti_split_dir, read_calib,
                       read_image_size, read_label, read_velodyne)

KITTI_CLASSES: Tuple[str, ...] = tuple(KittiDataset.METAINFO['classes'])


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
    split_dir = Path(kitti_split_dir(training))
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
