from . import transforms  # noqa: F401  (registers the transforms)
from .multi_frame_kitti_dataset import (MultiFrameKittiDataset,
                                        select_prev_offsets)

__all__ = ['MultiFrameKittiDataset', 'select_prev_offsets']
