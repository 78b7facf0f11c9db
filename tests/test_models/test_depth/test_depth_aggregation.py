import pytest
import torch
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
