import pytest
import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS

from dfm.geometry.depth_bins import depth_bin_centers
from dfm.models.depth.depth_head import (DfMDepthHead, downsample_depth_map,
                                         interpolate_depth_bins,
                                         resample_feature_map)

D_MIN, D_MAX, DC, DF = 2.0, 59.6, 72, 288


def test_coarse_centres_interpolate_exactly_onto_fine_centres():
    coarse = depth_bin_centers(D_MIN, D_MAX, DC, dtype=torch.float64)
    fine = depth_bin_centers(D_MIN, D_MAX, DF, dtype=torch.float64)
    volume = coarse.view(1, DC, 1, 1).expand(2, DC, 3, 4)
    up = interpolate_depth_bins(volume, DF)
    assert up.shape == (2, DF, 3, 4)
    torch.testing.assert_close(
        up, fine.view(1, DF, 1, 1).expand_as(up), atol=1e-9, rtol=0)
    # the pitfall this guards against: half-pixel (align_corners=False)
    # interpolation of the same centres is off by ~0.3 m at the range ends
    misaligned = F.interpolate(
        coarse.view(1, 1, DC), size=DF, mode='linear', align_corners=False)[0,
                                                                            0]
    assert (misaligned - fine).abs().max() > 0.25


def test_one_hot_coarse_distribution_keeps_its_expected_depth():
    coarse = depth_bin_centers(D_MIN, D_MAX, DC, dtype=torch.float64)
    fine = depth_bin_centers(D_MIN, D_MAX, DF, dtype=torch.float64)
    one_hot = torch.eye(DC, dtype=torch.float64).view(DC, DC, 1, 1)
    up = interpolate_depth_bins(one_hot, DF)[..., 0, 0]  # (DC, DF)
    assert (up >= 0).all()
    prob = up / up.sum(dim=1, keepdim=True)
    expected = prob @ fine
    delta_f = float(fine[1] - fine[0])
    # interior bins: the linear "hat" of coarse bin i is centred on fine
    # position i (DF-1)/(DC-1); its sampled mean is c_i to < 1 % of a bin
    interior = (expected - coarse)[1:-1].abs()
    assert interior.max() < 0.01 * delta_f
    # the two end bins: the hat is cut at the range end, so its mean lies
    # inside the range by the analytic amount sum_j j t_j / sum_j t_j with
    # t_j = max(0, 1 - j (DC-1)/(DF-1)) fine bins (no other offset)
    j = torch.arange(DF, dtype=torch.float64)
    hat = (1 - j * (DC - 1) / (DF - 1)).clamp(min=0)
    inward = float((j * hat).sum() / hat.sum()) * delta_f
    assert 0.19 < inward < 0.21
    assert float(expected[0] - coarse[0]) == pytest.approx(inward, abs=1e-9)
    assert float(coarse[-1] - expected[-1]) == pytest.approx(inward, abs=1e-9)


def test_fine_logits_reproduce_affine_logits_and_expected_depth():
    head = DfMDepthHead(
        4,
        depth_range=(D_MIN, D_MAX),
        num_coarse_bins=DC,
        num_bins=DF,
        feat_stride=4,
        out_stride=1).double()
    slope = torch.tensor([-0.7, 0.0, 0.3], dtype=torch.float64)
    coarse_logits = (slope.view(3, 1, 1, 1) *
                     head.coarse_centers.view(1, DC, 1, 1)).expand(
                         3, DC, 2, 3)
    fine_logits = head.fine_logits(coarse_logits, (8, 12))
    assert fine_logits.shape == (3, DF, 8, 12)
    torch.testing.assert_close(
        fine_logits,
        (slope.view(3, 1, 1, 1) * head.bin_centers.view(1, DF, 1, 1)).expand(
            3, DF, 8, 12),
        atol=1e-5,  # buffers: float32 linspace centres, cast
        rtol=0)
    analytic = (slope[:, None] * head.bin_centers).softmax(-1) @ \
        head.bin_centers
    depth = head.expected_depth(fine_logits)
    torch.testing.assert_close(
        depth, analytic.view(3, 1, 1).expand(3, 8, 12), atol=1e-5, rtol=0)
    assert float(analytic[1]) == pytest.approx((D_MIN + D_MAX) / 2)


