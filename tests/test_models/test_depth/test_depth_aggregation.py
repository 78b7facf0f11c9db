import pytest
import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS

from dfm.models.depth.aggregation import (AggregationPath3D,
                                          DfMDualPathAggregation, Hourglass3D,
                                          PlaneSweepStem, ResBlock3D)

C, D, H, W = 8, 9, 5, 7  # odd sizes on purpose (hourglass round trip)


def _volumes(batch=2, seed=0):
    gen = torch.Generator().manual_seed(seed)
    cur = torch.randn(batch, C, H, W, generator=gen)
    warped = torch.randn(batch, C, D, H, W, generator=gen)
    stereo = torch.cat([cur[:, :, None].expand(-1, -1, D, -1, -1), warped],
                       dim=1)
    return cur, warped, stereo


def _small_dual(**mono_kw):
    mono = dict(
        in_channels=C,
        num_bins=D,
        mid_channels=8,
        const_channels=C,
        depth_embedding=True)
    mono.update(mono_kw)
    return DfMDualPathAggregation(
        mono_path=mono,
        stereo_path=dict(
            in_channels=2 * C, num_bins=D, mid_channels=8, const_channels=C))


def test_blocks_keep_shape():
    x = torch.randn(2, 8, D, H, W)
    assert ResBlock3D(8)(x).shape == x.shape
    assert Hourglass3D(8)(x).shape == x.shape
    even = torch.randn(1, 8, 8, 6, 10)
    assert Hourglass3D(8)(even).shape == even.shape


def _identity_taps(conv: torch.nn.Module) -> None:
    """Centre tap 1 from channel c to channel c (c < min(in, out)), all
    other weights and the bias 0."""
    with torch.no_grad():
        conv.weight.zero_()
        for c in range(min(conv.weight.shape[:2])):
            conv.weight[c, c, 1, 1, 1] = 1
        if conv.bias is not None:
            conv.bias.zero_()


