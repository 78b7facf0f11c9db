"""DfMFeatureNeck (SPP + U-Net) on DfMResNet, and mmdet's ATSSHead on its
semantic pyramid: output contract, stride alignment, gradients, batch
invariance, parameter counts and the auxiliary 2D loss."""
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from mmdet.structures import DetDataSample
from mmengine.config import Config
from mmengine.registry import DefaultScope
from mmengine.structures import InstanceData
from torch import nn

from dfm.models.backbones.dfm_resnet import DfMResNet
from dfm.models.necks import feature_neck
from dfm.models.necks.feature_neck import (DfMFeatureNeck,
                                           spp_upsample_aligned,
                                           upsample2x_aligned)

# The auxiliary 2D head of the paper config: mmdet's ATSSHead, one square
# anchor per position of 8 * stride = 32..512 pixels on the strides 4..64
# pyramid; focal 1.0 / GIoU 2.0 / centerness 1.0.
ATSS_HEAD = Config.fromfile(
    str(
        Path(__file__).resolve().parents[3] / 'configs' / '_base_' / 'models' /
        'dfm.py')).model.aux_2d_head


def _small_model() -> tuple:
    """A narrow ResNet-18 variant and its neck: the same code paths as the
    paper's configuration at a fraction of the cost (for backward passes)."""
    backbone = DfMResNet(depth=18, stage_channels=(32, 32, 32, 32))
    neck = DfMFeatureNeck(
        in_channels=(3, 32, 32, 32, 32),
        up_channels=(32, 32),
        sem_channels=(32, 32))
    return backbone, neck


#: Tolerance of the identity claims below (batch invariance, only what is
#: asked computed, flips), which run in float64: two kernels summing the
#: same K <= 5000 products (the widest 3x3 conv: 512 channels x 9) in a
#: different order differ by at most K * 2**-53 * sum|terms| ~ 1e-12 on
#: these O(1) activations; float32 (2**-24) would allow ~1e-4, which is
#: why a float32 comparison at 1e-6 failed on AVX2-only CPUs (oneDNN picks
#: other kernels per batch shape).
FLOAT64_ATOL = 1e-10


def _float64(*models: nn.Module) -> None:
    """Cast the models to float64 (inputs must be float64 too)."""
    for model in models:
        model.double()


def _ceil_div(n: int, d: int) -> int:
    return -(-n // d)


def _interp_axis(values: np.ndarray, axis: int, coords: np.ndarray,
                 knots: np.ndarray) -> np.ndarray:
    """Reference: ``np.interp`` of ``values`` (sampled at ``knots``) at
    ``coords`` along ``axis`` (clamped outside the knots)."""
    return np.apply_along_axis(lambda v: np.interp(coords, knots, v), axis,
                               values)


def _symmetrize_and_randomize(*models: nn.Module) -> None:
    """Left-right symmetric conv kernels, random norm parameters."""
    with torch.no_grad():
        for model in models:
            for m in model.modules():
                if isinstance(m, nn.Conv2d):
                    m.weight.copy_((m.weight + m.weight.flip(-1)) / 2)
                if isinstance(m, (nn.BatchNorm2d, nn.GroupNorm)):
                    m.weight.uniform_(0.5, 1.5)
                    m.bias.uniform_(-0.2, 0.2)
                if isinstance(m, nn.BatchNorm2d):
                    m.running_mean.uniform_(-0.2, 0.2)
                    m.running_var.uniform_(0.5, 2.0)


@pytest.mark.parametrize('size', [(9, 13), (10, 14), (1, 2)])
def test_upsample2x_aligned_matches_reference(size):
    torch.manual_seed(0)
    x = torch.randn(
        1,
        2,
        _ceil_div(size[0], 2),
        _ceil_div(size[1], 2),
        dtype=torch.float64)
    out = upsample2x_aligned(x, size)
    ref = x.numpy()
    for axis, n_out in ((2, size[0]), (3, size[1])):
        n_in = ref.shape[axis]
        ref = _interp_axis(ref, axis, np.arange(n_out) / 2, np.arange(n_in))
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-12)
    # output pixel 2k is exactly input pixel k (same image position)
    torch.testing.assert_close(out[..., ::2, ::2], x)
    with pytest.raises(ValueError, match='not \\(2n - 1 or 2n\\)'):
        upsample2x_aligned(x, (size[0] + 2, size[1]))


