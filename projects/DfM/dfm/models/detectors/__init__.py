from .dfm_detector import (DfMDetector, bev_boxes_to_cam, boxes_3d_to_2d,
                           cam_boxes_to_bev, num_parameters)

__all__ = [
    'DfMDetector', 'bev_boxes_to_cam', 'boxes_3d_to_2d', 'cam_boxes_to_bev',
    'num_parameters'
]