def test_blocks_hand_computed():
    """Values of the blocks on hand-computed cases.

    ``ResBlock3D`` with its second convolution zeroed and the norm's bias
    ``b``: ``relu(x + b)`` (the identity skip, then the activation).
    ``Hourglass3D`` without norm and activation and with identity centre
    taps: a stride-2 convolution keeps the even positions, a stride-2
    transposed one puts its input back on them (zeros elsewhere), so the
    output is ``x`` at the positions even along D, h and w, twice ``x``
    where they are multiples of 4 (the inner skip adds the same value
    again), 0 elsewhere.

    Catches (verified) the activation applied before the skip sum in
    ``ResBlock3D`` and the hourglass' inner skip connection left out."""
    gen = torch.Generator().manual_seed(3)
    x = torch.randn(2, 8, D, H, W, generator=gen, dtype=torch.float64)
    block = ResBlock3D(8).double()
    with torch.no_grad():
        block.conv2.conv.weight.zero_()
        block.conv2.norm.bias.fill_(0.25)
        # a clone: the activation is an in-place ReLU
        torch.testing.assert_close(
            block(x.clone()), torch.relu(x + 0.25), atol=1e-12, rtol=0)

    hourglass = Hourglass3D(4, norm_cfg=None, act_cfg=None).double()
    for module in hourglass.modules():
        if isinstance(module, (torch.nn.Conv3d, torch.nn.ConvTranspose3d)):
            _identity_taps(module)
    x = torch.randn(1, 4, D, H, W, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        out = hourglass(x.clone())
    grids = torch.meshgrid(
        *(torch.arange(n) for n in (D, H, W)), indexing='ij')
    even = (grids[0] % 2 == 0) & (grids[1] % 2 == 0) & (grids[2] % 2 == 0)
    fourth = (grids[0] % 4 == 0) & (grids[1] % 4 == 0) & (grids[2] % 4 == 0)
    factor = even.double() + fourth.double()
    torch.testing.assert_close(out, x * factor, atol=1e-12, rtol=0)


def test_stem_split_forms_equal_concatenated_volume():
    torch.manual_seed(0)
    cur, warped, stereo = _volumes()
    stem = PlaneSweepStem(2 * C, 8, D, const_channels=C)
    full = stem(stereo)
    assert full.shape == (2, 8, D, H, W)
    torch.testing.assert_close(stem((cur, warped)), full, atol=1e-5, rtol=0)
    mono_stem = PlaneSweepStem(C, 8, D, const_channels=C, depth_embedding=True)
    torch.nn.init.normal_(mono_stem.depth_embedding)
    mono_full = mono_stem(cur[:, :, None].expand(-1, -1, D, -1, -1))
    torch.testing.assert_close(mono_stem(cur), mono_full, atol=1e-5, rtol=0)


def test_depth_embedding_makes_mono_path_depth_aware():
    # A convolution stack is shift-equivariant along D (by 4 planes, the
    # hourglass' total stride): on a volume that is constant along D, planes
    # 4 apart and far from both ends come out identical, so the monocular
    # path needs the depth embedding to tell depths apart.
    torch.manual_seed(0)
    num_bins = 64
    cur = torch.randn(1, C, H, W)
    plain = AggregationPath3D(
        C, num_bins, mid_channels=8, const_channels=C).eval()
    embedded = AggregationPath3D(
        C, num_bins, mid_channels=8, const_channels=C,
        depth_embedding=True).eval()
    embedded.load_state_dict(plain.state_dict(), strict=False)
    torch.nn.init.normal_(embedded.stem.depth_embedding)
    with torch.no_grad():
        out_plain = plain(cur)[0, 0]
        out_emb = embedded(cur)[0, 0]
    torch.testing.assert_close(out_plain[24], out_plain[32], atol=1e-5, rtol=0)
    torch.testing.assert_close(out_plain[28], out_plain[36], atol=1e-5, rtol=0)
    assert (out_plain[0] - out_plain[32]).abs().amax() > 1e-4  # the ends
    assert (out_emb[24] - out_emb[32]).abs().amax() > 1e-3


def test_dual_path_shapes_and_split_input():
    torch.manual_seed(0)
    cur, warped, stereo = _volumes()
    model = _small_dual().eval()
    with torch.no_grad():
        p_mono, p_stereo = model(cur, stereo)
        p_mono2, p_stereo2 = model(cur[:, :, None].expand(-1, -1, D, -1, -1),
                                   (cur, warped))
    assert p_mono.shape == p_stereo.shape == (2, 1, D, H, W)
    torch.testing.assert_close(p_mono2, p_mono, atol=1e-5, rtol=0)
    torch.testing.assert_close(p_stereo2, p_stereo, atol=1e-5, rtol=0)


@pytest.mark.numerics
def test_dual_path_batch_invariance_eval():
    torch.manual_seed(0)
    cur, warped = (x.double() for x in _volumes(batch=3)[:2])
    model = _small_dual().eval().double()
    with torch.no_grad():
        batched = model(cur, (cur, warped))
        for i in range(3):
            single = model(cur[i:i + 1], (cur[i:i + 1], warped[i:i + 1]))
            for b_out, s_out in zip(batched, single):
                # float64: other 3D-conv kernels per batch shape differ by
                # K * 2**-53 * sum|terms| ~ 1e-13 (float32: 3e-6 measured)
                torch.testing.assert_close(
                    b_out[i:i + 1], s_out, atol=1e-10, rtol=0)


def test_single_path_builds_and_registry():
    mono_only = MODELS.build(
        dict(
            type='DfMDualPathAggregation',
            mono_path=dict(in_channels=C, num_bins=D, mid_channels=8)))
    assert mono_only.stereo_path is None
    cur, _, _ = _volumes()
    p_mono, p_stereo = mono_only(cur[:, :, None].expand(-1, -1, D, -1, -1))
    assert p_stereo is None and p_mono.shape == (2, 1, D, H, W)


def test_bad_inputs_raise():
    cur, warped, stereo = _volumes()
    model = _small_dual()
    with pytest.raises(ValueError, match='depth'):
        model(cur, stereo[:, :, :D - 1])
    with pytest.raises(ValueError, match='stereo_volume is required'):
        model(cur, None)
    with pytest.raises(ValueError, match=r'expected \(B, 16, D'):
        model(cur, stereo[:, 1:])
    with pytest.raises(ValueError, match='must match'):
        DfMDualPathAggregation(
            mono_path=dict(in_channels=C, num_bins=D, mid_channels=8),
            stereo_path=dict(
                in_channels=2 * C, num_bins=D + 1, mid_channels=8))
    with pytest.raises(ValueError, match='at least one'):
        DfMDualPathAggregation()


# The DfM release's path layout (``res_block='single_conv'``,
# ``out_conv=False``), checked against by-hand computations written from
# their definition with functional torch ops and the modules' own weights.

AUTHORS_GN = dict(type='GN', num_groups=32)


def _group_norm(x, groups, weight, bias, eps=1e-5):
    """GroupNorm of (B, C, ...) by hand: per sample and group of C / groups
    channels, (x - mean) / sqrt(biased var + eps), then per-channel affine."""
    shape = x.shape
    g = x.reshape(shape[0], groups, -1)
    mean = g.mean(-1, keepdim=True)
    var = ((g - mean)**2).mean(-1, keepdim=True)
    g = (g - mean) / torch.sqrt(var + eps)
    affine = (-1, ) + (1, ) * (len(shape) - 2)
    return g.reshape(shape) * weight.view(affine) + bias.view(affine)


def _gn_of(module, x):
    return _group_norm(x, module.num_groups, module.weight, module.bias,
                       module.eps)


def _randomize_norms(model):
    gen = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.GroupNorm):
                m.weight.copy_(
                    torch.rand(
                        m.weight.shape, generator=gen, dtype=m.weight.dtype) +
                    0.5)
                m.bias.copy_(
                    torch.rand(
                        m.bias.shape, generator=gen, dtype=m.bias.dtype) - 0.5)


