"""The LiDAR teacher and the feature imitation loss (LIGA-Stereo's, kept by
DfM: paper appendix "Training Loss")."""
from .feature_imitation import FeatureImitation, ImitationPair
from .feature_norm import ChannelScaleNorm
from .frozen_teacher import FrozenLiDARTeacher, teacher_model_cfg
from .inbox_mask import (bev_cell_centers, inbox_bev_mask,
                         points_in_bev_footprints)
from .lidar_teacher import DfMLiDARTeacher, lidar_points_to_bev
from .voxel_encoders import (DfMDenseVoxelEncoder, DfMSparseVoxelEncoder,
                             EncoderLayer, encoder_layer_plan,
                             encoder_output_shape)

__all__ = [
    'ChannelScaleNorm', 'DfMDenseVoxelEncoder', 'DfMLiDARTeacher',
    'DfMSparseVoxelEncoder', 'EncoderLayer', 'FeatureImitation',
    'FrozenLiDARTeacher', 'ImitationPair', 'bev_cell_centers',
    'encoder_layer_plan', 'encoder_output_shape', 'inbox_bev_mask',
    'lidar_points_to_bev', 'points_in_bev_footprints', 'teacher_model_cfg'
]
