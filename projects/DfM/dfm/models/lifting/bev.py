"""Voxel features -> BEV features (appendix "3D Backbone and 3D Head")."""
from typing import Optional

import torch.nn.functional as F
from mmcv.cnn import ConvModule
from mmdet3d.registry import MODELS
from torch import Tensor, nn

from ..activation_checkpoint import maybe_checkpoint
from ..precision import at_least_float32, conv3d_precision


@MODELS.register_module()
class VoxelToBEV(nn.Module):
    """3D conv on the voxel grid, height downsampling, height merged into
    channels.

    Args:
        in_channels: voxel feature channels ``C``.
        mid_channels: channels after the 3D convs ``C'``.
        num_height: voxels along the height axis ``nz``.
        height_stride: height downsampling factor ``k`` (``nz`` must be
            divisible by it).
        norm_cfg: 3D norm layer (``BN3d``; ``GN`` for CPU distributed runs).
        height_reduction: ``'conv'``: a 3x3x3 conv (+ norm + ReLU) of height
            stride ``k`` after the first conv (module ``down``);
            ``'avg_pool'``: the mean of each ``k`` consecutive heights after
            the first conv, no ``down`` module (the authors' release:
            ``k = 4``, 20 -> 5 heights).
    """

    def __init__(self,
                 in_channels: int,
                 mid_channels: int,
                 num_height: int,
                 height_stride: int = 2,
                 norm_cfg: Optional[dict] = None,
                 height_reduction: str = 'conv') -> None:
        super().__init__()
        if height_reduction not in ('conv', 'avg_pool'):
            raise ValueError('height_reduction must be \'conv\' or '
                             f'\'avg_pool\', got {height_reduction!r}')
        if int(height_stride) != height_stride or height_stride < 1:
            raise ValueError('height_stride must be a positive integer, got '
                             f'{height_stride}')
        if num_height % height_stride:
            raise ValueError(f'num_height ({num_height}) must be divisible '
                             f'by height_stride ({height_stride})')
        norm_cfg = norm_cfg or dict(type='BN3d')
        self.height_reduction = height_reduction
        self.height_stride = int(height_stride)
        self.conv = ConvModule(
            in_channels,
            mid_channels,
            3,
            padding=1,
            conv_cfg=dict(type='Conv3d'),
            norm_cfg=norm_cfg)
        if height_reduction == 'conv':
            self.down = ConvModule(
                mid_channels,
                mid_channels,
                3,
                stride=(height_stride, 1, 1),
                padding=1,
                conv_cfg=dict(type='Conv3d'),
                norm_cfg=norm_cfg)
        self.out_channels = mid_channels * (num_height // height_stride)

    def forward(self, voxels: Tensor, keep_heights: bool = False) -> Tensor:
        """
        Args:
            voxels: ``(B, C, nz, ny, nx)``.
            keep_heights: return the :meth:`reduced_volume` instead of the
                BEV features.

        Returns:
            ``(B, C' * nz / height_stride, ny, nx)`` BEV features: the
            :meth:`reduced_volume` with its heights as channels (channel
            ``c * nz' + z``, :meth:`volume_to_bev`); with ``keep_heights``
            that volume ``(B, C', nz / height_stride, ny, nx)``.
        """
        volume = self.reduced_volume(voxels)
        return volume if keep_heights else self.volume_to_bev(volume)

    def reduced_volume(self, voxels: Tensor) -> Tensor:
        """The voxel features whose heights become the BEV channels.

        Args:
            voxels: ``(B, C, nz, ny, nx)``.

        Returns:
            ``(B, C', nz / height_stride, ny, nx)`` (the volume the LiDAR
            imitation compares with the teacher's).
        """
        with conv3d_precision(voxels.device):
            x = self.conv(at_least_float32(voxels))
            if self.height_reduction == 'conv':
                return self.down(x)
            kernel = (self.height_stride, 1, 1)
            return F.avg_pool3d(x, kernel, stride=kernel)

    @staticmethod
    def volume_to_bev(volume: Tensor) -> Tensor:
        """``(B, C', nz', ny, nx)`` -> ``(B, C' * nz', ny, nx)``."""
        batch, channels, height, ny, nx = volume.shape
        return volume.reshape(batch, channels * height, ny, nx)


@MODELS.register_module()
class BEVHourglass(nn.Module):
    """2D hourglass: two stride-2 downsamplings and two upsamplings with skip
    connections.

    With ``x0 = stem(bev)``, ``x1 = down1(x0)``, ``x2 = down2(x1)``:

    - ``layout='project'``: ``y1 = relu(norm(deconv(x2))) + x1``, output
      ``relu(norm(deconv(y1))) + x0``;
    - ``layout='liga'`` (LIGA-Stereo's hourglass, the DfM release):
      ``y1 = relu(norm(deconv(x2)) + x1)``, output ``norm(deconv(y1))`` (no
      activation after the last deconv, no skip from the stem).

    Both layouts have the same modules and parameter names.

    Args:
        in_channels: input BEV channels.
        channels: working channels (output has this many).
        norm_cfg: 2D norm layer.
        with_cp: recompute the activations in the backward pass instead of
            keeping them (activation checkpointing).
        layout: ``'project'`` or ``'liga'`` (above).
    """

    def __init__(self,
                 in_channels: int,
                 channels: int,
                 norm_cfg: Optional[dict] = None,
                 with_cp: bool = False,
                 layout: str = 'project') -> None:
        super().__init__()
        if layout not in ('project', 'liga'):
            raise ValueError('layout must be \'project\' or \'liga\', got '
                             f'{layout!r}')
        self.with_cp = with_cp
        self.layout = layout
        norm_cfg = norm_cfg or dict(type='BN')
        up_act = dict(type='ReLU') if layout == 'project' else None

        def conv(cin, cout, stride=1):
            return ConvModule(
                cin, cout, 3, stride=stride, padding=1, norm_cfg=norm_cfg)

        self.stem = conv(in_channels, channels)
        self.down1 = nn.Sequential(
            conv(channels, channels * 2, 2), conv(channels * 2, channels * 2))
        self.down2 = nn.Sequential(
            conv(channels * 2, channels * 2, 2),
            conv(channels * 2, channels * 2))
        self.up2 = ConvModule(
            channels * 2,
            channels * 2,
            3,
            stride=2,
            padding=1,
            conv_cfg=dict(type='deconv', output_padding=1),
            norm_cfg=norm_cfg,
            act_cfg=up_act)
        self.up1 = ConvModule(
            channels * 2,
            channels,
            3,
            stride=2,
            padding=1,
            conv_cfg=dict(type='deconv', output_padding=1),
            norm_cfg=norm_cfg,
            act_cfg=up_act)
        self.out_channels = channels

    def forward(self, bev: Tensor) -> Tensor:
        """
        Args:
            bev: ``(B, C_in, H, W)``, ``H`` and ``W`` divisible by 4.

        Returns:
            ``(B, channels, H, W)``.
        """
        if bev.shape[-2] % 4 or bev.shape[-1] % 4:
            raise ValueError('BEVHourglass needs H and W divisible by 4, got '
                             f'{tuple(bev.shape[-2:])}')
        return maybe_checkpoint(self._forward, bev, enabled=self.with_cp)

    def _forward(self, bev: Tensor) -> Tensor:
        x0 = self.stem(bev)
        x1 = self.down1(x0)
        x2 = self.down2(x1)
        if self.layout == 'liga':
            return self.up1(F.relu(self.up2(x2) + x1))
        x1 = self.up2(x2) + x1
        return self.up1(x1) + x0
