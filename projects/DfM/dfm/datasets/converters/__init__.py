"""Converters from KITTI-layout trees to mmdet3d info files: the readers
(``kitti_io``), one sample's info (``kitti_infos``), its poses and
preceding frames (``kitti_poses``) and the conversion of the splits
(``kitti_temporal_converter``)."""
from .kitti_infos import KITTI_CLASSES, kitti_info_to_v2, read_kitti_sample
from .kitti_io import (kitti_difficulty, read_calib, read_image_set,
                       read_image_size, read_label, read_poses,
                       read_raw_mapping, read_velodyne)
from .kitti_poses import (RawPoses, format_pose_summary, pose_summary,
                          temporal_fields)
from .kitti_temporal_converter import (convert_samples,
                                       create_kitti_temporal_infos)

__all__ = [
    'KITTI_CLASSES', 'RawPoses', 'convert_samples',
    'create_kitti_temporal_infos', 'format_pose_summary', 'kitti_difficulty',
    'kitti_info_to_v2', 'pose_summary', 'read_calib', 'read_image_set',
    'read_image_size', 'read_kitti_sample', 'read_label', 'read_poses',
    'read_raw_mapping', 'read_velodyne', 'temporal_fields'
]
