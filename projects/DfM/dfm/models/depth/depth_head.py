"""Depth distribution from the fused cost volume, and its upsampling to the
full bin count and to the depth-map resolution.

Upsampling, as in PSMNet/DSGN/LIGA-Stereo (on which the paper builds): the
coarse *logits* ``(B, D_c, h, w)`` are trilinearly interpolated (the
separable product of the two interpolations of :mod:`.resampling`: along
the bins, and from the feature grid to the output grid) to ``(B, D_f, H_o,
W_o)`` and the softmax is taken over the ``D_f`` fine bins; the coarse
distribution (softmax over ``D_c``) feeds the voxel lifting.
``DfMDepthHead(fine_upsample='align_corners')`` instead interpolates the
logits as the DfM release does, ``F.interpolate(..., mode='trilinear',
align_corners=True)`` by the integer factor ``feat_stride / out_stride``:
output pixel ``u`` reads coarse column ``u (w - 1) / (W_o - 1)``, not
``o u / s``.
"""
from typing import Dict, Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import Tensor, nn

from dfm.geometry.depth_bins import depth_bin_centers
from dfm.structures import stack_pixel_maps
from ..activation_checkpoint import maybe_checkpoint
from ..precision import at_least_float32, autocast_disabled, conv3d_precision
from .resampling import (downsample_depth_map, interpolate_depth_bins,
                         resample_feature_map)


