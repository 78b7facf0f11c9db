from .depth_bins import depth_bin_centers
from .projection import (INVALID_GRID_VALUE, check_cam2img, grid_to_pixels,
                         pixel_transform, pixels_to_grid, project_points,
                         sweep_grid, unproject_pixels, warp_grid)
from .rigid import check_rigid, relative_pose, rigid_inverse, rotation_angle_deg

__all__ = [
    'check_rigid', 'depth_bin_centers', 'relative_pose', 'rigid_inverse',
    'rotation_angle_deg'
]
__all__ += [
    'INVALID_GRID_VALUE', 'check_cam2img', 'grid_to_pixels', 'pixel_transform',
    'pixels_to_grid', 'project_points', 'sweep_grid', 'unproject_pixels',
    'warp_grid'
]
