"""Temporal plane-sweep cost volume (DfM paper Sec. 4.2).

For every current feature pixel and every candidate depth, the 3D point is
reprojected into each preceding frame (``dfm.geometry.pixel_transform`` and
``dfm.geometry.reprojection.sweep_grid_planar``, canonical space: the
per-frame ``cam2img`` already carry the image augmentation, see
``docs/conventions.md``) and the preceding features are gathered there with
one ``F.grid_sample`` over all samples, frames and depths, reading the planar
grid through a strided view (no interleaving copy).

The stereo volume is ``concat(current features broadcast along D, warped
preceding features)``. Its current half is constant along D, so
:meth:`TemporalCostVolume.warp` returns the warped half alone and
:class:`SplitConv3d` is a first 3D convolution that consumes the two halves
without materializing the D-fold copy (exactly equal to a ``Conv3d`` over the
concatenation).
"""
from typing import Optional, Sequence, Tuple, Union

import numpy as np
import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import Tensor

from ...geometry import depth_bin_centers, pixel_transform, sweep_grid_planar
from ..precision import autocast_disabled

MatrixInput = Union[Tensor, Sequence]
ShapeInput = Union[Sequence[int], Sequence[Sequence[int]]]


def _stack_matrices(mats: MatrixInput, name: str, batch_size: int,
                    num_mats: int, device: torch.device) -> Tensor:
    """``(B, n, 4, 4)`` float64 tensor from a tensor or a per-sample list of
    ``(n, 4, 4)`` arrays / lists of ``(4, 4)`` arrays."""
    if isinstance(mats, Tensor):
        out = mats
    else:
        if len(mats) != batch_size:
            raise ValueError(f'{name}: expected {batch_size} per-sample '
                             f'entries (batch size), got {len(mats)}')
        out = torch.stack([
            m.detach().double() if isinstance(m, Tensor) else torch.as_tensor(
                np.asarray(m, dtype=np.float64)) for m in mats
        ])
    if tuple(out.shape) != (batch_size, num_mats, 4, 4):
        raise ValueError(f'{name}: expected shape ({batch_size}, {num_mats}, '
                         f'4, 4) (batch, frames), got {tuple(out.shape)}')
    return out.to(device=device, dtype=torch.float64)


