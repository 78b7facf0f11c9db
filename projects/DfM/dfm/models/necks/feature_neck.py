"""SPP + U-Net feature neck of DfM (appendix "Network Architecture").

Layout (as in DSGN/LIGA-Stereo, which DfM follows), for the default
``in_channels=(3, 64, 128, 128, 128)`` (the image, then the four
:class:`DfMResNet` stages at strides 2, 4, 4, 4):

- SPP: the last stage is average-pooled over 64/32/16/8-pixel cells of the
  stride-4 map (256/128/64/32 image pixels), each branch a 1x1 conv to 32
  channels, resampled back to the stride-4 grid and concatenated with the
  three stride-4 stages: ``128 * 3 + 32 * 4 = 512`` channels.
- Geometric feature: a small U-Net upsamples the concatenation to the full
  resolution (stride 4 -> 2 -> 1, skip connections from stage 1 and the
  image), then 3x3 conv + 1x1 conv to 32 channels: ``geo_full`` at stride 1.
  ``geo`` is ``geo_full`` at every 4th pixel, the stride-4 map the cost
  volume is built on (DSGN's cost volume samples its full-resolution feature
  the same way).
- Semantic feature: two 3x3 convs on the concatenation, 32 channels at
  stride 4 (``sem``), used for lifting.
- Semantic pyramid (optional, for the auxiliary ATSS head): mmdet's ``FPN``
  on ``sem`` with four stride-2 extra convs: 5 levels at strides
  4, 8, 16, 32, 64, i.e. ATSS anchors of 8 * stride = 32 ... 512 pixels as in
  the paper (``octave_base_scale=8``).

Stride alignment (``docs/conventions.md``): pixel ``j`` of every output of
stride ``s`` is centred on image coordinate ``s * j``, for any input size
(``ceil`` sizes, see :class:`DfMResNet`). The resampling here keeps that
exactly: :func:`upsample2x_aligned` samples the coarse map at ``i / 2`` and
:func:`spp_upsample_aligned` at the centres of the pooling cells. No input
size divisibility is required; the data pipeline's padding to multiples of
32 keeps every pyramid level's last row/column inside the image.

The DfM release (LIGA-Stereo's neck) resamples differently, which its
weights were trained with: ``spp_mode='floor_align_corners'`` pools over
whole cells only (``avg_pool2d`` floor mode: the rows/columns past the last
whole cell are not seen) and upsamples with ``F.interpolate(bilinear,
align_corners=True)`` from the first to the last pooled value;
``upsample_mode='half_pixel'`` upsamples x2 with ``F.interpolate(
scale_factor=2, bilinear, align_corners=False)`` (sizes must double
exactly); ``up_norm_cfg=dict(type='BN')`` gives the U-Net convs their
BatchNorm.
"""
from typing import Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from mmcv.cnn import ConvModule
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import Tensor, nn

SPP_MODES = ('aligned', 'floor_align_corners')
UPSAMPLE_MODES = ('aligned', 'half_pixel')


def upsample2x_aligned(x: Tensor, size: Tuple[int, int]) -> Tensor:
    """Bilinear x2 upsampling that keeps ``pixel j -> stride * j``.

    Output pixel ``i`` (stride ``s``) takes the coarse map (stride ``2s``) at
    fractional pixel ``i / 2``; past the last coarse pixel the border is
    replicated.

    Args:
        x (Tensor): Coarse map, shape (B, C, h, w).
        size (tuple[int, int]): Output (H, W), each ``2n - 1`` or ``2n`` for
            the coarse size ``n``.

    Returns:
        Tensor: Shape (B, C, H, W).
    """
    h, w = x.shape[-2:]
    out_h, out_w = size
    if out_h not in (2 * h - 1, 2 * h) or out_w not in (2 * w - 1, 2 * w):
        raise ValueError(f'upsample2x_aligned: output size {tuple(size)} is '
                         f'not (2n - 1 or 2n) of the input size {(h, w)}')
    x = F.interpolate(
        x, size=(2 * h - 1, 2 * w - 1), mode='bilinear', align_corners=True)
    return F.pad(
        x, (0, out_w - (2 * w - 1), 0, out_h - (2 * h - 1)), mode='replicate')


