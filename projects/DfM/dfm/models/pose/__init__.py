from .photometric import (denormalize_images, edge_aware_smoothness,
                          photometric_error, photometric_loss,
                          photometric_losses, ssim, synthesize_view)
from .pose_head import PoseFreeHead
from .pose_loss import pose_l1_loss

__all__ = [
    'PoseFreeHead', 'denormalize_images', 'edge_aware_smoothness',
    'photometric_error', 'photometric_loss', 'photometric_losses',
    'pose_l1_loss', 'ssim', 'synthesize_view'
]
