from .box_frames import (BEV2CAM, MIN_CORNER_DEPTH, bev_boxes_to_cam,
                         boxes_3d_to_2d, cam_boxes_to_bev)
from .depth_bins import DepthBins, depth_bin_centers
from .depth_map import lidar_depth_map, points_to_depth_map
from .direct_alignment import refine_cur2prev_photometric
from .epipolar_pose import epipolar_inliers, estimate_cur2prev_epipolar
from .geometric_pose import estimate_cur2prev_geometric
from .image_transform import (MIRROR_X, crop_matrix, flip_matrix,
                              lift_pixel_matrix, resize_matrix)
from .plane_sweep import (INVALID_SCORE, gray_feature_map, ncc_plane_sweep,
                          patch_std)
from .pose_estimation import PoseEstimationError, estimate_cur2prev_pnp
from .projection import (grid_to_pixels, pixel_transform, pixels_to_grid,
                         project_points, unproject_pixels)
from .reprojection import (INVALID_GRID_VALUE, sweep_grid, sweep_grid_planar,
                           warp_grid)
from .rigid import relative_pose, rigid_inverse
from .rotated_boxes import (check_box_pair, rotated_box_corners,
                            rotated_intersection_2d, rotated_iou_2d,
                            rotated_iou_3d)
from .rotation import (axis_angle_to_matrix, euler_to_matrix, matrix_to_euler,
                       matrix_to_quaternion, normalize_quaternion, pose_matrix,
                       quaternion_multiply, quaternion_to_matrix,
                       rotation_angle_deg)
from .validation import check_cam2img, check_rigid

__all__ = [
    'BEV2CAM', 'DepthBins', 'INVALID_GRID_VALUE', 'INVALID_SCORE',
    'MIN_CORNER_DEPTH', 'MIRROR_X', 'PoseEstimationError',
    'axis_angle_to_matrix', 'bev_boxes_to_cam', 'boxes_3d_to_2d',
    'cam_boxes_to_bev', 'check_box_pair', 'check_cam2img', 'check_rigid',
    'crop_matrix', 'depth_bin_centers', 'epipolar_inliers',
    'estimate_cur2prev_epipolar', 'estimate_cur2prev_geometric',
    'estimate_cur2prev_pnp', 'euler_to_matrix', 'flip_matrix',
    'gray_feature_map', 'grid_to_pixels', 'lidar_depth_map',
    'lift_pixel_matrix', 'matrix_to_euler', 'matrix_to_quaternion',
    'ncc_plane_sweep', 'normalize_quaternion', 'patch_std', 'pixel_transform',
    'pixels_to_grid', 'points_to_depth_map', 'pose_matrix', 'project_points',
    'quaternion_multiply', 'quaternion_to_matrix',
    'refine_cur2prev_photometric', 'relative_pose', 'resize_matrix',
    'rigid_inverse', 'rotated_box_corners', 'rotated_intersection_2d',
    'rotated_iou_2d', 'rotated_iou_3d', 'rotation_angle_deg', 'sweep_grid',
    'sweep_grid_planar', 'unproject_pixels', 'warp_grid'
]
