"""Monocular compensation (paper §4.3, appendix "Alternative Monocular
Compensation Methods"): fuse the monocular and stereo cost volumes."""
from typing import Optional, Tuple

import torch
from mmcv.cnn import ConvModule
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import Tensor, nn

from ..precision import at_least_float32, conv3d_precision

FUSION_TYPES = ('point_wise', 'group_wise', 'shared')
FUSION_MODES = ('fused', 'mono_only', 'stereo_only')
FUSION_VOLUMES = ('logits', 'features')


@MODELS.register_module()
class MonoStereoFusion(BaseModule):
    """Blend the monocular and stereo paths' volumes (both ``(B, C, D, h,
    w)``).

    ``volumes`` selects what is blended:

    - ``'logits'`` (the paper's equation and the authors' code): each path
      first predicts one depth logit per candidate with its own head (a
      3x3x3 conv + norm + ReLU, then a 3x3x3 conv to 1 channel),
      ``P_mono`` and ``P_stereo`` are these ``(B, 1, D, h, w)`` logit
      volumes, and the fused output is the fused *logit* volume (the depth
      head then needs no convolution of its own);
    - ``'features'``: ``P_mono`` and ``P_stereo`` are the paths' ``C``-
      channel feature volumes and the output is a ``C``-channel volume that
      the depth head reduces to logits.

    Below ``c`` is 1 (logits) or ``C`` (features); the volumes are seen as
    2D maps whose channels are the ``c * D`` (channel, depth) pairs, and
    ``phi`` is a 1x1 2D convolution over them (for logits: ``2 D -> D``,
    the paper's "compressed from 2D channels to D").

    ``fusion_type`` (used when ``mode='fused'``):

    - ``'point_wise'`` (the paper's): ``w = sigmoid(phi(P_mono, P_stereo))``
      with ``phi`` a 1x1 conv from all ``2 c D`` channels of a pixel to ``D``
      weights; ``P_fuse = w * P_stereo + (1 - w) * P_mono``, ``w`` broadcast
      over ``c``. Every weight of a pixel sees both volumes at all depths.
    - ``'group_wise'``: the same blend, but ``phi`` is a grouped 1x1 conv with
      ``D`` groups, so the weight at depth ``d`` sees only the ``2 c`` values
      of both volumes at depth ``d``.
    - ``'shared'``: no weight, ``P_fuse = phi(P_mono, P_stereo)`` with ``phi``
      a 1x1 conv from ``2 c D`` to ``c D`` channels: one linear mix for the
      whole scene (the appendix's "shared" alternative).

    ``mode``: ``'fused'`` (above), ``'mono_only'`` (``P_fuse = P_mono``, the
    stereo input is ignored and may be ``None``) or ``'stereo_only'``
    (``P_fuse = P_stereo``), for the paper's Table 3. The two single-path
    modes have no ``phi`` (with logits: only their path's head).

    The weight ``w`` returned by :meth:`forward` is the weight of the stereo
    volume, ``(B, D, h, w)`` per depth (point_wise / group_wise), all zeros
    for mono_only, all ones for stereo_only and ``None`` for shared.
    :meth:`weight_map` reduces it to one ``(B, h, w)`` map for visualization.

    ``phi`` is initialized so that training starts from the average
    ``0.5 (P_mono + P_stereo)``: zeros (``w = 0.5``) for the weighted types,
    the averaging mix for ``'shared'``.

    Args:
        in_channels: channels ``C`` of each path's volume.
        num_bins: depth candidates ``D``.
        fusion_type: one of ``'point_wise'``, ``'group_wise'``, ``'shared'``.
        mode: one of ``'fused'``, ``'mono_only'``, ``'stereo_only'``.
        volumes: ``'logits'`` or ``'features'`` (see above).
        norm_cfg: 3D normalization of the logit heads (``volumes='logits'``).
    """

    def __init__(self,
                 in_channels: int,
                 num_bins: int,
                 fusion_type: str = 'point_wise',
                 mode: str = 'fused',
                 volumes: str = 'features',
                 norm_cfg: dict = dict(type='GN', num_groups=8),
                 init_cfg: Optional[dict] = None) -> None:
        super().__init__(init_cfg=init_cfg)
        if fusion_type not in FUSION_TYPES:
            raise ValueError(f'fusion_type must be one of {FUSION_TYPES}, '
                             f'got {fusion_type!r}')
        if mode not in FUSION_MODES:
            raise ValueError(
                f'mode must be one of {FUSION_MODES}, got {mode!r}')
        if volumes not in FUSION_VOLUMES:
            raise ValueError(
                f'volumes must be one of {FUSION_VOLUMES}, got {volumes!r}')
        self.in_channels = in_channels
        self.num_bins = num_bins
        self.fusion_type = fusion_type
        self.mode = mode
        self.volumes = volumes
        #: channels ``c`` of the blended volumes and of the output
        self.out_channels = 1 if volumes == 'logits' else in_channels
        self.mono_head = self.stereo_head = None
        if volumes == 'logits':
            if mode != 'stereo_only':
                self.mono_head = self._logit_head(in_channels, norm_cfg)
            if mode != 'mono_only':
                self.stereo_head = self._logit_head(in_channels, norm_cfg)
        self.phi = None
        if mode == 'fused':
            out_channels = self.out_channels
            cd = out_channels * num_bins
            if fusion_type == 'point_wise':
                self.phi = nn.Conv2d(2 * cd, num_bins, 1)
            elif fusion_type == 'group_wise':
                self.phi = nn.Conv2d(2 * cd, num_bins, 1, groups=num_bins)
            else:
                self.phi = nn.Conv2d(2 * cd, cd, 1)
            nn.init.zeros_(self.phi.weight)
            nn.init.zeros_(self.phi.bias)
            if fusion_type == 'shared':
                # start as the average 0.5 (P_mono + P_stereo); output
                # channel d c + k reads inputs d 2c + k and d 2c + c + k
                out_idx = torch.arange(cd)
                depth, chan = out_idx // out_channels, out_idx % out_channels
                mono_idx = depth * 2 * out_channels + chan
                with torch.no_grad():
                    self.phi.weight[out_idx, mono_idx, 0, 0] = 0.5
                    self.phi.weight[out_idx, mono_idx + out_channels, 0,
                                    0] = 0.5

    @staticmethod
    def _logit_head(channels: int, norm_cfg: dict) -> nn.Sequential:
        """A path's depth-logit head: ``(B, C, D, h, w) -> (B, 1, D, h, w)``.
        """
        return nn.Sequential(
            ConvModule(
                channels,
                channels,
                3,
                padding=1,
                conv_cfg=dict(type='Conv3d'),
                norm_cfg=norm_cfg),
            nn.Conv3d(channels, 1, 3, padding=1, bias=False))

    def path_logits(self, volume: Tensor, head: nn.Module) -> Tensor:
        """A path's volume as ``volumes`` asks: the logit head's ``(B, 1, D,
        h, w)`` output for ``'logits'``, the volume itself otherwise."""
        if head is None:
            return volume
        with conv3d_precision(volume.device):
            return head(at_least_float32(volume))

    def _check(self, volume: Optional[Tensor], name: str) -> Tensor:
        if volume is None:
            raise ValueError(f'{name} is required in mode {self.mode!r}')
        if (volume.dim() != 5 or volume.shape[1] != self.in_channels
                or volume.shape[2] != self.num_bins):
            raise ValueError(f'{name}: expected (B, {self.in_channels}, '
                             f'{self.num_bins}, h, w), got '
                             f'{tuple(volume.shape)}')
        return volume

    def forward(self, p_mono: Optional[Tensor],
                p_stereo: Optional[Tensor]) -> Tuple[Tensor, Optional[Tensor]]:
        """Args:
            p_mono: the monocular path's ``(B, C, D, h, w)`` (may be ``None``
                in stereo_only).
            p_stereo: the stereo path's ``(B, C, D, h, w)`` (may be ``None``
                in mono_only).

        Returns:
            ``(P_fuse (B, c, D, h, w), w)`` with ``c`` (1 for logits) and
            ``w`` as in the class docstring.
        """
        if self.mode == 'mono_only':
            p_mono = self.path_logits(
                self._check(p_mono, 'p_mono'), self.mono_head)
            return p_mono, p_mono.new_zeros((p_mono.shape[0], ) +
                                            p_mono.shape[2:])
        if self.mode == 'stereo_only':
            p_stereo = self.path_logits(
                self._check(p_stereo, 'p_stereo'), self.stereo_head)
            return p_stereo, p_stereo.new_ones((p_stereo.shape[0], ) +
                                               p_stereo.shape[2:])
        p_mono = self._check(p_mono, 'p_mono')
        p_stereo = self._check(p_stereo, 'p_stereo')
        if p_mono.shape != p_stereo.shape:
            raise ValueError(f'p_mono {tuple(p_mono.shape)} and p_stereo '
                             f'{tuple(p_stereo.shape)} must have one shape')
        p_mono = self.path_logits(p_mono, self.mono_head)
        p_stereo = self.path_logits(p_stereo, self.stereo_head)
        b, c, d, h, w = p_mono.shape
        # (B, D, 2, C, h, w) -> channels grouped by depth, as the grouped
        # convolution needs (the ordering is irrelevant to the others).
        pair = torch.stack((p_mono, p_stereo), dim=1).permute(0, 3, 1, 2, 4, 5)
        phi_out = self.phi(pair.reshape(b, 2 * c * d, h, w))
        if self.fusion_type == 'shared':
            return phi_out.view(b, d, c, h, w).transpose(1, 2), None
        weight = torch.sigmoid(phi_out)
        w5 = weight.unsqueeze(1)
        return w5 * p_stereo + (1 - w5) * p_mono, weight

    @staticmethod
    def weight_map(weight: Tensor, depth_prob: Tensor) -> Tensor:
        """Per-pixel stereo weight for visualization: the mean of ``w`` over
        depth under the depth distribution, ``sum_d p(d) w(d)``.

        Args:
            weight: ``(B, D, h, w)`` from :meth:`forward`.
            depth_prob: ``(B, D, h, w)`` coarse depth distribution (sums to 1
                over ``D``).

        Returns:
            ``(B, h, w)`` in ``[0, 1]``.
        """
        if weight.shape != depth_prob.shape:
            raise ValueError(f'weight {tuple(weight.shape)} and depth_prob '
                             f'{tuple(depth_prob.shape)} must have one shape'
                             ' (B, D, h, w)')
        return (weight * depth_prob).sum(dim=1)