@MODELS.register_module()
class DfMDepthHead(BaseModule):
    """Depth head: one logit per coarse bin from the fused volume (a 3x3x3
    convolution of a feature volume, or the fused logit volume itself), the
    coarse distribution, and the fine distribution at the depth-map
    resolution (see the module docstring for the exact geometry).

    Args:
        in_channels: channels of the fused volume ``P_fuse`` (1 for a logit
            volume).
        with_conv: reduce a feature volume to logits with a 3x3x3
            convolution; False takes ``P_fuse`` as the ``(B, 1, D_c, h, w)``
            logits (``MonoStereoFusion(volumes='logits')``; the detector sets
            both fields from its fusion).
        depth_range: ``(d_min, d_max)`` first and last bin centre (metres).
        num_coarse_bins: ``D_c``, the volume's candidates (paper 72).
        num_bins: ``D_f``, the loss's bins (paper 288).
        feat_stride: stride of the volume w.r.t. the image (paper 4).
        out_stride: stride of the fine distribution w.r.t. the image
            (paper 1: full resolution; a lean setting may keep
            ``feat_stride`` and downsample the LiDAR map instead, see
            :func:`downsample_depth_map`).
        loss_depth: config of the depth loss (e.g. ``DfMDepthLoss``); its
            ``depth_range`` and ``num_bins`` must be the head's. ``None``
            builds a head without :meth:`loss`.
        with_cp: recompute the fine logits and the loss's intermediates in
            the backward pass instead of keeping them.
        fine_upsample: spatial part of the fine logits' interpolation.
            ``'aligned'``: output pixel ``u`` reads the coarse logits at
            ``out_stride u / feat_stride`` (the stride convention, module
            docstring). ``'align_corners'``: the DfM release's
            ``F.interpolate(scale_factor=feat_stride / out_stride,
            mode='trilinear', align_corners=True)`` of the ``(B, 1, D_c, h,
            w)`` logits (the corner pixels of the two grids coincide; needs
            ``out_stride`` to divide ``feat_stride`` and the output size to
            be ``(h, w)`` times that factor). Both interpolate the bins
            alike.
    """

    def __init__(self,
                 in_channels: int,
                 with_conv: bool = True,
                 depth_range: Sequence[float] = (2.0, 59.6),
                 num_coarse_bins: int = 72,
                 num_bins: int = 288,
                 feat_stride: int = 4,
                 out_stride: int = 1,
                 loss_depth: Optional[dict] = None,
                 with_cp: bool = False,
                 fine_upsample: str = 'aligned',
                 init_cfg: Optional[dict] = None) -> None:
        super().__init__(init_cfg=init_cfg)
        self.with_cp = with_cp
        if fine_upsample not in ('aligned', 'align_corners'):
            raise ValueError('fine_upsample must be \'aligned\' or '
                             f'\'align_corners\', got {fine_upsample!r}')
        if len(depth_range) != 2:
            raise ValueError(f'depth_range must be (d_min, d_max), got '
                             f'{depth_range}')
        if num_bins < num_coarse_bins:
            raise ValueError(f'num_bins ({num_bins}) must be >= '
                             f'num_coarse_bins ({num_coarse_bins})')
        for name, value in (('feat_stride', feat_stride), ('out_stride',
                                                           out_stride)):
            if int(value) != value or value < 1:
                raise ValueError(f'{name} must be an integer >= 1, got '
                                 f'{value}')
        if fine_upsample == 'align_corners' and feat_stride % out_stride:
            raise ValueError('fine_upsample=\'align_corners\' upsamples by '
                             'an integer factor: out_stride '
                             f'({out_stride}) must divide feat_stride '
                             f'({feat_stride})')
        self.fine_upsample = fine_upsample
        self.depth_range = (float(depth_range[0]), float(depth_range[1]))
        self.num_coarse_bins = num_coarse_bins
        self.num_bins = num_bins
        self.feat_stride = int(feat_stride)
        self.out_stride = int(out_stride)
        if not with_conv and in_channels != 1:
            raise ValueError('DfMDepthHead without a convolution takes a '
                             '1-channel logit volume: in_channels must be 1, '
                             f'got {in_channels}')
        self.in_channels = in_channels
        self.conv = nn.Conv3d(
            in_channels, 1, 3, padding=1) if with_conv else None
        self.register_buffer(
            'coarse_centers',
            depth_bin_centers(*self.depth_range, num_coarse_bins),
            persistent=False)
        self.register_buffer(
            'bin_centers',
            depth_bin_centers(*self.depth_range, num_bins),
            persistent=False)
        self.loss_depth = MODELS.build(
            loss_depth) if loss_depth is not None else None
        if self.loss_depth is not None:
            loss_range = tuple(float(v) for v in self.loss_depth.depth_range)
            if (loss_range != self.depth_range
                    or self.loss_depth.num_bins != num_bins):
                raise ValueError(
                    f'loss_depth bins ({loss_range}, '
                    f'{self.loss_depth.num_bins}) must equal the head\'s '
                    f'({self.depth_range}, {num_bins})')

    def forward(self, fused: Tensor) -> Tensor:
        """``P_fuse (B, C, D_c, h, w)`` -> coarse logits ``(B, D_c, h, w)``.
        """
        if (fused.dim() != 5 or fused.shape[1] != self.in_channels
                or fused.shape[2] != self.num_coarse_bins):
            raise ValueError(f'expected (B, {self.in_channels}, '
                             f'{self.num_coarse_bins}, h, w), got '
                             f'{tuple(fused.shape)}')
        if self.conv is None:
            return fused.squeeze(1)
        with conv3d_precision(fused.device):
            return self.conv(at_least_float32(fused)).squeeze(1)

    @staticmethod
    def coarse_distribution(coarse_logits: Tensor) -> Tensor:
        """Softmax over the coarse bins: ``(B, D_c, h, w)``, float32 (also
        under mixed precision)."""
        with autocast_disabled(coarse_logits.device):
            return at_least_float32(coarse_logits).softmax(dim=1)

    def out_size(self, img_size: Sequence[int]) -> Tuple[int, int]:
        """``(H_o, W_o) = ceil(img_size / out_stride)``."""
        o = self.out_stride
        return (-(-int(img_size[0]) // o), -(-int(img_size[1]) // o))

    def fine_logits(self, coarse_logits: Tensor,
                    img_size: Sequence[int]) -> Tensor:
        """Trilinear upsampling of the coarse logits to the fine bins at the
        output stride.

        Args:
            coarse_logits: ``(B, D_c, h, w)``.
            img_size: ``(H, W)`` of the (augmented) input image.

        Returns:
            ``(B, D_f, H_o, W_o)`` logits (softmax over dim 1 gives the
            fine depth distribution).
        """
        if (coarse_logits.dim() != 4
                or coarse_logits.shape[1] != self.num_coarse_bins):
            raise ValueError(f'coarse_logits: expected (B, '
                             f'{self.num_coarse_bins}, h, w), got '
                             f'{tuple(coarse_logits.shape)}')
        out_size = self.out_size(img_size)
        if self.fine_upsample == 'align_corners':
            self._check_align_corners_size(coarse_logits.shape[-2:], out_size)
            return F.interpolate(
                coarse_logits.unsqueeze(1),
                size=(self.num_bins, *out_size),
                mode='trilinear',
                align_corners=True).squeeze(1)
        spatial = resample_feature_map(coarse_logits, out_size,
                                       self.feat_stride, self.out_stride)
        return interpolate_depth_bins(spatial, self.num_bins)

    def _check_align_corners_size(self, feat_hw: Sequence[int],
                                  out_hw: Sequence[int]) -> None:
        """The output of ``fine_upsample='align_corners'`` must be the
        coarse grid times ``feat_stride / out_stride`` (the release's
        ``scale_factor``)."""
        factor = self.feat_stride // self.out_stride
        expected = (int(feat_hw[0]) * factor, int(feat_hw[1]) * factor)
        if tuple(int(n) for n in out_hw) != expected:
            raise ValueError(
                'fine_upsample=\'align_corners\' scales the coarse grid '
                f'{tuple(feat_hw)} by {factor}: the output must be '
                f'{expected}, got {tuple(out_hw)} (pad the image to a '
                f'multiple of {self.feat_stride})')

    def fine_distribution(self, coarse_logits: Tensor,
                          img_size: Sequence[int]) -> Tensor:
        """Softmax of :meth:`fine_logits` over the fine bins: ``(B, D_f,
        H_o, W_o)``, float32 (also under mixed precision)."""
        with autocast_disabled(coarse_logits.device):
            return self.fine_logits(at_least_float32(coarse_logits),
                                    img_size).softmax(dim=1)

    def expected_depth(self, fine_logits: Tensor) -> Tensor:
        """Expected depth ``sum_j p_j d_j`` of the fine distribution:
        ``(B, D_f, H_o, W_o)`` -> ``(B, H_o, W_o)`` metres."""
        if fine_logits.dim() != 4 or fine_logits.shape[1] != self.num_bins:
            raise ValueError(f'fine_logits: expected (B, {self.num_bins}, '
                             f'H, W), got {tuple(fine_logits.shape)}')
        prob = fine_logits.softmax(dim=1)
        return torch.einsum('bdhw,d->bhw', prob,
                            self.bin_centers.to(prob.dtype))

    def predict_depth_map(self, coarse_logits: Tensor,
                          img_size: Sequence[int]) -> Tensor:
        """Depth map at image resolution: the expected depth of the fine
        distribution (at the output stride), resampled bilinearly to the
        image grid when ``out_stride > 1``.

        Args:
            coarse_logits: ``(B, D_c, h, w)``.
            img_size: ``(H, W)``.

        Returns:
            ``(B, H, W)`` metres, inside ``depth_range``.
        """
        with autocast_disabled(coarse_logits.device):
            depth = self.expected_depth(
                self.fine_logits(at_least_float32(coarse_logits), img_size))
        return self._to_image_grid(depth, img_size)

    def predict_depth_and_spread(
            self, coarse_logits: Tensor,
            img_size: Sequence[int]) -> Tuple[Tensor, Tensor]:
        """:meth:`predict_depth_map` and the standard deviation of the fine
        distribution (how sure the network is of that depth), both at
        image resolution.

        Args:
            coarse_logits: ``(B, D_c, h, w)``.
            img_size: ``(H, W)``.

        Returns:
            tuple: ``(B, H, W)`` expected depth and ``(B, H, W)`` standard
            deviation, metres.
        """
        with autocast_disabled(coarse_logits.device):
            prob = self.fine_logits(at_least_float32(coarse_logits),
                                    img_size).softmax(dim=1)
            centers = self.bin_centers.to(prob.dtype)
            depth = torch.einsum('bdhw,d->bhw', prob, centers)
            second = torch.einsum('bdhw,d->bhw', prob, centers.square())
            spread = (second - depth.square()).clamp_min(0).sqrt()
        return (self._to_image_grid(depth, img_size),
                self._to_image_grid(spread, img_size))

    def _to_image_grid(self, value: Tensor, img_size: Sequence[int]) -> Tensor:
        """``(B, H_o, W_o)`` at the output stride -> ``(B, H, W)``."""
        img_h, img_w = int(img_size[0]), int(img_size[1])
        return resample_feature_map(
            value.unsqueeze(1), (img_h, img_w), self.out_stride, 1).squeeze(1)

    def loss(self, coarse_logits: Tensor, batch_data_samples: Sequence,
             img_hw: Tuple[int, int]) -> Dict[str, Tensor]:
        """Depth loss against the samples' LiDAR depth maps.

        Args:
            coarse_logits: ``(B, D_c, h, w)``.
            batch_data_samples: ``Det3DDataSample`` list with
                ``gt_depth_map`` and ``gt_fg_mask`` ``(H_i, W_i)`` (see
                ``PackDfMInputs``).
            img_hw: ``(H, W)`` of the padded batch input; the maps are
                zero-padded to it as the images are.

        Returns:
            ``dict(loss_depth=scalar)``.
        """
        depth_map = stack_pixel_maps(batch_data_samples, 'gt_depth_map',
                                     img_hw)
        fg_mask = stack_pixel_maps(batch_data_samples, 'gt_fg_mask',
                                   img_hw).bool()
        return self.loss_by_feat(coarse_logits, depth_map, fg_mask)

    def loss_by_feat(self, coarse_logits: Tensor, depth_map: Tensor,
                     fg_mask: Optional[Tensor]) -> Dict[str, Tensor]:
        """Depth loss of the fine distribution against the LiDAR depth map.

        Args:
            coarse_logits: ``(B, D_c, h, w)``.
            depth_map: ``(B, H, W)`` metres at image resolution, 0 = none.
            fg_mask: ``(B, H, W)`` bool (inside a GT 2D box) or ``None``.

        Returns:
            ``dict(loss_depth=scalar)``.
        """
        if self.loss_depth is None:
            raise ValueError('DfMDepthHead was built without loss_depth')
        if depth_map.dim() != 3:
            raise ValueError('depth_map: expected (B, H, W), got '
                             f'{tuple(depth_map.shape)}')
        depth_map, fg_mask = downsample_depth_map(depth_map, fg_mask,
                                                  self.out_stride)
        # the fine logits are the largest tensors of the model (D_f bins at
        # the output stride): with_cp recomputes them in the backward pass
        loss = maybe_checkpoint(
            self._fine_loss,
            coarse_logits,
            depth_map,
            fg_mask,
            enabled=self.with_cp)
        return dict(loss_depth=loss)

    def _fine_loss(self, coarse_logits: Tensor, depth_map: Tensor,
                   fg_mask: Optional[Tensor]) -> Tensor:
        with autocast_disabled(coarse_logits.device):
            coarse_logits = at_least_float32(coarse_logits)
            valid = self.loss_depth.valid_pixels(depth_map)
            if not valid.any():
                return coarse_logits.sum() * 0.0
            # only the LiDAR pixels: the dense fine logits (D_f bins at the
            # output stride) would be the largest tensors of the model
            return self.loss_depth.pixel_loss(
                self.fine_logits_at(coarse_logits, valid), depth_map[valid],
                None if fg_mask is None else fg_mask[valid])

    def fine_logits_at(self, coarse_logits: Tensor, pixels: Tensor) -> Tensor:
        """:meth:`fine_logits` at some output pixels only.

        Args:
            coarse_logits: ``(B, D_c, h, w)``.
            pixels: ``(B, H_o, W_o)`` bool, the output-stride pixels wanted.

        Returns:
            ``(P, D_f)`` logits of the ``P`` True pixels in row-major
            ``(b, y, x)`` order (as ``fine_logits(...)[b, :, y, x]``, the
            same bilinear weights and bin interpolation per pixel).
        """
        batch, _, height, width = coarse_logits.shape
        owner, ys, xs = pixels.nonzero(as_tuple=True)
        counts = pixels.flatten(1).sum(dim=1)
        starts = counts.cumsum(0) - counts
        rank = torch.arange(owner.numel(), device=owner.device) - starts[owner]
        dtype = coarse_logits.dtype
        xs, ys = xs.to(dtype), ys.to(dtype)
        if self.fine_upsample == 'align_corners':
            # F.interpolate(align_corners=True): the corners of the output
            # grid are the coarse grid's
            out_h, out_w = pixels.shape[-2:]
            self._check_align_corners_size((height, width), (out_h, out_w))
            grid_x = 2 * xs / max(out_w - 1, 1) - 1
            grid_y = 2 * ys / max(out_h - 1, 1) - 1
        else:
            # resample_feature_map's grid
            ratio = self.out_stride / self.feat_stride
            grid_x = 2 * (xs * ratio) / max(width - 1, 1) - 1
            grid_y = 2 * (ys * ratio) / max(height - 1, 1) - 1
        # at the wanted pixels of each sample (padded to the largest count)
        grid = coarse_logits.new_zeros(batch, 1, int(counts.max()), 2)
        grid[owner, 0, rank] = torch.stack([grid_x, grid_y], dim=-1)
        sampled = F.grid_sample(
            coarse_logits,
            grid,
            mode='bilinear',
            padding_mode='border',
            align_corners=True)  # (B, D_c, 1, P_max)
        rows = sampled[:, :, 0].permute(0, 2, 1)[owner, rank]  # (P, D_c)
        return interpolate_depth_bins(rows.T.unsqueeze(0), self.num_bins)[0].T
