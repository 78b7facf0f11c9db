"""3D encoders of the LiDAR teacher: voxel features -> a feature volume.

Both encoders follow one SECOND-style layer plan (:func:`encoder_layer_plan`):
an input convolution, stages of 3x3x3 convolutions whose first layer may
be strided, and a final 1x1x1 convolution without normalization or
activation. A layer either keeps the set of active voxels (submanifold) or,
when strided, activates every output voxel whose receptive field holds an
active input voxel; features live on active voxels only and are zero
elsewhere, so the output volume is zero away from the LiDAR points.

- :class:`DfMSparseVoxelEncoder` runs the plan with sparse convolutions
  through mmdet3d's ``make_sparse_convmodule`` (spconv 2 where installed,
  else mmcv's). mmcv 2.1 implements them for CUDA only
  (``get_indice_pairs is not implemented on CPU``).
- :class:`DfMDenseVoxelEncoder` runs the same plan with dense ``Conv3d`` on
  the whole grid, keeps an occupancy mask as the sparse layers would, and
  normalizes only the active voxels' features, so that it computes the
  sparse network's function on the CPU (its weights are laid out as
  ``Conv3d``'s, so checkpoints do not transfer between the two).

A strided layer has kernel 3 and padding 1, so output voxel ``o`` covers the
input voxels ``s * o - 1 ... s * o + 1``: the output grid is the input grid
divided by the stride (each grid size must be a multiple of its axis'
total stride) and each output voxel is seen off-centre by half an input
voxel, as in SECOND.
"""
from typing import List, NamedTuple, Sequence, Tuple, Union

import torch
import torch.nn.functional as F
from mmcv.cnn import build_norm_layer
from mmdet3d.models.layers.sparse_block import (SparseConvTensor,
                                                SparseSequential,
                                                make_sparse_convmodule)
from mmdet3d.registry import MODELS
from torch import Tensor, nn

from ..precision import at_least_float32, conv3d_precision

Stride = Union[int, Sequence[int]]


class EncoderLayer(NamedTuple):
    """One convolution of the plan.

    Attributes:
        in_channels, out_channels: channels.
        kernel: cubic kernel size.
        stride: ``(sz, sy, sx)``.
        padding: padding on every axis.
        submanifold: whether the layer keeps the active voxels (else it
            activates the output voxels its kernel reaches from them).
        norm_act: whether normalization and ReLU follow.
    """
    in_channels: int
    out_channels: int
    kernel: int
    stride: Tuple[int, int, int]
    padding: int
    submanifold: bool
    norm_act: bool


def _stride3(stride: Stride, name: str) -> Tuple[int, int, int]:
    values = (stride, ) * 3 if isinstance(stride, int) else tuple(stride)
    if len(values) != 3 or any(not isinstance(s, int) or s < 1
                               for s in values):
        raise ValueError(f'{name}: expected a positive int or 3 positive '
                         f'ints (z, y, x), got {stride}')
    return values


def encoder_layer_plan(in_channels: int, base_channels: int,
                       encoder_channels: Sequence[Sequence[int]],
                       encoder_strides: Sequence[Stride],
                       out_channels: int) -> List[EncoderLayer]:
    """The layers of a SECOND-style encoder.

    Args:
        in_channels: voxel feature channels.
        base_channels: channels of the input convolution.
        encoder_channels: per stage, the output channels of its layers.
        encoder_strides: per stage, the stride of its first layer (an int
            or ``(sz, sy, sx)``); a stage with stride 1 is submanifold
            throughout.
        out_channels: channels of the final 1x1x1 convolution.

    Returns:
        The layers in order: the input convolution, the stages' layers,
        the final convolution.
    """
    if len(encoder_strides) != len(encoder_channels) or not encoder_channels:
        raise ValueError('encoder_strides: expected one stride per stage of '
                         f'encoder_channels ({len(encoder_channels)}), got '
                         f'{len(encoder_strides)}')
    plan = [
        EncoderLayer(in_channels, base_channels, 3, (1, 1, 1), 1, True, True)
    ]
    channels = base_channels
    for i, (stage,
            stride) in enumerate(zip(encoder_channels, encoder_strides)):
        stride = _stride3(stride, f'encoder_strides[{i}]')
        if not stage:
            raise ValueError(f'encoder_channels[{i}]: a stage needs at least '
                             'one layer')
        for j, out in enumerate(stage):
            first = j == 0
            strided = first and stride != (1, 1, 1)
            plan.append(
                EncoderLayer(channels, out, 3, stride if first else (1, 1, 1),
                             1, not strided, True))
            channels = out
    plan.append(
        EncoderLayer(channels, out_channels, 1, (1, 1, 1), 0, True, False))
    return plan


