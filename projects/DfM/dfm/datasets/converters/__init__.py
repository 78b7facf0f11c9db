"""Converters from KITTI-layout trees to mmdet3d info files."""
from .kitti_io import (kitti_difficulty, read_calib, read_image_set,
                       read_image_size, read_label, read_poses,
                       read_raw_mapping, read_velodyne)
from .kitti_temporal_converter import (KITTI_CLASSES, RawPoses,
                                       convert_samples,
                                       create_kitti_temporal_infos,
                                       format_pose_summary, kitti_info_to_v2,
                                       pose_summary, read_kitti_sample,
                                       temporal_fields)

__all__ = [
    'KITTI_CLASSES', 'RawPoses', 'convert_samples',
    'create_kitti_temporal_infos', 'format_pose_summary', 'kitti_difficulty',
    'kitti_info_to_v2', 'pose_summary', 'read_calib', 'read_image_set',
    'read_image_size', 'read_kitti_sample', 'read_label', 'read_poses',
    'read_raw_mapping', 'read_velodyne', 'temporal_fields'
]
