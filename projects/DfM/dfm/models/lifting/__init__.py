from .bev import BEVHourglass, VoxelToBEV
from .voxel_lifting import (BEV2CAM, StereoVolumeToVoxel, stereo_to_voxel_grid,
                            voxel_centers_cam, voxel_grid_shape)

__all__ = [
    'BEV2CAM', 'BEVHourglass', 'StereoVolumeToVoxel', 'VoxelToBEV',
    'stereo_to_voxel_grid', 'voxel_centers_cam', 'voxel_grid_shape'
]
