"""ResNet blocks whose output is the residual sum itself, with no ReLU after
the addition (LIGA-Stereo's and DfM's backbone, ``block_with_final_relu=False``
of :class:`~dfm.models.backbones.DfMResNet`).

Subclasses of mmdet's ``BasicBlock`` and ``Bottleneck`` that only replace
``forward``: the layers, their names and their initialization are mmdet's,
so checkpoints load into either kind. Only the ReLU after ``out + identity``
is gone; the ReLUs inside the residual branch stay.
"""
from typing import Dict, Type

import torch
from mmdet.models.backbones.resnet import BasicBlock, Bottleneck

from ..activation_checkpoint import maybe_checkpoint


class BasicBlockWithoutFinalReLU(BasicBlock):
    """``norm2(conv2(relu(norm1(conv1(x))))) + shortcut(x)``, unclamped."""

    def residual_sum(self, x: torch.Tensor) -> torch.Tensor:
        """The block's output.

        Args:
            x (Tensor): Input of shape (N, inplanes, H, W).

        Returns:
            Tensor: (N, planes, H', W'), ``H' = ceil(H / stride)``; may be
            negative.
        """
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.norm1(self.conv1(x)))
        return self.norm2(self.conv2(out)) + identity

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """:meth:`residual_sum`, checkpointed when ``with_cp``."""
        return maybe_checkpoint(self.residual_sum, x, enabled=self.with_cp)


class BottleneckWithoutFinalReLU(Bottleneck):
    """mmdet's bottleneck (plugins included) without the ReLU after the
    residual addition."""

    def residual_sum(self, x: torch.Tensor) -> torch.Tensor:
        """The block's output.

        Args:
            x (Tensor): Input of shape (N, inplanes, H, W).

        Returns:
            Tensor: (N, 4 * planes, H', W'), ``H' = ceil(H / stride)``; may
            be negative.
        """
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.norm1(self.conv1(x)))
        if self.with_plugins:
            out = self.forward_plugin(out, self.after_conv1_plugin_names)
        out = self.relu(self.norm2(self.conv2(out)))
        if self.with_plugins:
            out = self.forward_plugin(out, self.after_conv2_plugin_names)
        out = self.norm3(self.conv3(out))
        if self.with_plugins:
            out = self.forward_plugin(out, self.after_conv3_plugin_names)
        return out + identity

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """:meth:`residual_sum`, checkpointed when ``with_cp``."""
        return maybe_checkpoint(self.residual_sum, x, enabled=self.with_cp)


#: mmdet's block class -> the same block without the final ReLU
WITHOUT_FINAL_RELU: Dict[Type[torch.nn.Module], Type[torch.nn.Module]] = {
    BasicBlock: BasicBlockWithoutFinalReLU,
    Bottleneck: BottleneckWithoutFinalReLU,
}
