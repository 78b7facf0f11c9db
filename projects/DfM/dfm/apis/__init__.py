"""Inference on raw frames: ``DfMInferencer``, its input readers and its
output formats."""
from .inferencer import (DfMInferencer, DfMInferencerLoader,
                         load_fitting_checkpoint, pipeline_geometry)
from .inputs import (as_cam2img, as_cur2prev, cur2prev_from_cam2global,
                     read_cam2img, read_pose_file, select_cur2prev)
from .outputs import (BOX_3D_FIELDS, image_boxes, kitti_alpha,
                      kitti_result_lines, prediction_to_dict)

__all__ = [
    'BOX_3D_FIELDS', 'DfMInferencer', 'DfMInferencerLoader', 'as_cam2img',
    'as_cur2prev', 'cur2prev_from_cam2global', 'image_boxes', 'kitti_alpha',
    'kitti_result_lines', 'load_fitting_checkpoint', 'prediction_to_dict',
    'read_cam2img', 'read_pose_file', 'select_cur2prev', 'pipeline_geometry'
]
