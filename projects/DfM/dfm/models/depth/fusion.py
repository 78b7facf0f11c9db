"""Monocular compensation (paper §4.3, appendix "Alternative Monocular
Compensation Methods"): fuse the monocular and stereo cost volumes."""
from typing import Optional, Tuple

import torch
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import Tensor, nn

FUSION_TYPES = ('point_wise', 'group_wise', 'shared')
FUSION_MODES = ('fused', 'mono_only', 'stereo_only')


@MODELS.register_module()
class MonoStereoFusion(BaseModule):
    """Blend ``P_mono`` and ``P_stereo`` (both ``(B, C, D, h, w)``).

    The volumes are seen as 2D maps whose channels are the ``C * D``
    (channel, depth) pairs; ``phi`` below is a 1x1 2D convolution over them.

    ``fusion_type`` (used when ``mode='fused'``):

    - ``'point_wise'`` (the paper's): ``w = sigmoid(phi(P_mono, P_stereo))``
      with ``phi`` a 1x1 conv from all ``2 C D`` channels of a pixel to ``D``
      weights; ``P_fuse = w * P_stereo + (1 - w) * P_mono``, ``w`` broadcast
      over ``C``. Every weight of a pixel sees both volumes at all depths.
    - ``'group_wise'``: the same blend, but ``phi`` is a grouped 1x1 conv with
      ``D`` groups, so the weight at depth ``d`` sees only the ``2 C`` values
      of both volumes at depth ``d``.
    - ``'shared'``: no weight, ``P_fuse = phi(P_mono, P_stereo)`` with ``phi``
      a 1x1 conv from ``2 C D`` to ``C D`` channels (the paper's "compress
      from 2D channels to D"): one linear mix for the whole scene.

    ``mode``: ``'fused'`` (above), ``'mono_only'`` (``P_fuse = P_mono``, the
    stereo input is ignored and may be ``None``) or ``'stereo_only'``
    (``P_fuse = P_stereo``), for the paper's Table 3. The two single-path
    modes have no parameters.

    The weight ``w`` returned by :meth:`forward` is the weight of the stereo
    volume, ``(B, D, h, w)`` per depth (point_wise / group_wise), all zeros
    for mono_only, all ones for stereo_only and ``None`` for shared.
    :meth:`weight_map` reduces it to one ``(B, h, w)`` map for visualization.

    ``phi`` is initialized so that training starts from the average
    ``0.5 (P_mono + P_stereo)``: zeros (``w = 0.5``) for the weighted types,
    the averaging mix for ``'shared'``.

    Args:
        in_channels: channels ``C`` of each volume.
        num_bins: depth candidates ``D``.
        fusion_type: one of ``'point_wise'``, ``'group_wise'``, ``'shared'``.
        mode: one of ``'fused'``, ``'mono_only'``, ``'stereo_only'``.
    """

    def __init__(self,
                 in_channels: int,
                 num_bins: int,
                 fusion_type: str = 'point_wise',
                 mode: str = 'fused',
                 init_cfg: Optional[dict] = None) -> None:
        super().__init__(init_cfg=init_cfg)
        if fusion_type not in FUSION_TYPES:
            raise ValueError(f'fusion_type must be one of {FUSION_TYPES}, '
                             f'got {fusion_type!r}')
        if mode not in FUSION_MODES:
            raise ValueError(
                f'mode must be one of {FUSION_MODES}, got {mode!r}')
        self.in_channels = in_channels
        self.num_bins = num_bins
        self.fusion_type = fusion_type
        self.mode = mode
        self.phi = None
        if mode == 'fused':
            cd = in_channels * num_bins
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
                # channel d C + c reads inputs d 2C + c and d 2C + C + c
                out_idx = torch.arange(cd)
                depth, chan = out_idx // in_channels, out_idx % in_channels
                mono_idx = depth * 2 * in_channels + chan
                with torch.no_grad():
                    self.phi.weight[out_idx, mono_idx, 0, 0] = 0.5
                    self.phi.weight[out_idx, mono_idx + in_channels, 0,
                                    0] = 0.5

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
            p_mono: ``(B, C, D, h, w)`` (may be ``None`` in stereo_only).
            p_stereo: ``(B, C, D, h, w)`` (may be ``None`` in mono_only).

        Returns:
            ``(P_fuse (B, C, D, h, w), w)`` with ``w`` as in the class
            docstring.
        """
        if self.mode == 'mono_only':
            p_mono = self._check(p_mono, 'p_mono')
            return p_mono, p_mono.new_zeros((p_mono.shape[0], ) +
                                            p_mono.shape[2:])
        if self.mode == 'stereo_only':
            p_stereo = self._check(p_stereo, 'p_stereo')
            return p_stereo, p_stereo.new_ones((p_stereo.shape[0], ) +
                                               p_stereo.shape[2:])
        p_mono = self._check(p_mono, 'p_mono')
        p_stereo = self._check(p_stereo, 'p_stereo')
        if p_mono.shape != p_stereo.shape:
            raise ValueError(f'p_mono {tuple(p_mono.shape)} and p_stereo '
                             f'{tuple(p_stereo.shape)} must have one shape')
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
