from .depth_bins import depth_bin_centers
from .rigid import check_rigid, relative_pose, rigid_inverse, rotation_angle_deg

__all__ = [
    'check_rigid', 'depth_bin_centers', 'relative_pose', 'rigid_inverse',
    'rotation_angle_deg'
]