@pytest.mark.parametrize('cell', [(8, 8), (4, 16), (64, 64)])
def test_spp_upsample_aligned_matches_reference(cell):
    torch.manual_seed(0)
    x = torch.randn(1, 2, 17, 21, dtype=torch.float64)
    kernel = (min(cell[0], 17), min(cell[1], 21))
    pooled = F.avg_pool2d(x, kernel, kernel, ceil_mode=True)
    # ceil_mode's last, partial cell averages only the pixels it covers
    torch.testing.assert_close(
        pooled[..., -1, -1], x[..., (pooled.shape[2] - 1) * kernel[0]:,
                               (pooled.shape[3] - 1) * kernel[1]:].mean(
                                   (-2, -1)))
    out = spp_upsample_aligned(pooled, (17, 21), kernel)
    ref = pooled.numpy()
    for axis, (n, c) in zip((2, 3), zip((17, 21), kernel)):
        starts = np.arange(0, n, c)
        centres = (starts + np.minimum(starts + c, n) - 1) / 2
        ref = _interp_axis(ref, axis, np.arange(n, dtype=float), centres)
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-12)
    with pytest.raises(ValueError, match='pooled size'):
        spp_upsample_aligned(pooled, (40, 21), kernel)


@pytest.mark.parametrize('size', [(2, 64, 128), (1, 30, 61)])
def test_output_contract(size):
    batch, h, w = size
    backbone, neck = DfMResNet(), MODELS.build(dict(type='DfMFeatureNeck'))
    img = torch.randn(batch, 3, h, w)
    with torch.no_grad():
        outs = neck([img, *backbone(img)])
    h4, w4 = _ceil_div(h, 4), _ceil_div(w, 4)
    assert set(outs) == {'geo', 'geo_full', 'sem', 'sem_pyramid'}
    assert outs['geo'].shape == (batch, 32, h4, w4)
    assert outs['geo_full'].shape == (batch, 32, h, w)
    assert outs['sem'].shape == (batch, 32, h4, w4)
    torch.testing.assert_close(outs['geo'], outs['geo_full'][..., ::4, ::4])
    assert [tuple(p.shape) for p in outs['sem_pyramid']
            ] == [(batch, 64, _ceil_div(h4, 2**level), _ceil_div(w4, 2**level))
                  for level in range(5)]
    without = DfMFeatureNeck(pyramid_cfg=None)
    with torch.no_grad():
        assert 'sem_pyramid' not in without([img, *backbone(img)])


def test_parameter_counts():
    backbone, neck = DfMResNet(), DfMFeatureNeck()

    def conv_norm(cin, cout, k):
        return cin * cout * k * k + 2 * cout

    def conv_bias(cin, cout, k):
        return cin * cout * k * k + cout

    pyramid = conv_bias(32, 64, 1) + conv_bias(64, 64,
                                               3) + 4 * conv_bias(64, 64, 3)
    expected = (
        4 * conv_bias(128, 32, 1)  # SPP branches
        + conv_norm(512, 64, 3) + conv_norm(64, 32, 3)  # U-Net up
        + conv_norm(64, 64, 3) + conv_norm(3, 32, 3)  # U-Net skips
        + conv_norm(32, 32, 3) + 32 * 32  # geometric feature
        + conv_norm(512, 128, 3) + conv_norm(128, 32, 3)  # semantic
        + pyramid)
    n_backbone = sum(p.numel() for p in backbone.parameters())
    n_neck = sum(p.numel() for p in neck.parameters())
    n_pyramid = sum(p.numel() for p in neck.sem_pyramid.parameters())
    print(f'params: DfMResNet {n_backbone}, DfMFeatureNeck {n_neck} '
          f'(pyramid {n_pyramid}), total {n_backbone + n_neck}')
    assert neck.concat_channels == 128 * 3 + 32 * 4
    assert n_neck == expected and n_pyramid == pyramid
    assert n_backbone + n_neck == 4006720 + 1192032