def encoder_output_shape(
        grid_shape: Sequence[int],
        encoder_strides: Sequence[Stride]) -> Tuple[int, int, int]:
    """``(D, H, W)`` of the output volume of an input grid ``grid_shape``
    ``(D, H, W)``.

    Raises:
        ValueError: a grid size is not a multiple of its axis' total stride.
    """
    total = [1, 1, 1]
    for i, stride in enumerate(encoder_strides):
        for axis, s in enumerate(_stride3(stride, f'encoder_strides[{i}]')):
            total[axis] *= s
    if len(grid_shape) != 3 or any(n % s for n, s in zip(grid_shape, total)):
        raise ValueError(f'grid_shape {tuple(grid_shape)} (z, y, x) must be '
                         f'a multiple of the total stride {tuple(total)}')
    return tuple(int(n) // s for n, s in zip(grid_shape, total))


class _VoxelEncoderBase(nn.Module):
    """Arguments shared by the two encoders.

    Args:
        in_channels: voxel feature channels (the VFE's output).
        grid_shape: ``(D, H, W)`` of the input voxel grid (z, y, x).
        base_channels: channels of the input convolution.
        encoder_channels: per stage, its layers' output channels.
        encoder_strides: per stage, the stride of its first layer.
        out_channels: channels of the output volume.
        norm_cfg: 1D normalization of the active voxels' features.
    """

    def __init__(
        self,
        in_channels: int,
        grid_shape: Sequence[int],
        base_channels: int = 16,
        encoder_channels: Sequence[Sequence[int]] = ((16, ), (32, 32, 32),
                                                     (64, 64, 64)),
        encoder_strides: Sequence[Stride] = (1, 2, (1, 2, 2)),
        out_channels: int = 32,
        norm_cfg: dict = dict(type='BN1d', eps=1e-3, momentum=0.01)
    ) -> None:
        super().__init__()
        self.grid_shape = tuple(int(n) for n in grid_shape)
        self.output_shape = encoder_output_shape(self.grid_shape,
                                                 encoder_strides)
        self.plan = encoder_layer_plan(in_channels, base_channels,
                                       encoder_channels, encoder_strides,
                                       out_channels)
        self.norm_cfg = dict(norm_cfg)
        self.out_channels = out_channels

    def _check_inputs(self, voxel_features: Tensor, coors: Tensor,
                      batch_size: int) -> None:
        if voxel_features.dim() != 2 or coors.shape != (
                voxel_features.shape[0], 4):
            raise ValueError(
                'voxel_features (M, C) and coors (M, 4) (batch, z, y, x) '
                f'expected, got {tuple(voxel_features.shape)} and '
                f'{tuple(coors.shape)}')
        if voxel_features.shape[1] != self.plan[0].in_channels:
            raise ValueError(f'voxel_features: expected '
                             f'{self.plan[0].in_channels} channels, got '
                             f'{voxel_features.shape[1]}')
        if batch_size < 1:
            raise ValueError(f'batch_size must be >= 1, got {batch_size}')


@MODELS.register_module()
class DfMDenseVoxelEncoder(_VoxelEncoderBase):
    """The encoder plan with dense convolutions and an occupancy mask (see
    the module docstring); the CPU encoder. Arguments: those of
    :class:`_VoxelEncoderBase`."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.convs = nn.ModuleList()
        self.norms = nn.ModuleList()
        for layer in self.plan:
            self.convs.append(
                nn.Conv3d(
                    layer.in_channels,
                    layer.out_channels,
                    layer.kernel,
                    stride=layer.stride,
                    padding=layer.padding,
                    bias=False))
            if layer.norm_act:
                self.norms.append(
                    build_norm_layer(self.norm_cfg, layer.out_channels)[1])

    def forward(self, voxel_features: Tensor, coors: Tensor,
                batch_size: int) -> Tensor:
        """
        Args:
            voxel_features: ``(M, C_in)`` features of the non-empty voxels.
            coors: ``(M, 4)`` int ``(batch, z, y, x)`` voxel indices, unique.
            batch_size: ``B``.

        Returns:
            ``(B, out_channels, D', H', W')`` volume, zero off the active
            voxels.
        """
        self._check_inputs(voxel_features, coors, batch_size)
        index = coors.long().unbind(1)
        grid = (batch_size, ) + self.grid_shape
        x = voxel_features.new_zeros(grid + (voxel_features.shape[1], ))
        x[index] = voxel_features
        mask = torch.zeros(grid, dtype=torch.bool, device=coors.device)
        mask[index] = True
        x = at_least_float32(x.permute(0, 4, 1, 2, 3))
        with conv3d_precision(x.device):
            # every layer but the last has a norm (zip stops before it)
            for layer, conv, norm in zip(self.plan, self.convs, self.norms):
                x = conv(x)
                if not layer.submanifold:
                    mask = F.max_pool3d(
                        mask[:, None].to(x.dtype),
                        layer.kernel,
                        stride=layer.stride,
                        padding=layer.padding)[:, 0] > 0
                x = x.permute(0, 2, 3, 4, 1)
                active = F.relu(norm(x[mask]))
                x = x.new_zeros(x.shape)
                x[mask] = active
                x = x.permute(0, 4, 1, 2, 3)
            # the final 1x1x1 conv has no bias: zero stays zero
            x = self.convs[-1](x)
        return x.contiguous()


@MODELS.register_module()
class DfMSparseVoxelEncoder(_VoxelEncoderBase):
    """The encoder plan with sparse convolutions (spconv 2 or mmcv's; CUDA
    only in mmcv 2.1). Arguments: those of :class:`_VoxelEncoderBase`."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        layers, level = [], 1
        for layer in self.plan:
            if not layer.submanifold:
                level += 1
            if not layer.norm_act:
                key = 'conv_out'
            elif layer.submanifold:
                key = f'subm{level}'
            else:
                key = f'spconv{level}'
            layers.append(
                make_sparse_convmodule(
                    layer.in_channels,
                    layer.out_channels,
                    layer.kernel,
                    indice_key=key,
                    stride=layer.stride,
                    padding=layer.padding,
                    conv_type='SubMConv3d'
                    if layer.submanifold else 'SparseConv3d',
                    norm_cfg=self.norm_cfg,
                    order=('conv', 'norm', 'act') if layer.norm_act else
                    ('conv', )))
        self.layers = SparseSequential(*layers)

    def forward(self, voxel_features: Tensor, coors: Tensor,
                batch_size: int) -> Tensor:
        """Same as :meth:`DfMDenseVoxelEncoder.forward`."""
        self._check_inputs(voxel_features, coors, batch_size)
        x = SparseConvTensor(voxel_features, coors.int(),
                             list(self.grid_shape), batch_size)
        return self.layers(x).dense()
