from . import transforms  # noqa: F401  (registers the transforms)
from .multi_frame_kitti_dataset import MultiFrameKittiDataset

__all__ = ['MultiFrameKittiDataset']