def test_spatial_resampling_follows_the_stride_convention():
    stride, h, w = 4, 3, 5
    xs = torch.arange(w, dtype=torch.float64) * stride  # image u of column
    ys = torch.arange(h, dtype=torch.float64) * stride
    feat = torch.stack([xs.expand(h, w), ys[:, None].expand(h, w)])[None]
    out = resample_feature_map(feat, (12, 20), stride, 1)
    u = torch.arange(20, dtype=torch.float64).clamp(max=stride * (w - 1))
    v = torch.arange(12, dtype=torch.float64).clamp(max=stride * (h - 1))
    torch.testing.assert_close(out[0, 0], u.expand(12, 20))
    torch.testing.assert_close(out[0, 1], v[:, None].expand(12, 20))
    half = resample_feature_map(feat, (6, 10), stride, 2)
    torch.testing.assert_close(
        half[0, 0],
        (2 * torch.arange(10.0, dtype=torch.float64)).clamp(max=16).expand(
            6, 10))
    assert resample_feature_map(feat, (h, w), stride, stride) is feat


def test_downsample_depth_map_takes_nearest_valid_depth():
    depth = torch.zeros(1, 8, 8)
    fg = torch.zeros(1, 8, 8, dtype=torch.bool)
    # output j (stride 4) pools image rows/cols [4j - 2, 4j + 2]
    depth[0, 0, 1] = 10.0  # output (0, 0) only
    depth[0, 2, 2] = 7.0  # outputs (0, 0), (0, 1), (1, 0), (1, 1)
    fg[0, 2, 2] = True
    depth[0, 5, 6] = 3.0  # output (1, 1) only
    depth[0, 0, 7] = 1.0  # column 7: beyond the last window (centre 4)
    out, fg_out = downsample_depth_map(depth, fg, 4)
    assert out.shape == fg_out.shape == (1, 2, 2)
    torch.testing.assert_close(out[0], torch.tensor([[7.0, 7.0], [7.0, 3.0]]))
    assert fg_out[0].tolist() == [[True, True], [True, False]]
    # LiDAR only where no window reaches -> nothing valid
    empty = torch.zeros(1, 8, 8)
    empty[0, 7, 7] = 5.0
    out_e, fg_e = downsample_depth_map(empty, None, 4)
    assert fg_e is None and out_e.sum() == 0
    same, same_fg = downsample_depth_map(depth, fg, 1)
    assert same is depth and same_fg is fg
    with pytest.raises(ValueError, match='stride'):
        downsample_depth_map(depth, fg, 0)
    with pytest.raises(ValueError, match='fg_mask'):
        downsample_depth_map(depth, fg[:, 1:], 4)


def _head(**kw):
    cfg = dict(
        type='DfMDepthHead',
        in_channels=2,
        depth_range=(2.0, 10.0),
        num_coarse_bins=5,
        num_bins=17,
        feat_stride=4,
        out_stride=1,
        loss_depth=dict(
            type='DfMDepthLoss', depth_range=(2.0, 10.0), num_bins=17))
    cfg.update(kw)
    return MODELS.build(cfg)


