from .photometric import (denormalize_images, edge_aware_smoothness,
                          photometric_error, photometric_loss, ssim,
                          synthesize_view)
from .pose_head import PoseFreeHead
from .rotation import (euler_to_matrix, matrix_to_euler, matrix_to_quaternion,
                       normalize_quaternion, pose_matrix, quaternion_multiply,
                       quaternion_to_matrix)

__all__ = [
    'PoseFreeHead', 'denormalize_images', 'edge_aware_smoothness',
    'euler_to_matrix', 'matrix_to_euler', 'matrix_to_quaternion',
    'normalize_quaternion', 'photometric_error', 'photometric_loss',
    'pose_matrix', 'quaternion_multiply', 'quaternion_to_matrix', 'ssim',
    'synthesize_view'
]
