import pytest
import torch
from mmdet3d.registry import MODELS

from dfm.models.depth.aggregation import DfMDualPathAggregation
from dfm.models.depth.depth_head import DfMDepthHead
from dfm.models.depth.fusion import MonoStereoFusion

B, CP, D, H, W = 2, 2, 6, 3, 4


def _pair(seed=0):
    gen = torch.Generator().manual_seed(seed)
    return (torch.randn(B, CP, D, H, W, generator=gen),
            torch.randn(B, CP, D, H, W, generator=gen))


def _randomize(fusion, seed=1):
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        fusion.phi.weight.copy_(
            torch.randn(fusion.phi.weight.shape, generator=gen) * 0.3)
        fusion.phi.bias.copy_(
            torch.randn(fusion.phi.bias.shape, generator=gen) * 0.3)
    return fusion


@pytest.mark.parametrize('fusion_type', ['point_wise', 'group_wise'])
def test_weighted_fusion_is_convex_blend(fusion_type):
    p_mono, p_stereo = _pair()
    fusion = _randomize(
        MODELS.build(
            dict(
                type='MonoStereoFusion',
                in_channels=CP,
                num_bins=D,
                fusion_type=fusion_type)))
    fused, weight = fusion(p_mono, p_stereo)
    assert fused.shape == (B, CP, D, H, W)
    assert weight.shape == (B, D, H, W)
    assert ((weight > 0) & (weight < 1)).all()
    w5 = weight[:, None]
    torch.testing.assert_close(fused, w5 * p_stereo + (1 - w5) * p_mono)


@pytest.mark.parametrize('fusion_type', ['point_wise', 'group_wise', 'shared'])
def test_init_starts_at_the_average(fusion_type):
    p_mono, p_stereo = _pair()
    fusion = MonoStereoFusion(CP, D, fusion_type=fusion_type)
    fused, weight = fusion(p_mono, p_stereo)
    if fusion_type != 'shared':
        torch.testing.assert_close(weight, torch.full_like(weight, 0.5))
    torch.testing.assert_close(fused, 0.5 * (p_mono + p_stereo))


def test_point_wise_weight_sees_all_depths_group_wise_only_its_own():
    p_mono, p_stereo = _pair()
    changed = p_mono.clone()
    changed[:, :, 2] += 1.0  # perturb depth plane 2 only
    for fusion_type, others_change in (('point_wise', True), ('group_wise',
                                                              False)):
        fusion = _randomize(MonoStereoFusion(CP, D, fusion_type=fusion_type))
        _, w_ref = fusion(p_mono, p_stereo)
        _, w_new = fusion(changed, p_stereo)
        diff = (w_new - w_ref).abs().amax(dim=(0, 2, 3))  # per depth
        assert diff[2] > 1e-4
        others = torch.cat([diff[:2], diff[3:]])
        assert bool((others > 1e-4).all()) is others_change
        if not others_change:
            assert others.max() == 0
        # no spatial mixing: 1x1 convolution
        changed_px = p_mono.clone()
        changed_px[:, :, :, 0, 0] += 1.0
        _, w_px = fusion(changed_px, p_stereo)
        torch.testing.assert_close(w_px[..., 1:, :], w_ref[..., 1:, :])


def test_shared_fusion_is_one_linear_mix():
    p_mono, p_stereo = _pair()
    fusion = _randomize(MonoStereoFusion(CP, D, fusion_type='shared'))
    fused, weight = fusion(p_mono, p_stereo)
    assert weight is None and fused.shape == (B, CP, D, H, W)
    # affine in the inputs, same mix at every pixel
    fused2, _ = fusion(2 * p_mono, 2 * p_stereo)
    fused0, _ = fusion(torch.zeros_like(p_mono), torch.zeros_like(p_stereo))
    torch.testing.assert_close(fused2 - fused0, 2 * (fused - fused0))
    torch.testing.assert_close(
        fused0, fused0[..., :1, :1].expand_as(fused0).contiguous())


def test_single_path_modes_ignore_the_other_path_exactly():
    p_mono, p_stereo = _pair()
    other = torch.randn_like(p_stereo) * 100
    mono = MonoStereoFusion(CP, D, mode='mono_only')
    assert len(list(mono.parameters())) == 0
    out_a, w_a = mono(p_mono, p_stereo)
    out_b, _ = mono(p_mono, other)
    out_c, _ = mono(p_mono, None)
    assert torch.equal(out_a, p_mono) and torch.equal(out_b, out_a)
    assert torch.equal(out_c, out_a) and torch.equal(w_a,
                                                     torch.zeros_like(w_a))
    stereo = MonoStereoFusion(CP, D, mode='stereo_only')
    out_a, w_a = stereo(p_mono, p_stereo)
    out_b, _ = stereo(other, p_stereo)
    out_c, _ = stereo(None, p_stereo)
    assert torch.equal(out_a, p_stereo) and torch.equal(out_b, out_a)
    assert torch.equal(out_c, out_a) and torch.equal(w_a, torch.ones_like(w_a))