@pytest.mark.parametrize('out_stride', [1, 4])
def test_head_shapes_loss_and_prediction(out_stride):
    torch.manual_seed(0)
    head = _head(out_stride=out_stride)
    fused = torch.randn(2, 2, 5, 3, 4, requires_grad=True)
    coarse = head(fused)
    assert coarse.shape == (2, 5, 3, 4)
    prob = head.coarse_distribution(coarse)
    torch.testing.assert_close(prob.sum(1), torch.ones(2, 3, 4))
    fine = head.fine_logits(coarse, (12, 16))
    assert fine.shape == (2, 17, 12 // out_stride, 16 // out_stride)
    depth_map = torch.zeros(2, 12, 16)
    depth_map[:, 1::3, ::2] = torch.rand(2, 4, 8) * 7 + 2.5
    loss = head.loss_by_feat(coarse, depth_map, depth_map > 6)['loss_depth']
    loss.backward()
    assert torch.isfinite(loss) and loss > 0
    assert torch.isfinite(fused.grad).all() and fused.grad.abs().sum() > 0
    pred = head.predict_depth_map(coarse.detach(), (12, 16))
    assert pred.shape == (2, 12, 16)
    assert (pred >= 2.0).all() and (pred <= 10.0).all()


@pytest.mark.numerics
def test_head_batch_invariance_eval():
    torch.manual_seed(0)
    head = _head().eval().double()
    # float64: batch shapes pick other kernels, whose sums of K <= 54
    # (2 x 27) products differ by at most K * 2**-53 * sum|terms| ~ 1e-14
    fused = torch.randn(3, 2, 5, 3, 4, dtype=torch.float64)
    with torch.no_grad():
        batched = head.predict_depth_map(head(fused), (12, 16))
        for i in range(3):
            single = head.predict_depth_map(head(fused[i:i + 1]), (12, 16))
            torch.testing.assert_close(
                batched[i:i + 1], single, atol=1e-10, rtol=0)


def test_depth_and_spread_of_known_distributions():
    """``predict_depth_and_spread``: its depth is ``predict_depth_map``'s;
    the spread is the standard deviation of the fine distribution, checked
    against a direct computation on the fine logits (float64) and ~0 for a
    distribution peaked on one bin."""
    head = _head().double()
    coarse = torch.randn(2, 5, 12, 16, dtype=torch.float64)
    depth, spread = head.predict_depth_and_spread(coarse, (12, 16))
    torch.testing.assert_close(
        depth, head.predict_depth_map(coarse, (12, 16)), atol=1e-12, rtol=0)
    prob = head.fine_logits(coarse, (12, 16)).softmax(dim=1)
    centers = head.bin_centers.double()[None, :, None, None]
    var = (prob * (centers - depth[:, None])**2).sum(1)
    torch.testing.assert_close(spread, var.sqrt(), atol=1e-12, rtol=0)
    peaked = torch.full((1, 5, 12, 16), -50., dtype=torch.float64)
    peaked[:, 2] = 50.
    depth, spread = head.predict_depth_and_spread(peaked, (12, 16))
    # the fine bins beside the peak keep ~exp(-25) of the mass each, 0.5 m
    # away: a spread of ~sqrt(2 exp(-25)) x 0.5 m = 2.6e-6 m
    assert spread.max() < 1e-5
    torch.testing.assert_close(
        depth, torch.full_like(depth, 6.), atol=1e-6, rtol=0)


def test_head_bad_config_and_inputs_raise():
    with pytest.raises(ValueError, match='must equal'):
        _head(
            loss_depth=dict(
                type='DfMDepthLoss', depth_range=(2.0, 10.0), num_bins=16))
    with pytest.raises(ValueError, match='num_bins'):
        _head(num_bins=4)
    head = _head()
    with pytest.raises(ValueError, match=r'expected \(B, 2, 5'):
        head(torch.randn(1, 2, 4, 3, 4))
    with pytest.raises(ValueError, match='coarse_logits'):
        head.fine_logits(torch.randn(1, 4, 3, 4), (12, 16))
    with pytest.raises(ValueError, match='without loss_depth'):
        _head(loss_depth=None).loss_by_feat(
            torch.randn(1, 5, 3, 4), torch.zeros(1, 12, 16), None)


@pytest.mark.parametrize('fine_upsample', ['aligned', 'align_corners'])
@pytest.mark.parametrize('out_stride', [1, 2, 4])
def test_sparse_fine_logits_equal_the_dense_ones(out_stride, fine_upsample):
    """Catches the loss's sparse path (fine logits at the LiDAR pixels only,
    for memory) sampling other positions, another pixel order or other bin
    weights than the dense ``fine_logits``: equal in float64, where the only
    difference is the rounding of the grid coordinate (~1e-16 relative)."""
    torch.manual_seed(0)
    head = _head(out_stride=out_stride, fine_upsample=fine_upsample).double()
    coarse = torch.randn(2, 5, 3, 4, dtype=torch.float64)
    dense = head.fine_logits(coarse, (12, 16))  # (2, 17, H_o, W_o)
    pixels = torch.rand(2, *dense.shape[-2:]) < 0.3
    pixels[1] = False  # a sample without LiDAR
    pixels[1, 0, -1] = True
    sparse = head.fine_logits_at(coarse, pixels)
    expected = dense.permute(0, 2, 3, 1)[pixels]
    assert sparse.shape == expected.shape
    torch.testing.assert_close(sparse, expected, atol=1e-12, rtol=0)
    if out_stride == 1:
        # the loss on the same pixels (no LiDAR downsampling at stride 1)
        depth = torch.where(pixels, 6.0, 0.0).double()
        loss = head.loss_by_feat(coarse, depth, None)['loss_depth']
        torch.testing.assert_close(
            loss, head.loss_depth(dense, depth, None), atol=1e-12, rtol=0)


def _linear_align_corners(n_out: int, n_in: int) -> torch.Tensor:
    """``(n_out, n_in)`` weights of 1D linear interpolation with
    ``align_corners=True``: output ``i`` reads input ``i (n_in - 1) /
    (n_out - 1)``."""
    weights = torch.zeros(n_out, n_in, dtype=torch.float64)
    for i in range(n_out):
        src = i * (n_in - 1) / (n_out - 1) if n_out > 1 else 0.0
        low = min(int(src), n_in - 1)
        frac = src - low
        weights[i, low] += 1 - frac
        if frac > 0:
            weights[i, low + 1] += frac
    return weights


def _releases_fine_logits(coarse: torch.Tensor, num_bins: int,
                          out_hw) -> torch.Tensor:
    """The DfM release's fine logits by hand (its ``upsample_cost``,
    trilinear with ``align_corners=True``): the product of the three 1D
    interpolations, bins ``j -> j (D_c - 1) / (D_f - 1)``, rows ``v -> v (h
    - 1) / (H - 1)``, columns ``u -> u (w - 1) / (W - 1)``."""
    _, num_coarse, height, width = coarse.shape
    return torch.einsum('jd,yv,xu,bdvu->bjyx',
                        _linear_align_corners(num_bins, num_coarse),
                        _linear_align_corners(out_hw[0], height),
                        _linear_align_corners(out_hw[1], width), coarse)


@pytest.mark.parametrize('out_stride', [1, 2, 4])
def test_align_corners_fine_upsample_hand_computed(out_stride):
    """``fine_upsample='align_corners'``: the fine logits, distribution and
    depth map of the release's upsampling by ``feat_stride / out_stride``
    (float64 reference built from the index maps). The default differs
    inside the map: output column ``u`` reads ``u / 4`` there, ``u 3 / 15``
    here (column 8: 2.0 against 1.6).

    Catches a half-pixel (``align_corners=False``) or stride-aligned
    spatial map, the bins interpolated otherwise, and an output of another
    size than the coarse grid times the factor."""
    torch.manual_seed(1)
    head = _head(out_stride=out_stride, fine_upsample='align_corners')
    head = head.double()
    coarse = torch.randn(2, 5, 3, 4, dtype=torch.float64)
    out_hw = (12 // out_stride, 16 // out_stride)
    expected = _releases_fine_logits(coarse, 17, out_hw)
    fine = head.fine_logits(coarse, (12, 16))
    assert fine.shape == (2, 17, *out_hw)
    torch.testing.assert_close(fine, expected, atol=1e-12, rtol=0)
    torch.testing.assert_close(
        head.fine_distribution(coarse, (12, 16)),
        expected.softmax(dim=1),
        atol=1e-12,
        rtol=0)
    depth = torch.einsum('bjyx,j->byx', expected.softmax(dim=1),
                         head.bin_centers.double())
    if out_stride == 1:
        torch.testing.assert_close(
            head.predict_depth_map(coarse, (12, 16)),
            depth,
            atol=1e-12,
            rtol=0)
        aligned = _head(out_stride=1).double().fine_logits(coarse, (12, 16))
        assert (aligned - fine).abs().max() > 0.1
    else:
        assert head.predict_depth_map(coarse, (12, 16)).shape == (2, 12, 16)


def test_align_corners_is_the_releases_interpolate_call():
    """With ``D_f = 4 D_c`` (the release's 72 -> 288) the fine logits are
    ``F.interpolate(scale_factor=4, mode='trilinear', align_corners=True)``
    of the ``(B, 1, D_c, h, w)`` logits, to the last bit."""
    torch.manual_seed(2)
    head = DfMDepthHead(
        1,
        with_conv=False,
        depth_range=(2.0, 10.0),
        num_coarse_bins=5,
        num_bins=20,
        feat_stride=4,
        out_stride=1,
        fine_upsample='align_corners')
    coarse = torch.randn(2, 5, 3, 4)
    release = F.interpolate(
        coarse[:, None], scale_factor=4, mode='trilinear',
        align_corners=True)[:, 0]
    torch.testing.assert_close(
        head.fine_logits(coarse, (12, 16)), release, atol=0, rtol=0)


def test_align_corners_bad_sizes_raise():
    with pytest.raises(ValueError, match='must divide feat_stride'):
        _head(out_stride=3, fine_upsample='align_corners')
    with pytest.raises(ValueError, match='fine_upsample'):
        _head(fine_upsample='trilinear')
    head = _head(fine_upsample='align_corners')
    coarse = torch.randn(1, 5, 3, 4)
    with pytest.raises(ValueError, match=r'must be \(12, 16\)'):
        head.fine_logits(coarse, (12, 15))
    with pytest.raises(ValueError, match=r'must be \(12, 16\)'):
        head.fine_logits_at(coarse, torch.ones(1, 11, 16, dtype=torch.bool))