@pytest.mark.numerics
@pytest.mark.parametrize('spp_cells,pyramid,width', [
    ((64, 32), True, 65),
    ((16, 8), False, 61),
])
def test_flip_equivariance_proves_centring(spp_cells, pyramid, width):
    """Symmetric kernels: every output commutes with the flip
    ``u -> W - 1 - u`` iff stride-s pixel j is centred on image pixel s*j
    (W = 4m + 1, and stride-4 widths that the SPP cells and, with the
    pyramid, the stride-2 convs tile symmetrically)."""
    torch.manual_seed(0)
    backbone = DfMResNet()
    neck = DfMFeatureNeck(
        spp_cells=spp_cells, **({} if pyramid else dict(pyramid_cfg=None)))
    _symmetrize_and_randomize(backbone, neck)
    backbone.eval()
    neck.eval()
    _float64(backbone, neck)
    img = torch.randn(1, 3, 12, width, dtype=torch.float64)
    with torch.no_grad():
        outs = neck([img, *backbone(img)])
        flipped = neck([img.flip(-1), *backbone(img.flip(-1))])
    for key in ('geo', 'geo_full', 'sem'):
        torch.testing.assert_close(
            outs[key].flip(-1), flipped[key], atol=FLOAT64_ATOL, rtol=0)
        assert outs[key].abs().mean() > 0.01
    for level, (out, out_flip) in enumerate(
            zip(outs.get('sem_pyramid', ()), flipped.get('sem_pyramid', ()))):
        torch.testing.assert_close(
            out.flip(-1), out_flip, atol=FLOAT64_ATOL, rtol=0)