@MODELS.register_module()
class TemporalCostVolume(BaseModule):
    """Plane-sweep cost volume between the current and preceding frames.

    With ``N > 1`` preceding frames, the warped features are averaged over
    the frames in which the point is valid (zero where it is valid in none)
    and the validity mask is "valid in any frame". A per-frame
    ``frame_valid`` (e.g. the dataset's ``pose_valid``: False for an
    identity placeholder of an unknown pose) removes a frame from the
    average at every depth.

    Args:
        depth_cfg: candidate depths ``dict(min, max, num_bins)`` in metres,
            uniform centres from ``dfm.geometry.depth_bin_centers`` (the
            function the depth head and depth targets use). The paper's
            volume: ``dict(min=2.0, max=59.6, num_bins=72)``.
        stride: image pixels per volume pixel (volume pixel ``j`` is
            centred on image coordinate ``stride * j``).
        source_stride: image pixels per pixel of the preceding-frame
            feature maps that are sampled (a divisor of ``stride``; default
            ``stride``). ``1`` is the paper's matching: the preceding
            features are read bilinearly from the full-resolution map at the
            reprojected sub-pixel position, while the volume itself stays at
            ``stride``. The sampled maps then have ``stride / source_stride``
            times the volume's size (``(H, W)`` for a ``ceil(H / stride)``
            volume).
        eps: reprojected depths ``<= eps`` (behind the preceding camera) are
            invalid.
        init_cfg: mmengine init config (the module has no parameters).
    """

    def __init__(self,
                 depth_cfg: dict = dict(min=2.0, max=59.6, num_bins=72),
                 stride: int = 4,
                 source_stride: Optional[int] = None,
                 eps: float = 1e-6,
                 init_cfg: Optional[dict] = None) -> None:
        super().__init__(init_cfg=init_cfg)
        if set(depth_cfg) != {'min', 'max', 'num_bins'}:
            raise ValueError('depth_cfg: expected keys min, max, num_bins, '
                             f'got {sorted(depth_cfg)}')
        if int(stride) != stride or stride < 1:
            raise ValueError(f'stride must be a positive integer, got '
                             f'{stride}')
        source_stride = stride if source_stride is None else source_stride
        if (int(source_stride) != source_stride or source_stride < 1
                or stride % source_stride):
            raise ValueError('source_stride must be a positive divisor of '
                             f'stride ({stride}), got {source_stride}')
        self.depth_cfg = dict(depth_cfg)
        self.stride = int(stride)
        self.source_stride = int(source_stride)
        self.eps = eps
        self.register_buffer(
            'depths',
            depth_bin_centers(depth_cfg['min'], depth_cfg['max'],
                              depth_cfg['num_bins']),
            persistent=False)

    @property
    def num_depths(self) -> int:
        """Number of candidate depths D."""
        return self.depths.numel()

    def forward(self,
                cur_feats: Tensor,
                prev_feats: Tensor,
                cam2img: MatrixInput,
                cur2prev: MatrixInput,
                img_shape: Optional[ShapeInput] = None,
                frame_valid: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """Stereo volume and its validity.

        Args:
            cur_feats: ``(B, C, h, w)`` current-frame features.
            prev_feats: ``(B, N, C, h_s, w_s)`` preceding-frame features at
                ``source_stride`` (``(h, w)`` when it equals ``stride``).
            cam2img: ``(B, N+1, 4, 4)`` per-frame projections (frame 0 is the
                current frame), a tensor or a per-sample list as the data
                pipeline gives it.
            cur2prev: ``(B, N, 4, 4)`` rigid current -> preceding camera
                transforms, tensor or per-sample list.
            img_shape: optional ``(H, W)`` of the un-padded image, one for
                all samples or one per sample; reprojections outside it are
                invalid. Defaults to the whole feature map.
            frame_valid: optional ``(B, N)`` bool; False leaves a frame out
                at every depth. Defaults to all frames.

        Returns:
            tuple: stereo volume ``(B, 2C, D, h, w)`` and validity
            ``(B, D, h, w)`` bool.
        """
        self._check_cur_feats(cur_feats, prev_feats)
        warped, valid = self.warp(prev_feats, cam2img, cur2prev, img_shape,
                                  frame_valid)
        return self.concat_volume(cur_feats, warped), valid

    def warp(self,
             prev_feats: Tensor,
             cam2img: MatrixInput,
             cur2prev: MatrixInput,
             img_shape: Optional[ShapeInput] = None,
             frame_valid: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """The warped half of the stereo volume, aggregated over frames.

        The current half is ``cur_feats`` itself (constant along D): feed
        ``(cur_feats, warped)`` to :class:`SplitConv3d` instead of building
        the concatenation. Arguments as in :meth:`forward`.

        Returns:
            tuple: warped features ``(B, C, D, h, w)`` (exactly 0 where
            invalid) and validity ``(B, D, h, w)`` bool.
        """
        warped, valid = self.warp_frames(prev_feats, cam2img, cur2prev,
                                         img_shape)
        if frame_valid is not None:
            expected = tuple(prev_feats.shape[:2])
            if tuple(frame_valid.shape) != expected:
                raise ValueError(f'frame_valid: expected {expected} (batch, '
                                 f'frames), got {tuple(frame_valid.shape)}')
            frame_valid = frame_valid.to(valid.device)
            valid = valid & frame_valid[:, :, None, None, None]
            # the warped features are already exactly 0 where the
            # reprojection is invalid: zero the left-out frames too
            warped = warped * frame_valid[:, :, None, None, None, None].to(
                warped.dtype)
        if warped.shape[1] == 1:
            return warped[:, 0], valid[:, 0]
        count = valid.sum(dim=1)  # (B, D, h, w)
        denom = count.clamp_min(1).to(warped.dtype).unsqueeze(1)
        return warped.sum(dim=1) / denom, count > 0

    def warp_frames(
            self,
            prev_feats: Tensor,
            cam2img: MatrixInput,
            cur2prev: MatrixInput,
            img_shape: Optional[ShapeInput] = None) -> Tuple[Tensor, Tensor]:
        """Warped features of every preceding frame, not aggregated.

        Arguments as in :meth:`forward`.

        Returns:
            tuple: ``(B, N, C, D, h, w)`` warped features (exactly 0 where
            invalid) and ``(B, N, D, h, w)`` bool validity.
        """
        if not isinstance(prev_feats, Tensor) or prev_feats.dim() != 5:
            raise ValueError('prev_feats: expected a (B, N, C, h, w) tensor, '
                             f'got {getattr(prev_feats, "shape", None)}')
        batch, num_prev, channels, src_h, src_w = prev_feats.shape
        if num_prev < 1:
            raise ValueError('prev_feats: at least one preceding frame needed')
        if src_h < 2 or src_w < 2:
            raise ValueError('prev_feats: feature maps must be at least 2x2, '
                             f'got {src_h}x{src_w}')
        height, width = self.volume_hw((src_h, src_w))
        device = prev_feats.device
        cam2img = _stack_matrices(cam2img, 'cam2img', batch, num_prev + 1,
                                  device)
        cur2prev = _stack_matrices(cur2prev, 'cur2prev', batch, num_prev,
                                   device)
        # volume pixels (stride) -> source pixels (source_stride)
        cur2prev_img = pixel_transform(cam2img[:, :1], cam2img[:, 1:],
                                       cur2prev, self.stride)  # (B, N, 4, 4)
        ratio = self.stride // self.source_stride
        if ratio > 1:
            cur2prev_img = cur2prev_img * cur2prev_img.new_tensor(
                [ratio, ratio, 1.0, 1.0])[:, None]
        valid_uv_max = self._valid_uv_max(img_shape, batch, src_h, src_w,
                                          device)
        # the grid and the gather run in float32 (float64 for float64
        # feats), also under mixed precision
        sample_dtype = (
            torch.float64
            if prev_feats.dtype == torch.float64 else torch.float32)
        num_depths = self.num_depths
        with autocast_disabled(device):
            grid, valid = sweep_grid_planar(
                cur2prev_img,
                self.depths.to(sample_dtype), (height, width), (src_h, src_w),
                eps=self.eps,
                valid_uv_max=valid_uv_max)  # (B, N, 2, D, h, w), (B, N, ...)
            # (B * N, D * h, w, 2) view of the planar grid: no interleaving
            # copy
            grid = grid.reshape(batch * num_prev, 2, num_depths * height,
                                width).permute(0, 2, 3, 1)
            warped = F.grid_sample(
                prev_feats.reshape(batch * num_prev, channels, src_h,
                                   src_w).to(sample_dtype),
                grid,
                mode='bilinear',
                padding_mode='zeros',
                align_corners=True)  # (B * N, C, D * h, w)
        warped = warped.view(batch, num_prev, channels, num_depths, height,
                             width).to(prev_feats.dtype)
        return warped, valid

    def volume_hw(self, source_hw: Sequence[int]) -> Tuple[int, int]:
        """``(h, w)`` of the volume over preceding maps of ``source_hw``
        at ``source_stride``: ``ceil(source_hw * source_stride / stride)``
        (pixel ``j`` of the volume is source pixel ``j * stride /
        source_stride``, as ``geo_full[..., ::4, ::4]`` is the stride-4
        ``geo`` of ``DfMFeatureNeck``)."""
        ratio = self.stride // self.source_stride
        return (-(-int(source_hw[0]) // ratio), -(-int(source_hw[1]) // ratio))

    def mono_volume(self, cur_feats: Tensor) -> Tensor:
        """Monocular volume: the current features along the D candidates.

        Args:
            cur_feats: ``(B, C, h, w)``.

        Returns:
            ``(B, C, D, h, w)`` broadcast view (no copy; a :class:`SplitConv3d`
            with ``warp_channels=0`` consumes ``cur_feats`` directly).
        """
        if not isinstance(cur_feats, Tensor) or cur_feats.dim() != 4:
            raise ValueError('cur_feats: expected a (B, C, h, w) tensor, got '
                             f'{getattr(cur_feats, "shape", None)}')
        batch, channels, height, width = cur_feats.shape
        return cur_feats.unsqueeze(2).expand(batch, channels, self.num_depths,
                                             height, width)

    def concat_volume(self, cur_feats: Tensor, warped: Tensor) -> Tensor:
        """``(B, 2C, D, h, w)`` concatenation of :meth:`mono_volume` and the
        ``(B, C, D, h, w)`` warped features (materialized)."""
        if warped.dim() != 5 or warped.shape[2] != self.num_depths:
            raise ValueError(f'warped: expected (B, C, {self.num_depths}, h, '
                             f'w), got {tuple(warped.shape)}')
        return torch.cat([self.mono_volume(cur_feats), warped], dim=1)

    def _check_cur_feats(self, cur_feats: Tensor, prev_feats: Tensor) -> None:
        if not isinstance(cur_feats, Tensor) or cur_feats.dim() != 4:
            raise ValueError('cur_feats: expected a (B, C, h, w) tensor, got '
                             f'{getattr(cur_feats, "shape", None)}')
        if not isinstance(prev_feats, Tensor) or prev_feats.dim() != 5:
            raise ValueError('prev_feats: expected a (B, N, C, h, w) tensor, '
                             f'got {getattr(prev_feats, "shape", None)}')
        cur_shape = tuple(cur_feats.shape)
        prev_shape = tuple(prev_feats.shape[:1] + prev_feats.shape[2:3]) + \
            self.volume_hw(prev_feats.shape[-2:])
        if cur_shape != prev_shape:
            raise ValueError(
                f'cur_feats {cur_shape} and prev_feats '
                f'{tuple(prev_feats.shape)} disagree: expected prev_feats '
                '(B, N, C, h_s, w_s) with the (B, C) of cur_feats and (h, w) '
                f'= ceil((h_s, w_s) * source_stride ({self.source_stride}) / '
                f'stride ({self.stride}))')

    def _valid_uv_max(self, img_shape: Optional[ShapeInput], batch: int,
                      height: int, width: int,
                      device: torch.device) -> Optional[Tensor]:
        """``(B, 1, 2)`` largest valid ``(u, v)`` in pixels of the
        ``height x width`` source maps (at ``source_stride``), or None for
        the whole map."""
        if img_shape is None:
            return None
        shapes = torch.as_tensor(img_shape, dtype=torch.float64, device=device)
        if tuple(shapes.shape) == (2, ):
            shapes = shapes.expand(batch, 2)
        if tuple(shapes.shape) != (batch, 2):
            raise ValueError('img_shape: expected (H, W) or one (H, W) per '
                             f'sample ({batch}), got shape '
                             f'{tuple(shapes.shape)}')
        stride = self.source_stride
        limit = shapes.new_tensor([height, width]) * stride
        if bool(((shapes < 1) | (shapes > limit)).any()):
            raise ValueError(
                f'img_shape {shapes.tolist()}: each (H, W) must be >= 1 and '
                f'covered by the {height}x{width} features at stride '
                f'{stride} (at most {limit.tolist()})')
        uv_max = torch.minimum((shapes.flip(-1) - 1) / stride,
                               shapes.new_tensor([width - 1, height - 1]))
        return uv_max[:, None]