def test_weight_map_is_expectation_under_distribution():
    weight = torch.rand(B, D, H, W)
    prob = torch.zeros(B, D, H, W)
    prob[:, 4] = 1.0
    torch.testing.assert_close(
        MonoStereoFusion.weight_map(weight, prob), weight[:, 4])
    with pytest.raises(ValueError, match='one shape'):
        MonoStereoFusion.weight_map(weight, prob[:, 1:])


def test_bad_config_and_inputs_raise():
    with pytest.raises(ValueError, match='fusion_type'):
        MonoStereoFusion(CP, D, fusion_type='attention')
    with pytest.raises(ValueError, match='mode'):
        MonoStereoFusion(CP, D, mode='both')
    p_mono, p_stereo = _pair()
    fusion = MonoStereoFusion(CP, D)
    with pytest.raises(ValueError, match='p_stereo is required'):
        fusion(p_mono, None)
    with pytest.raises(ValueError, match='p_mono: expected'):
        fusion(p_mono[:, :, 1:], p_stereo)


def _depth_model(mode='fused', fusion_type='point_wise'):
    c, d = 4, 8
    mono = dict(
        in_channels=c,
        num_bins=d,
        mid_channels=8,
        const_channels=c,
        depth_embedding=True)
    stereo = dict(
        in_channels=2 * c, num_bins=d, mid_channels=8, const_channels=c)
    agg = DfMDualPathAggregation(
        mono_path=None if mode == 'stereo_only' else mono,
        stereo_path=None if mode == 'mono_only' else stereo)
    fusion = MonoStereoFusion(1, d, fusion_type=fusion_type, mode=mode)
    head = DfMDepthHead(
        1,
        depth_range=(2.0, 16.0),
        num_coarse_bins=d,
        num_bins=15,
        feat_stride=4,
        out_stride=1,
        loss_depth=dict(
            type='DfMDepthLoss', depth_range=(2.0, 16.0), num_bins=15))
    return agg, fusion, head, c, d


def _run(agg, fusion, head, cur, warped, depth_map):
    p_mono, p_stereo = agg(cur, (cur, warped))
    fused, weight = fusion(p_mono, p_stereo)
    coarse = head(fused)
    loss = head.loss_by_feat(coarse, depth_map, depth_map > 8)['loss_depth']
    return loss, coarse, weight


@pytest.mark.parametrize('fusion_type', ['point_wise', 'group_wise', 'shared'])
def test_gradients_reach_both_paths_when_fused(fusion_type):
    torch.manual_seed(0)
    agg, fusion, head, c, d = _depth_model(fusion_type=fusion_type)
    cur, warped = torch.randn(2, c, 3, 5), torch.randn(2, c, d, 3, 5)
    depth_map = torch.zeros(2, 12, 20)
    depth_map[:, ::3, ::2] = torch.rand(2, 4, 10) * 12 + 3
    loss, _, _ = _run(agg, fusion, head, cur, warped, depth_map)
    loss.backward()
    for path in (agg.mono_path, agg.stereo_path):
        grads = [p.grad for p in path.parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads)
        assert sum(g.abs().sum() for g in grads) > 0
    assert fusion.phi.weight.grad.abs().sum() > 0


def test_static_camera_trains_without_nan():
    # identity motion: the warped half equals the current features at every
    # depth (the stereo volume carries no depth signal), every voxel valid.
    torch.manual_seed(0)
    agg, fusion, head, c, d = _depth_model()
    _randomize(fusion)
    cur = torch.randn(1, c, 3, 5)
    warped = cur[:, :, None].expand(-1, -1, d, -1, -1)
    depth_map = torch.zeros(1, 12, 20)
    depth_map[:, ::2, ::2] = 7.5
    params = [p for m in (agg, fusion, head) for p in m.parameters()]
    opt = torch.optim.SGD(params, lr=0.05)
    for _ in range(3):
        opt.zero_grad()
        loss, coarse, weight = _run(agg, fusion, head, cur, warped, depth_map)
        loss.backward()
        opt.step()
        assert torch.isfinite(loss) and torch.isfinite(coarse).all()
        assert torch.isfinite(weight).all()
        assert all(torch.isfinite(p.grad).all() for p in params)
    for m in (agg, fusion, head):
        assert all(torch.isfinite(p).all() for p in m.parameters())


@pytest.mark.parametrize('mode', ['mono_only', 'stereo_only'])
def test_single_path_models_have_no_unused_parameters(mode):
    torch.manual_seed(0)
    agg, fusion, head, c, d = _depth_model(mode=mode)
    cur, warped = torch.randn(1, c, 3, 5), torch.randn(1, c, d, 3, 5)
    depth_map = torch.full((1, 12, 20), 6.0)
    loss, _, _ = _run(agg, fusion, head, cur, warped, depth_map)
    loss.backward()
    params = list(agg.parameters()) + list(head.parameters())
    assert all(p.grad is not None for p in params)


