"""A trained LiDAR teacher, frozen, as the imitation loss uses it."""
from typing import Dict, List

import torch
from mmdet3d.registry import MODELS
from mmdet3d.structures.det3d_data_sample import SampleList
from mmdet3d.utils import ConfigType
from mmengine.model import BaseModule
from torch import Tensor

from ...apis.checkpoint import load_fitting_checkpoint


@MODELS.register_module()
class FrozenLiDARTeacher(BaseModule):
    """A :class:`DfMLiDARTeacher` loaded from its checkpoint, in eval mode
    whatever ``train()`` asks, without gradients.

    The weights are loaded when the module is built (so that a missing or
    mismatching checkpoint fails at once) and again by :meth:`init_weights`,
    so that the initialization of a model holding the teacher cannot
    replace them.

    Args:
        teacher (dict): The teacher's model config (the ``model`` of its
            config in ``configs/dfm-teacher``).
        checkpoint (str): The teacher's checkpoint (``tools/train.py`` on
            that config); its state dict must fit the teacher exactly.
    """

    def __init__(self, teacher: ConfigType, checkpoint: str) -> None:
        super().__init__()
        self.teacher = MODELS.build(teacher)
        self.checkpoint = checkpoint
        self._load()
        self.teacher.requires_grad_(False)
        self.train(False)

    def _load(self) -> None:
        try:
            load_fitting_checkpoint(self.teacher, self.checkpoint)
        except (FileNotFoundError, ValueError) as err:
            raise type(err)(f'FrozenLiDARTeacher (the LiDAR teacher of the '
                            f'imitation loss): {err}') from None

    def init_weights(self) -> None:
        """Reload the checkpoint (the teacher is never initialized)."""
        self._load()

    def train(self, mode: bool = True) -> 'FrozenLiDARTeacher':
        """Stay in eval mode (the teacher's norms keep their statistics)."""
        return super().train(False)

    def forward(self, points: List[Tensor],
                batch_data_samples: SampleList) -> Dict[str, Tensor]:
        """The teacher's ``volume`` and ``bev`` features, without gradient
        (:meth:`DfMLiDARTeacher.extract_feat`).

        Args:
            points: per sample ``(P_i, C)`` LiDAR-frame points.
            batch_data_samples: with ``lidar2cam`` in the metainfo.
        """
        with torch.no_grad():
            return self.teacher.extract_feat(
                dict(points=points), batch_data_samples)
