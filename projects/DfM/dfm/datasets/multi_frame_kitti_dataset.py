from mmdet3d.datasets import KittiDataset
from mmdet3d.registry import DATASETS


@DATASETS.register_module()
class MultiFrameKittiDataset(KittiDataset):
    """Placeholder until the dataset lands (being written now)."""