def _authors_hourglass(hg, x):
    """Their PSMNet hourglass called with (x, None, None), by hand: conv1
    (s2) + GN + ReLU; conv2 + GN, ReLU; conv3 (s2) + GN + ReLU; conv4 + GN +
    ReLU; relu(GN(deconv5(out, output_padding=1)) + pre); GN(deconv6(post,
    output_padding=1)), no activation. Returns the residual."""

    def conv_gn_relu(m, inp, stride):
        out = F.conv3d(inp, m.conv.weight, None, stride=stride, padding=1)
        return torch.relu(_gn_of(m.gn, out))

    def deconv_gn(m, inp):
        out = F.conv_transpose3d(
            inp, m.deconv.weight, None, stride=2, padding=1, output_padding=1)
        return _gn_of(m.norm, out)

    out = conv_gn_relu(hg.down1, x, 2)
    pre = conv_gn_relu(hg.conv1, out, 1)
    out = conv_gn_relu(hg.conv2, conv_gn_relu(hg.down2, pre, 2), 1)
    post = torch.relu(deconv_gn(hg.up1, out) + pre)
    return deconv_gn(hg.up2, post)


@pytest.mark.numerics
@pytest.mark.parametrize('path_name', ['stereo', 'mono'])
def test_authors_layout_matches_by_hand(path_name):
    """``x + GN(conv(x))`` residual stage (no activation anywhere), the
    hourglass residual sum as the output, and the hourglass itself equal
    the release's definition (float64, sizes divisible by 4 as theirs
    need, 32-channel GN with 32 groups as in their configuration).

    Catches an activation in / after the single-conv stage, a leftover
    output conv, a different hourglass skip or ReLU placement and a deconv
    output offset (each changes the values by O(1))."""
    gen = torch.Generator().manual_seed(11)
    cin, mid, num_bins, h, w = 4, 32, 8, 4, 12
    cur = torch.randn(1, cin, h, w, generator=gen, dtype=torch.float64)
    warped = torch.randn(
        1, cin, num_bins, h, w, generator=gen, dtype=torch.float64)
    cur_volume = cur[:, :, None].expand(-1, -1, num_bins, -1, -1)
    if path_name == 'stereo':
        inputs, volume = (cur, warped), torch.cat([cur_volume, warped], 1)
    else:
        inputs, volume = cur, cur_volume
    path = AggregationPath3D(
        volume.shape[1],
        num_bins,
        mid_channels=mid,
        out_channels=mid,
        const_channels=cin,
        res_block='single_conv',
        out_conv=False,
        norm_cfg=AUTHORS_GN).double().eval()
    _randomize_norms(path)
    with torch.no_grad():
        out = path(inputs)
        stem = torch.relu(
            _gn_of(path.stem.norm,
                   F.conv3d(volume, path.stem.conv.weight, None, padding=1)))
        res = path.res_block.conv
        cost0 = stem + _gn_of(res.gn,
                              F.conv3d(stem, res.conv.weight, None, padding=1))
        expected = cost0 + _authors_hourglass(path.hourglass, cost0)
    assert out.shape == (1, mid, num_bins, h, w)
    assert (cost0 < 0).any()  # no ReLU after the residual stage
    torch.testing.assert_close(out, expected, atol=1e-10, rtol=0)