def _cell_coords(size: int, cell: int, device: torch.device,
                 dtype: torch.dtype) -> Tensor:
    """Fractional cell index, along one axis, of each of ``size`` pixels.

    Cells of ``cell`` pixels tile the axis from pixel 0 (the last one may be
    shorter, as ``avg_pool2d(ceil_mode=True)`` makes it); cell ``c`` is
    centred on the midpoint of its pixels. Pixels between two centres are
    interpolated linearly, pixels outside the first/last centre clamped.
    """
    num_cells = -(-size // cell)
    if num_cells == 1:
        return torch.zeros(size, device=device, dtype=dtype)
    starts = torch.arange(num_cells, device=device) * cell
    ends = torch.clamp(starts + cell, max=size) - 1
    centres = (starts + ends).to(dtype) / 2
    pixels = torch.arange(size, device=device, dtype=dtype)
    left = torch.searchsorted(centres, pixels, right=True) - 1
    left = left.clamp(0, num_cells - 2)
    frac = (pixels - centres[left]) / (centres[left + 1] - centres[left])
    return (left + frac).clamp(0, num_cells - 1)


def _lerp_along(x: Tensor, dim: int, coords: Tensor) -> Tensor:
    """Sample ``x`` along ``dim`` at fractional indices ``coords`` (1D)."""
    low = coords.floor().long()
    high = torch.clamp(low + 1, max=x.shape[dim] - 1)
    shape = [1] * x.dim()
    shape[dim] = -1
    weight = (coords - low).view(shape).to(x.dtype)
    return (x.index_select(dim, low) * (1 - weight) +
            x.index_select(dim, high) * weight)


def spp_upsample_aligned(pooled: Tensor, size: Tuple[int, int],
                         cell: Tuple[int, int]) -> Tensor:
    """Resample an ``avg_pool2d(cell, cell, ceil_mode=True)`` map back.

    Each pooled value sits at the centre of its cell; the output grid (the
    one that was pooled) is interpolated bilinearly between the centres.

    Args:
        pooled (Tensor): Pooled map, shape (B, C, ceil(H / ch), ceil(W / cw)).
        size (tuple[int, int]): The pooled grid's (H, W).
        cell (tuple[int, int]): The cell size (ch, cw) in pixels.

    Returns:
        Tensor: Shape (B, C, H, W).
    """
    expected = tuple(-(-n // c) for n, c in zip(size, cell))
    if tuple(pooled.shape[-2:]) != expected:
        raise ValueError(f'spp_upsample_aligned: pooled size '
                         f'{tuple(pooled.shape[-2:])} does not match size '
                         f'{tuple(size)} with cells {tuple(cell)}: expected '
                         f'{expected}')
    dtype = torch.float64 if pooled.dtype == torch.float64 else torch.float32
    rows = _cell_coords(size[0], cell[0], pooled.device, dtype)
    cols = _cell_coords(size[1], cell[1], pooled.device, dtype)
    return _lerp_along(_lerp_along(pooled, 2, rows), 3, cols)


@MODELS.register_module()
class DfMFeatureNeck(BaseModule):
    """SPP + U-Net neck: geometric and semantic features (and a pyramid).

    Args:
        in_channels (Sequence[int]): Channels of the five inputs: the image
            (stride 1), stage 1 (stride 2) and stages 2-4 (stride 4).
            Defaults to (3, 64, 128, 128, 128).
        spp_channels (int): Channels of each SPP branch. Defaults to 32.
        spp_cells (Sequence[int]): SPP cell sizes in stride-4 pixels.
            Defaults to (64, 32, 16, 8).
        up_channels (Sequence[int]): U-Net widths at strides 2 and 1.
            Defaults to (64, 32).
        geo_channels (Sequence[int]): Widths of the 3x3 and the final 1x1
            conv of the geometric feature. Defaults to (32, 32).
        sem_channels (Sequence[int]): Widths of the two 3x3 convs of the
            semantic feature. Defaults to (128, 32).
        pyramid_cfg (dict, optional): Config of the semantic pyramid (an
            mmdet ``FPN``; ``in_channels`` is set to ``[sem_channels[-1]]``).
            None: no pyramid (no 2D head). Defaults to 5 levels of 64
            channels at strides 4..64.
        norm_cfg (dict): Normalization of the conv layers. Defaults to
            GroupNorm with 32 groups (as LIGA-Stereo's neck).
        spp_norm_cfg (dict, optional): Normalization of the SPP branches'
            1x1 convs. Defaults to None (conv with bias): the coarsest cells
            leave 1-2 pooled pixels per image, where GroupNorm's per-sample
            statistics make the branch output constant and BatchNorm fails
            at batch size 1.
        up_norm_cfg (dict, optional): Normalization of the U-Net's
            ``up_convs`` and ``skip_convs``. Defaults to None (``norm_cfg``).
        spp_mode (str): SPP pooling and resampling. ``'aligned'``:
            ``avg_pool2d(ceil_mode=True)`` (every pixel counted) and
            :func:`spp_upsample_aligned` (pooled values at their cells'
            centres). ``'floor_align_corners'``: ``avg_pool2d`` in floor mode
            and ``F.interpolate(bilinear, align_corners=True)``. In both the
            cell is clamped to the map size. Defaults to ``'aligned'``.
        upsample_mode (str): U-Net x2 upsampling. ``'aligned'``:
            :func:`upsample2x_aligned` (sizes ``2n - 1`` or ``2n``).
            ``'half_pixel'``: ``F.interpolate(scale_factor=2, bilinear,
            align_corners=False)`` (sizes exactly ``2n``). Defaults to
            ``'aligned'``.
        init_cfg (dict, optional): mmengine init config. Defaults to None.
    """

    #: The keys :meth:`forward` can compute.
    OUTPUTS = ('geo', 'geo_full', 'sem', 'sem_pyramid')

    def __init__(self,
                 in_channels: Sequence[int] = (3, 64, 128, 128, 128),
                 spp_channels: int = 32,
                 spp_cells: Sequence[int] = (64, 32, 16, 8),
                 up_channels: Sequence[int] = (64, 32),
                 geo_channels: Sequence[int] = (32, 32),
                 sem_channels: Sequence[int] = (128, 32),
                 pyramid_cfg: Optional[dict] = dict(
                     type='mmdet.FPN',
                     out_channels=64,
                     num_outs=5,
                     start_level=0,
                     add_extra_convs='on_output'),
                 norm_cfg: dict = dict(
                     type='GN', num_groups=32, requires_grad=True),
                 spp_norm_cfg: Optional[dict] = None,
                 up_norm_cfg: Optional[dict] = None,
                 spp_mode: str = 'aligned',
                 upsample_mode: str = 'aligned',
                 init_cfg: Optional[dict] = None) -> None:
        super().__init__(init_cfg=init_cfg)
        if spp_mode not in SPP_MODES:
            raise ValueError(
                f'spp_mode must be one of {SPP_MODES}, got {spp_mode!r}')
        if upsample_mode not in UPSAMPLE_MODES:
            raise ValueError(f'upsample_mode must be one of {UPSAMPLE_MODES}'
                             f', got {upsample_mode!r}')
        if len(in_channels) != 5:
            raise ValueError(
                'in_channels must list the image and four backbone stages '
                f'(strides 1, 2, 4, 4, 4), got {tuple(in_channels)}')
        if len(up_channels) != 2 or len(geo_channels) != 2 or len(
                sem_channels) != 2:
            raise ValueError('up_channels, geo_channels and sem_channels '
                             'each need two widths')
        self.in_channels = tuple(in_channels)
        self.spp_cells = tuple(spp_cells)
        self.geo_channels = tuple(geo_channels)
        self.sem_channels = tuple(sem_channels)
        self.spp_mode = spp_mode
        self.upsample_mode = upsample_mode
        if up_norm_cfg is None:
            up_norm_cfg = norm_cfg

        def conv(cin: int,
                 cout: int,
                 kernel: int,
                 act: bool,
                 norm: Optional[dict] = norm_cfg) -> ConvModule:
            return ConvModule(
                cin,
                cout,
                kernel,
                padding=kernel // 2,
                norm_cfg=norm,
                act_cfg=dict(type='ReLU') if act else None)

        self.spp_branches = nn.ModuleList(
            conv(in_channels[-1], spp_channels, 1, True, spp_norm_cfg)
            for _ in spp_cells)
        concat_channels = sum(in_channels[2:]) + spp_channels * len(spp_cells)
        self.concat_channels = concat_channels
        self.up_convs = nn.ModuleList([
            conv(concat_channels, up_channels[0], 3, False, up_norm_cfg),
            conv(up_channels[0], up_channels[1], 3, False, up_norm_cfg)
        ])
        self.skip_convs = nn.ModuleList([
            conv(in_channels[1], up_channels[0], 3, False, up_norm_cfg),
            conv(in_channels[0], up_channels[1], 3, False, up_norm_cfg)
        ])
        self.geo_head = nn.Sequential(
            conv(up_channels[1], geo_channels[0], 3, True),
            nn.Conv2d(geo_channels[0], geo_channels[1], 1, bias=False))
        self.sem_head = nn.Sequential(
            conv(concat_channels, sem_channels[0], 3, True),
            conv(sem_channels[0], sem_channels[1], 3, True))
        self.sem_pyramid = None
        if pyramid_cfg is not None:
            pyramid_cfg = dict(pyramid_cfg)
            given = pyramid_cfg.pop('in_channels', [sem_channels[-1]])
            if list(given) != [sem_channels[-1]]:
                raise ValueError(
                    f'pyramid_cfg.in_channels {given} must be '
                    f'[sem_channels[-1]] = [{sem_channels[-1]}] (or unset)')
            self.sem_pyramid = MODELS.build(
                dict(pyramid_cfg, in_channels=[sem_channels[-1]]))

    def _check_inputs(self, feats: Sequence[Tensor]) -> None:
        if len(feats) != len(self.in_channels):
            raise ValueError(
                f'DfMFeatureNeck expects {len(self.in_channels)} inputs '
                f'[img, *DfMResNet(img)], got {len(feats)}')
        for i, (feat, channels) in enumerate(zip(feats, self.in_channels)):
            if feat.dim() != 4 or feat.shape[1] != channels or (
                    feat.shape[0] != feats[0].shape[0]):
                raise ValueError(
                    f'DfMFeatureNeck: feats[{i}] has shape '
                    f'{tuple(feat.shape)}, expected (B={feats[0].shape[0]}, '
                    f'{channels}, h, w)')
        stride4 = feats[2].shape[-2:]
        if any(f.shape[-2:] != stride4 for f in feats[3:]):
            raise ValueError('DfMFeatureNeck: feats[2:] must share one '
                             'stride-4 size, got '
                             f'{[tuple(f.shape[-2:]) for f in feats[2:]]}')
        exact = self.upsample_mode == 'half_pixel'
        for fine, coarse in ((1, 2), (0, 1)):
            for n_fine, n_coarse in zip(feats[fine].shape[-2:],
                                        feats[coarse].shape[-2:]):
                allowed = (2 * n_coarse, ) if exact else (2 * n_coarse - 1,
                                                          2 * n_coarse)
                if n_fine not in allowed:
                    raise ValueError(
                        f'DfMFeatureNeck: feats[{fine}] size '
                        f'{tuple(feats[fine].shape[-2:])} is not twice '
                        f'feats[{coarse}] size '
                        f'{tuple(feats[coarse].shape[-2:])} ' +
                        ('(exactly, upsample_mode=half_pixel: pad the input '
                         'to a multiple of 4)' if exact else '(ceil halving)'))

    def _check_outputs(self, outputs: Optional[Sequence[str]],
                       semantic_index: Optional[Tensor],
                       batch: int) -> Tuple[set, Optional[Tensor]]:
        available = [
            key for key in self.OUTPUTS
            if key != 'sem_pyramid' or self.sem_pyramid is not None
        ]
        if outputs is None:
            outputs = available
        if isinstance(outputs, str) or not set(outputs) <= set(available):
            raise ValueError(
                f'DfMFeatureNeck: outputs must be a subset of {available} '
                f'(sem_pyramid needs pyramid_cfg), got {outputs!r}')
        if semantic_index is not None:
            index = torch.as_tensor(semantic_index)
            if (index.dim() != 1 or index.is_floating_point()
                    or index.dtype == torch.bool or len(index) == 0
                    or int(index.min()) < 0 or int(index.max()) >= batch):
                raise ValueError(
                    'DfMFeatureNeck: semantic_index must be a non-empty 1D '
                    f'integer index into the batch of {batch}, got '
                    f'{semantic_index!r}')
            semantic_index = index.to(torch.long)
        return set(outputs), semantic_index

    def _spp(self, last: Tensor) -> List[Tensor]:
        """SPP branches on the last stage (B, C4, h, w): a list of
        (B, spp_channels, h, w) maps, one per cell size in order."""
        size = tuple(last.shape[-2:])
        spp = []
        for cell, branch in zip(self.spp_cells, self.spp_branches):
            kernel = (min(cell, size[0]), min(cell, size[1]))
            if self.spp_mode == 'aligned':
                pooled = F.avg_pool2d(last, kernel, kernel, ceil_mode=True)
                spp.append(spp_upsample_aligned(branch(pooled), size, kernel))
            else:
                pooled = F.avg_pool2d(last, kernel, kernel)
                spp.append(
                    F.interpolate(
                        branch(pooled),
                        size,
                        mode='bilinear',
                        align_corners=True))
        return spp

    def _upsample2x(self, x: Tensor, size: Sequence[int]) -> Tensor:
        """x2 upsampling of the U-Net (B, C, h, w) -> (B, C, *size)."""
        if self.upsample_mode == 'aligned':
            return upsample2x_aligned(x, tuple(size))
        return F.interpolate(
            x, scale_factor=2.0, mode='bilinear', align_corners=False)

    def forward(self,
                feats: Sequence[Tensor],
                outputs: Optional[Sequence[str]] = None,
                semantic_index: Optional[Tensor] = None) -> Dict[str, object]:
        """Compute the features.

        Args:
            feats (Sequence[Tensor]): ``[img, *DfMResNet(img)]``: the image
                (B, 3, H, W), stage 1 (B, C1, ceil(H/2), ceil(W/2)) and
                stages 2-4 (B, Ci, h, w) with ``h, w = ceil(H/4), ceil(W/4)``.
            outputs (Sequence[str], optional): The keys to compute, a subset
                of :attr:`OUTPUTS` (``sem_pyramid`` only with a pyramid).
                Branches no requested key needs are not run; without
                ``geo_full`` the geometric head's final 1x1 conv runs on the
                stride-4 pixels only (the same values: a 1x1 conv commutes
                with the subsampling) and the full-resolution map is not
                kept. None: all keys the neck has.
            semantic_index (Tensor, optional): (K,) batch indices of the
                samples ``sem`` and ``sem_pyramid`` are computed for, in this
                order (e.g. the current frames of a multi-frame batch: the
                semantic branch is per sample, so the values equal those of
                the whole batch at these indices). None: all B samples.

        Returns:
            dict: The requested keys: ``geo`` (B, 32, h, w), ``geo_full``
            (B, 32, H, W), ``sem`` (K, 32, h, w) and ``sem_pyramid``: a
            tuple of 5 maps (K, 64, ceil(h / 2**l), ceil(w / 2**l)), l =
            0..4 (strides 4..64); K = B without ``semantic_index``. Channel
            counts as configured.
        """
        self._check_inputs(feats)
        outputs, semantic_index = self._check_outputs(outputs, semantic_index,
                                                      feats[0].shape[0])
        img, stage1 = feats[0], feats[1]
        concat = torch.cat([*feats[2:], *self._spp(feats[-1])], dim=1)

        outs = {}
        if outputs & {'geo', 'geo_full'}:
            x = self.up_convs[0](concat)
            x = F.relu(
                self._upsample2x(x, stage1.shape[-2:]) +
                self.skip_convs[0](stage1))
            x = self.up_convs[1](x)
            x = F.relu(
                self._upsample2x(x, img.shape[-2:]) + self.skip_convs[1](img))
            hidden, last_conv = self.geo_head
            if 'geo_full' in outputs:
                outs['geo_full'] = last_conv(hidden(x))
                if 'geo' in outputs:
                    outs['geo'] = outs['geo_full'][:, :, ::4, ::4].contiguous()
            else:
                outs['geo'] = last_conv(hidden(x)[:, :, ::4, ::4].contiguous())
        if outputs & {'sem', 'sem_pyramid'}:
            if semantic_index is not None:
                concat = concat.index_select(0,
                                             semantic_index.to(concat.device))
            sem = self.sem_head(concat)
            if 'sem' in outputs:
                outs['sem'] = sem
            if 'sem_pyramid' in outputs:
                outs['sem_pyramid'] = tuple(self.sem_pyramid((sem, )))
        return outs