class FirstChannel(torch.nn.Module):
    """A stand-in logit head: channel 0 of the volume."""

    def forward(self, volume):
        return volume[:, :1]


def _logit_fusion(fusion_type='point_wise', mode='fused', seed=2):
    """A float64 fusion of logit volumes with random parameters."""
    torch.manual_seed(seed)
    fusion = MonoStereoFusion(
        CP,
        D,
        fusion_type=fusion_type,
        mode=mode,
        volumes='logits',
        norm_cfg=dict(type='GN', num_groups=1)).double()
    if fusion.phi is not None:
        with torch.no_grad():
            fusion.phi.weight.normal_(0, 0.3)
            fusion.phi.bias.normal_(0, 0.3)
    return fusion


def test_logit_fusion_is_the_papers_equation():
    """``volumes='logits'``: each path's head gives one logit per depth,
    ``phi`` maps their ``2 D`` channels to ``D`` weights and the fused
    logits are ``w L_stereo + (1 - w) L_mono`` (float64, an identity).

    Catches the heads swapped between the paths, ``phi`` fed with the
    ``C``-channel features or the blend weight applied to the mono volume.
    """
    fusion = _logit_fusion()
    assert fusion.out_channels == 1
    assert (fusion.phi.in_channels, fusion.phi.out_channels) == (2 * D, D)
    p_mono, p_stereo = (p.double() for p in _pair())
    fused, weight = fusion(p_mono, p_stereo)
    assert fused.shape == (B, 1, D, H, W) and weight.shape == (B, D, H, W)
    l_mono, l_stereo = fusion.mono_head(p_mono), fusion.stereo_head(p_stereo)
    assert l_mono.shape == (B, 1, D, H, W)
    pair = torch.stack((l_mono[:, 0], l_stereo[:, 0]), dim=2)  # (B, D, 2..)
    expected_w = torch.sigmoid(fusion.phi(pair.reshape(B, 2 * D, H, W)))
    torch.testing.assert_close(weight, expected_w, atol=1e-12, rtol=0)
    w5 = expected_w[:, None]
    torch.testing.assert_close(
        fused, w5 * l_stereo + (1 - w5) * l_mono, atol=1e-12, rtol=0)


def test_logit_fusion_alternatives_and_single_paths():
    """The appendix's alternatives on logit volumes: group-wise (the weight
    at depth d sees the two logits at d only: ``phi`` has D groups of 2
    inputs), shared (``phi`` 2D -> D gives the fused logits, starting as the
    average); the single-path modes are their path's logits."""
    p_mono, p_stereo = (p.double() for p in _pair())
    group = _logit_fusion('group_wise')
    assert group.phi.groups == D and group.phi.weight.shape == (D, 2, 1, 1)
    # heads that pass channel 0 through, so that a logit changes at one
    # depth only
    group.mono_head = FirstChannel()
    group.stereo_head = FirstChannel()
    _, w_a = group(p_mono, p_stereo)
    bumped = p_mono.clone()
    bumped[:, 0, 4] += 1.0
    _, w_b = group(bumped, p_stereo)
    assert torch.equal(w_a[:, :4], w_b[:, :4]) and torch.equal(
        w_a[:, 5:], w_b[:, 5:]) and not torch.equal(w_a[:, 4], w_b[:, 4])

    shared = MonoStereoFusion(
        CP,
        D,
        fusion_type='shared',
        volumes='logits',
        norm_cfg=dict(type='GN', num_groups=1)).double()
    fused, weight = shared(p_mono, p_stereo)
    assert weight is None and fused.shape == (B, 1, D, H, W)
    torch.testing.assert_close(
        fused,
        0.5 * (shared.mono_head(p_mono) + shared.stereo_head(p_stereo)),
        atol=1e-12,
        rtol=0)
    mono = _logit_fusion(mode='mono_only')
    assert mono.stereo_head is None and mono.phi is None
    fused, weight = mono(p_mono, None)
    torch.testing.assert_close(fused, mono.mono_head(p_mono))
    assert not weight.any()
    stereo = _logit_fusion(mode='stereo_only')
    assert stereo.mono_head is None
    fused, weight = stereo(None, p_stereo)
    torch.testing.assert_close(fused, stereo.stereo_head(p_stereo))
    assert weight.all()
    with pytest.raises(ValueError, match='volumes'):
        MonoStereoFusion(CP, D, volumes='probabilities')


def test_depth_head_takes_the_fused_logits_without_a_conv():
    """With a logit fusion the depth head has no convolution: its coarse
    logits are the fused logit volume itself."""
    head = DfMDepthHead(
        in_channels=1, with_conv=False, num_coarse_bins=D, num_bins=2 * D)
    assert head.conv is None
    logits = torch.randn(B, 1, D, H, W)
    assert torch.equal(head(logits), logits[:, 0])
    with pytest.raises(ValueError, match='in_channels must be 1'):
        DfMDepthHead(in_channels=4, with_conv=False)
