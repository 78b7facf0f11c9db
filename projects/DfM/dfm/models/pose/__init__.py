from .photometric import (denormalize_images, edge_aware_smoothness,
                          photometric_error, photometric_loss, ssim,
                          synthesize_view)
from .pose_head import PoseFreeHead

__all__ = [
    'PoseFreeHead', 'denormalize_images', 'edge_aware_smoothness',
    'photometric_error', 'photometric_loss', 'ssim', 'synthesize_view'
]