def test_authors_layout_state_dict_keys():
    path = AggregationPath3D(
        2 * C,
        D,
        mid_channels=8,
        out_channels=8,
        const_channels=C,
        res_block='single_conv',
        out_conv=False,
        norm_cfg=dict(type='GN', num_groups=4))
    keys = set(path.state_dict())
    assert {k
            for k in keys if k.startswith('res_block.')} == {
                'res_block.conv.conv.weight', 'res_block.conv.gn.weight',
                'res_block.conv.gn.bias'
            }
    assert not any(k.startswith('out_conv') for k in keys)
    assert path.out_conv is None
    hourglass = {
        f'hourglass.{name}.{leaf}'
        for name in ('down1', 'conv1', 'down2', 'conv2')
        for leaf in ('conv.weight', 'gn.weight', 'gn.bias')
    } | {
        f'hourglass.{name}.{leaf}'
        for name in ('up1', 'up2')
        for leaf in ('deconv.weight', 'norm.weight', 'norm.bias')
    }
    assert {k for k in keys if k.startswith('hourglass.')} == hourglass
    # defaults unchanged: the two-conv block and the output conv
    default = set(AggregationPath3D(2 * C, D, mid_channels=8).state_dict())
    assert {
        'res_block.conv1.conv.weight', 'res_block.conv2.conv.weight',
        'out_conv.weight', 'out_conv.bias'
    } <= default
    assert 'res_block.conv.conv.weight' not in default


def test_dual_path_without_out_conv_derives_channels():
    cur, warped, _ = _volumes()
    layout = dict(
        mid_channels=8,
        out_channels=8,
        res_block='single_conv',
        out_conv=False,
        norm_cfg=dict(type='GN', num_groups=4))
    model = MODELS.build(
        dict(
            type='DfMDualPathAggregation',
            mono_path=dict(
                in_channels=C, num_bins=D, const_channels=C, **layout),
            stereo_path=dict(
                in_channels=2 * C, num_bins=D, const_channels=C,
                **layout))).eval()
    assert model.out_channels == 8
    with torch.no_grad():
        p_mono, p_stereo = model(cur, (cur, warped))
    assert p_mono.shape == p_stereo.shape == (2, 8, D, H, W)
    with pytest.raises(ValueError, match='must equal mid_channels'):
        AggregationPath3D(C, D, mid_channels=8, out_conv=False)
    with pytest.raises(ValueError, match='res_block must be one of'):
        AggregationPath3D(C, D, mid_channels=8, res_block='single')