def _shift_equivariance_error(neck: DfMFeatureNeck) -> float:
    """Max interior error of: shifting the image by 16 px (stage 1 by 8,
    stride-4 maps by 4) shifts each stride-s output by 16 / s. W = 4m + 1,
    so that the stride-2/4 sizes are 2n - 1 of the next coarser one."""
    torch.manual_seed(0)
    h, w, shift = 12, 253, 16
    feats = [
        torch.randn(
            1, c, _ceil_div(h, s), _ceil_div(w, s), dtype=torch.float64)
        for c, s in zip(neck.in_channels, (1, 2, 4, 4, 4))
    ]
    shifted = [
        torch.roll(f, shift // s, dims=-1)
        for f, s in zip(feats, (1, 2, 4, 4, 4))
    ]
    with torch.no_grad():
        outs, outs_shifted = neck(feats), neck(shifted)
    pairs = [(outs['geo_full'], outs_shifted['geo_full'], 1),
             (outs['geo'], outs_shifted['geo'], 4),
             (outs['sem'], outs_shifted['sem'], 4)]
    pairs += [(p, q, 4 * 2**level) for level, (p, q) in enumerate(
        zip(outs['sem_pyramid'][:3], outs_shifted['sem_pyramid'][:3]))]
    error = 0.0
    for out, out_shifted, stride in pairs:
        offset, margin = shift // stride, 64 // stride
        interior = slice(margin, _ceil_div(w, stride) - margin)
        shifted_back = out_shifted[..., offset:][..., interior]
        error = max(error, (shifted_back - out[..., interior]).abs().max())
    return float(error)


@pytest.mark.numerics
def test_shift_equivariance_of_neck(monkeypatch):
    """The neck resamples on the stride grid without any scale distortion
    (SPP cells of 2 and 1 stride-4 pixels so the shift tiles them; BN in
    eval mode, as GroupNorm's per-image statistics see the borders); a
    naive ``F.interpolate(align_corners=False)`` upsampling fails it."""
    neck = DfMFeatureNeck(spp_cells=(2, 1), norm_cfg=dict(type="BN"))
    neck.eval()
    _float64(neck)
    assert _shift_equivariance_error(neck) < FLOAT64_ATOL

    def naive(x, size):
        return F.interpolate(
            x, size=tuple(size), mode='bilinear', align_corners=False)

    monkeypatch.setattr(feature_neck, 'upsample2x_aligned', naive)
    assert _shift_equivariance_error(neck) > 1e-3


@pytest.mark.numerics
def test_batch_invariance_eval():
    torch.manual_seed(1)
    backbone, neck = DfMResNet(), DfMFeatureNeck()
    _symmetrize_and_randomize(backbone)
    backbone.eval()
    neck.eval()
    _float64(backbone, neck)
    img = torch.randn(3, 3, 16, 24, dtype=torch.float64)
    with torch.no_grad():
        batched = neck([img, *backbone(img)])
        single = [
            neck([img[i:i + 1], *backbone(img[i:i + 1])]) for i in range(3)
        ]
    for key in ('geo', 'geo_full', 'sem'):
        torch.testing.assert_close(
            batched[key],
            torch.cat([s[key] for s in single]),
            atol=FLOAT64_ATOL,
            rtol=0)
    for level, out in enumerate(batched['sem_pyramid']):
        torch.testing.assert_close(
            out,
            torch.cat([s['sem_pyramid'][level] for s in single]),
            atol=FLOAT64_ATOL,
            rtol=0)


def test_gradients_reach_every_parameter():
    backbone, neck = _small_model()
    backbone.train()
    neck.train()
    img = torch.randn(2, 3, 16, 24)
    outs = neck([img, *backbone(img)])
    loss = sum(outs[k].square().mean() for k in ('geo', 'geo_full', 'sem'))
    loss = loss + sum(p.square().mean() for p in outs['sem_pyramid'])
    loss.backward()
    for name, param in neck.named_parameters():
        assert param.grad is not None, name
        assert torch.isfinite(param.grad).all(), name
        assert param.grad.abs().sum() > 0, name
    assert backbone.conv1.weight.grad.abs().sum() > 0


@pytest.mark.numerics
def test_outputs_and_semantic_index_compute_only_what_is_asked():
    """The options skip work (checked on the modules' inputs) without
    changing values: the semantic branch runs on the indexed samples only,
    the geometric 1x1 conv on the stride-4 pixels only."""
    torch.manual_seed(2)
    backbone, neck = _small_model()
    backbone.eval()
    neck.eval()
    _float64(backbone, neck)
    seen = {}

    def record(name):

        def hook(module, args, output):
            seen.setdefault(name, []).append(tuple(args[0].shape))

        return hook

    neck.sem_head.register_forward_hook(record('sem'))
    neck.geo_head[1].register_forward_hook(record('geo_1x1'))
    img = torch.randn(4, 3, 20, 36, dtype=torch.float64)
    index = torch.tensor([2, 0])
    with torch.no_grad():
        feats = [img, *backbone(img)]
        full = neck(feats)
        seen.clear()
        part = neck(
            feats, outputs=['geo', 'sem', 'sem_pyramid'], semantic_index=index)
        concat = neck.concat_channels
        assert seen == {'sem': [(2, concat, 5, 9)], 'geo_1x1': [(4, 32, 5, 9)]}
        seen.clear()
        geo_only = neck(feats, outputs=('geo', ))
        sem_only = neck(feats, outputs=['sem'], semantic_index=[3])
        assert seen == {'geo_1x1': [(4, 32, 5, 9)], 'sem': [(1, concat, 5, 9)]}
    assert set(part) == {'geo', 'sem', 'sem_pyramid'}
    assert set(geo_only) == {'geo'} and set(sem_only) == {'sem'}
    # the semantic branch sees a batch of 2 (1) instead of 4 and the 1x1
    # conv fewer pixels: other kernels, the same values (float64)
    for geo in (part['geo'], geo_only['geo']):
        assert geo.is_contiguous()
        torch.testing.assert_close(geo, full['geo'], atol=FLOAT64_ATOL, rtol=0)
    torch.testing.assert_close(
        part['sem'], full['sem'][index], atol=FLOAT64_ATOL, rtol=0)
    torch.testing.assert_close(
        sem_only['sem'], full['sem'][3:], atol=FLOAT64_ATOL, rtol=0)
    assert len(part['sem_pyramid']) == 5
    for ours, ref in zip(part['sem_pyramid'], full['sem_pyramid']):
        torch.testing.assert_close(ours, ref[index], atol=FLOAT64_ATOL, rtol=0)

    for outputs in (['depth'], 'geo'):
        with pytest.raises(ValueError, match='outputs must be a subset'):
            neck(feats, outputs=outputs)
    without = DfMFeatureNeck(
        in_channels=(3, 32, 32, 32, 32),
        up_channels=(32, 32),
        sem_channels=(32, 32),
        pyramid_cfg=None)
    with pytest.raises(ValueError, match='sem_pyramid needs pyramid_cfg'):
        without(feats, outputs=['sem_pyramid'])
    for bad in ([4], [-1], torch.tensor([0.5]), torch.zeros(0).long(), [[0]],
                torch.tensor([True, False, True, False])):
        with pytest.raises(ValueError, match='semantic_index'):
            neck(feats, semantic_index=bad)


def test_bad_inputs():
    backbone, neck = DfMResNet(), DfMFeatureNeck()
    img = torch.randn(1, 3, 32, 48)
    with torch.no_grad():
        feats = [img, *backbone(img)]
    with pytest.raises(ValueError, match='expects 5 inputs'):
        neck(feats[1:])
    with pytest.raises(ValueError, match='feats\\[1\\] has shape'):
        neck([img, feats[2], *feats[2:]])
    with pytest.raises(ValueError, match='is not twice'):
        neck([torch.randn(1, 3, 40, 48), *feats[1:]])
    with pytest.raises(ValueError, match='share one stride-4 size'):
        neck([*feats[:4], feats[4][..., :-1]])
    with pytest.raises(ValueError, match='in_channels'):
        DfMFeatureNeck(in_channels=(64, 128, 128, 128))
    with pytest.raises(ValueError, match='pyramid_cfg.in_channels'):
        DfMFeatureNeck(
            pyramid_cfg=dict(
                type='mmdet.FPN',
                in_channels=[64],
                out_channels=64,
                num_outs=5))


def _data_samples(h: int, w: int) -> list:
    samples = []
    for boxes, labels in (([[4., 4., 36., 28.],
                            [30., 2., 62.,
                             30.]], [0, 2]), ([[10., 6., 50., 30.]], [1])):
        sample = DetDataSample(
            metainfo=dict(
                img_shape=(h, w), pad_shape=(h, w), batch_input_shape=(h, w)))
        sample.gt_instances = InstanceData(
            bboxes=torch.tensor(boxes), labels=torch.tensor(labels))
        samples.append(sample)
    return samples


def test_atss_head_on_semantic_pyramid():
    torch.manual_seed(0)
    with DefaultScope.overwrite_default_scope('mmdet3d'):
        head = MODELS.build(ATSS_HEAD)
    head.init_weights()
    # one square anchor per position, 64..1024 px (the authors' 16 x
    # stride), centred on stride * j
    priors = head.prior_generator.grid_priors([(2, 2)] * 5, device='cpu')
    for stride, level in zip((4, 8, 16, 32, 64), priors):
        sizes = level[:, 2:] - level[:, :2]
        assert torch.all(sizes == 16 * stride)
        centres = (level[:, :2] + level[:, 2:]) / 2
        assert centres.tolist() == [[0, 0], [stride, 0], [0, stride],
                                    [stride, stride]]
    backbone, neck = _small_model()
    img = torch.randn(2, 3, 32, 64)
    outs = neck([img, *backbone(img)])
    samples = _data_samples(32, 64)
    losses = head.loss_by_feat(*head(outs['sem_pyramid']),
                               [s.gt_instances for s in samples],
                               [s.metainfo for s in samples])
    assert set(losses) == {'loss_cls', 'loss_bbox', 'loss_centerness'}
    total = sum(sum(v) for v in losses.values())
    assert torch.isfinite(total) and total > 0
    # the two boxes of the first image are matched: box losses > 0
    assert sum(losses['loss_bbox']) > 0
    total.backward()
    assert backbone.conv1.weight.grad.abs().sum() > 0
    assert neck.sem_head[0].conv.weight.grad.abs().sum() > 0
    assert neck.geo_head[0].conv.weight.grad is None  # not on this path


# The DfM release's neck (LIGA-Stereo's SPPUNetNeck): options
# ``spp_mode='floor_align_corners'``, ``upsample_mode='half_pixel'``,
# ``up_norm_cfg``; checked against by-hand computations from their
# definition (functional torch ops, the module's own weights).


def _lerp(x: torch.Tensor, dim: int, src: torch.Tensor) -> torch.Tensor:
    """Linear interpolation of ``x`` along ``dim`` at source positions
    ``src`` (1D, within [0, n - 1])."""
    low = src.floor().long().clamp(max=x.shape[dim] - 1)
    high = (low + 1).clamp(max=x.shape[dim] - 1)
    shape = [1] * x.dim()
    shape[dim] = -1
    frac = (src - low).view(shape).to(x.dtype)
    return x.index_select(dim, low) * (1 - frac) + x.index_select(dim,
                                                                  high) * frac


def _bilinear_corners(x: torch.Tensor, size) -> torch.Tensor:
    """``align_corners=True``: output i samples ``i (n - 1) / (N - 1)``."""
    for dim, n_out in zip((2, 3), size):
        n_in = x.shape[dim]
        i = torch.arange(n_out, dtype=torch.float64)
        src = i * (n_in - 1) / (n_out - 1) if n_out > 1 else i * 0
        x = _lerp(x, dim, src)
    return x


def _bilinear_half_pixel_2x(x: torch.Tensor) -> torch.Tensor:
    """x2, half-pixel centres: output i samples ``(i + 0.5) / 2 - 0.5``,
    clamped at 0 (and at the last pixel by ``_lerp``)."""
    for dim in (2, 3):
        i = torch.arange(2 * x.shape[dim], dtype=torch.float64)
        x = _lerp(x, dim, ((i + 0.5) / 2 - 0.5).clamp(min=0))
    return x


def _floor_pool(x: torch.Tensor, cell) -> torch.Tensor:
    """Mean over whole cells only (pixels past the last whole cell are
    dropped), by loops."""
    rows, cols = x.shape[2] // cell[0], x.shape[3] // cell[1]
    out = x.new_zeros(x.shape[0], x.shape[1], rows, cols)
    for r in range(rows):
        for c in range(cols):
            out[:, :, r, c] = x[:, :, r * cell[0]:(r + 1) * cell[0],
                                c * cell[1]:(c + 1) * cell[1]].mean((-2, -1))
    return out


def _group_norm(x: torch.Tensor, gn: nn.GroupNorm) -> torch.Tensor:
    g = x.reshape(x.shape[0], gn.num_groups, -1)
    mean = g.mean(-1, keepdim=True)
    var = ((g - mean)**2).mean(-1, keepdim=True)
    g = ((g - mean) / torch.sqrt(var + gn.eps)).reshape(x.shape)
    return g * gn.weight.view(-1, 1, 1) + gn.bias.view(-1, 1, 1)


def _batch_norm_eval(x: torch.Tensor, bn: nn.BatchNorm2d) -> torch.Tensor:
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return (x - bn.running_mean.view(-1, 1, 1)) * scale.view(
        -1, 1, 1) + bn.bias.view(-1, 1, 1)


def _conv_norm(module, x: torch.Tensor, relu: bool) -> torch.Tensor:
    """mmcv ConvModule by hand: conv (padding k // 2), its norm, ReLU."""
    conv = module.conv
    out = F.conv2d(x, conv.weight, conv.bias, padding=conv.kernel_size[0] // 2)
    norm = module.norm
    if isinstance(norm, nn.GroupNorm):
        out = _group_norm(out, norm)
    elif isinstance(norm, nn.BatchNorm2d):
        out = _batch_norm_eval(out, norm)
    return torch.relu(out) if relu else out


def _authors_neck(neck: DfMFeatureNeck, feats) -> tuple:
    """Their SPPUNetNeck.forward by hand: SPP (floor pooling, 1x1
    conv + norm + ReLU, bilinear align_corners=True back to stride 4),
    concat [stages 2-4, SPP in cell order], upconv_module (per stage:
    conv + BN, then relu(up_half_pixel(x) + redir(skip))), lastconv (3x3
    conv + GN + ReLU, 1x1 conv), rpnconv (two 3x3 conv + GN + ReLU)."""
    size = feats[2].shape[-2:]
    spp = [
        _bilinear_corners(
            _conv_norm(branch, _floor_pool(feats[-1], (cell, cell)), True),
            size) for cell, branch in zip(neck.spp_cells, neck.spp_branches)
    ]
    concat = torch.cat([*feats[2:], *spp], 1)
    x = concat
    for up_conv, skip_conv, skip in zip(neck.up_convs, neck.skip_convs,
                                        (feats[1], feats[0])):
        x = _conv_norm(up_conv, x, False)
        x = torch.relu(
            _bilinear_half_pixel_2x(x) + _conv_norm(skip_conv, skip, False))
    x = _conv_norm(neck.geo_head[0], x, True)
    geo_full = F.conv2d(x, neck.geo_head[1].weight)
    sem = _conv_norm(neck.sem_head[1],
                     _conv_norm(neck.sem_head[0], concat, True), True)
    return concat, geo_full, sem


def _authors_layout_neck(**kwargs) -> DfMFeatureNeck:
    return DfMFeatureNeck(
        spp_norm_cfg=dict(type='GN', num_groups=32),
        up_norm_cfg=dict(type='BN'),
        spp_mode='floor_align_corners',
        upsample_mode='half_pixel',
        **kwargs)


def test_reference_resamplers_match_torch():
    """The by-hand resamplers of these tests are torch's definitions (so
    the neck checks below test the neck, not the references)."""
    x = torch.randn(1, 2, 5, 7, dtype=torch.float64)
    torch.testing.assert_close(
        _bilinear_half_pixel_2x(x),
        F.interpolate(x, scale_factor=2, mode='bilinear', align_corners=False),
        atol=1e-12,
        rtol=0)
    for size in ((11, 23), (1, 4)):
        torch.testing.assert_close(
            _bilinear_corners(x, size),
            F.interpolate(x, size, mode='bilinear', align_corners=True),
            atol=1e-12,
            rtol=0)
    torch.testing.assert_close(
        _floor_pool(x, (2, 3)), F.avg_pool2d(x, (2, 3)), atol=1e-12, rtol=0)


@pytest.mark.numerics
def test_authors_layout_matches_by_hand():
    """Their neck function on an odd stride-4 map (11 x 23: the floor
    pooling drops the last rows/columns of every cell size used; the
    coarsest gives a 1 x 2 map) with exact x2 sizes (44 x 92 -> 22 x 46):
    SPP, concat order, the U-Net's ReLU after the skip add, the geometric
    and semantic heads. GN of the SPP branches, BN (eval, random running
    statistics) in the U-Net, float64.

    Catches ceil-mode pooling, cell-centre resampling, the aligned x2
    upsampling and the U-Net norm left at GN (each O(0.1) or more)."""
    torch.manual_seed(3)
    neck = _authors_layout_neck(
        in_channels=(3, 16, 32, 32, 32),
        spp_channels=32,
        spp_cells=(8, 4, 3),
        up_channels=(16, 8),
        geo_channels=(8, 8),
        sem_channels=(32, 8),
        norm_cfg=dict(type='GN', num_groups=4),
        pyramid_cfg=None)
    _symmetrize_and_randomize(neck)
    neck.eval()
    _float64(neck)
    feats = [
        torch.randn(2, c, h, w, dtype=torch.float64)
        for c, (h, w) in zip(neck.in_channels, ((44, 92), (22, 46), (11, 23),
                                                (11, 23), (11, 23)))
    ]
    seen = []
    neck.sem_head.register_forward_hook(
        lambda module, args, output: seen.append(args[0]))
    with torch.no_grad():
        outs = neck(feats)
        concat, geo_full, sem = _authors_neck(neck, feats)
    torch.testing.assert_close(seen[0], concat, atol=1e-12, rtol=0)
    torch.testing.assert_close(outs['geo_full'], geo_full, atol=1e-10, rtol=0)
    torch.testing.assert_close(outs['sem'], sem, atol=1e-10, rtol=0)
    torch.testing.assert_close(outs['geo'], geo_full[..., ::4, ::4])
    default = DfMFeatureNeck(
        in_channels=(3, 16, 32, 32, 32),
        spp_channels=32,
        spp_cells=(8, 4, 3),
        up_channels=(16, 8),
        geo_channels=(8, 8),
        sem_channels=(32, 8),
        norm_cfg=dict(type='GN', num_groups=4),
        spp_norm_cfg=dict(type='GN', num_groups=32),
        up_norm_cfg=dict(type='BN'),
        pyramid_cfg=None).eval().double()
    default.load_state_dict(neck.state_dict())
    with torch.no_grad():
        aligned = default(feats)
    assert (aligned['geo_full'] - geo_full).abs().max() > 1e-2
    assert (aligned['sem'] - sem).abs().max() > 1e-2


def test_authors_layout_state_dict_and_counts():
    """Keys of the U-Net with ``up_norm_cfg=BN`` (``bn``, no conv bias) and
    of the GN SPP branches, and the sizes of the release's neck at the
    paper's widths: SPP 16,640, U-Net 351,456 (+ 388 BN buffer elements),
    lastconv 10,304, rpnconv 627,008 parameters."""
    neck = _authors_layout_neck(pyramid_cfg=None)
    state = neck.state_dict()
    bn = ('weight', 'bias', 'running_mean', 'running_var',
          'num_batches_tracked')
    unet = {
        f'{name}.{i}.{leaf}'
        for name in ('up_convs', 'skip_convs')
        for i in (0, 1)
        for leaf in ('conv.weight', *(f'bn.{b}' for b in bn))
    }
    assert {k
            for k in state
            if k.startswith(('up_convs.', 'skip_convs.'))} == unet
    assert {k
            for k in state if k.startswith('spp_branches.0.')} == {
                'spp_branches.0.conv.weight', 'spp_branches.0.gn.weight',
                'spp_branches.0.gn.bias'
            }
    assert 'geo_head.0.gn.weight' in state  # other convs keep norm_cfg

    def count(prefix):
        return sum(p.numel() for n, p in neck.named_parameters()
                   if n.startswith(prefix))

    assert count('spp_branches.') == 16640
    assert count('up_convs.') + count('skip_convs.') == 351456
    assert count('geo_head.') == 10304
    assert count('sem_head.') == 627008
    assert sum(b.numel() for b in neck.buffers()) == 388
    # defaults unchanged: GN U-Net
    default = DfMFeatureNeck(pyramid_cfg=None).state_dict()
    assert 'up_convs.0.gn.weight' in default
    assert not any('.bn.' in k for k in default)


def test_authors_layout_bad_inputs():
    neck = _authors_layout_neck(pyramid_cfg=None)
    feats = [
        torch.randn(1, c, h, w)
        for c, (h, w) in zip(neck.in_channels, ((32, 63), (16, 32), (8, 16),
                                                (8, 16), (8, 16)))
    ]
    with pytest.raises(ValueError, match='exactly, upsample_mode=half_pixel'):
        neck(feats)
    with pytest.raises(ValueError, match='spp_mode must be one of'):
        DfMFeatureNeck(spp_mode='floor')
    with pytest.raises(ValueError, match='upsample_mode must be one of'):
        DfMFeatureNeck(upsample_mode='bilinear')
