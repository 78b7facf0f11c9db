import pytest
import torch
from mmdet3d.registry import MODELS

from dfm.models.depth.depth_loss import DfMDepthLoss, soft_depth_target

RANGE, NB = (2.0, 9.0), 8  # centres 2, 3, ..., 9 (spacing 1 m)


def _loss(**kw):
    cfg = dict(type='DfMDepthLoss', depth_range=RANGE, num_bins=NB)
    cfg.update(kw)
    return MODELS.build(cfg)


def _depth_map():
    depth = torch.tensor([[[3.25, 0.0, 8.5], [2.0, 6.0, 9.0]],
                          [[0.0, 4.75, 12.0], [1.0, 5.5, 7.1]]])
    fg = torch.tensor([[[True, True, False], [False, True, False]],
                       [[False, True, True], [False, False, True]]])
    return depth, fg


def test_soft_target_is_tent_with_exact_expectation():
    centres = torch.linspace(*RANGE, NB)
    depth = torch.tensor([3.25, 2.0, 8.5, 9.0])
    target = soft_depth_target(depth, centres)
    torch.testing.assert_close(target[0, :3], torch.tensor([0.0, 0.75, 0.25]))
    assert target[1, 0] == 1 and target[1, 1:].sum() == 0
    torch.testing.assert_close(target.sum(1), torch.ones(4))
    torch.testing.assert_close(target @ centres, depth)


def test_gamma_zero_is_plain_soft_cross_entropy():
    torch.manual_seed(0)
    depth, fg = _depth_map()
    logits = torch.randn(2, NB, 2, 3)
    loss = _loss(gamma=0.0, fg_weight=1.0)(logits, depth, fg)
    valid = (depth >= 2) & (depth <= 9)
    assert int(valid.sum()) == 8  # 0 (none), 12 (far) and 1 (near) ignored
    log_q = logits.permute(0, 2, 3, 1)[valid].log_softmax(-1)
    target = soft_depth_target(depth[valid], torch.linspace(*RANGE, NB))
    manual = -(target * log_q).sum(-1).mean()
    torch.testing.assert_close(loss, manual)
    # probabilities as input give the same value
    torch.testing.assert_close(
        _loss(gamma=0.0, fg_weight=1.0, pred_type='probs')(logits.softmax(1),
                                                           depth, fg), manual)


def test_focal_term_matches_formula_and_downweights_easy_pixels():
    torch.manual_seed(1)
    depth, fg = _depth_map()
    logits = torch.randn(2, NB, 2, 3) * 2
    gamma = 2.0
    loss = _loss(gamma=gamma, fg_weight=1.0)(logits, depth, fg)
    valid = (depth >= 2) & (depth <= 9)
    log_q = logits.permute(0, 2, 3, 1)[valid].log_softmax(-1)
    target = soft_depth_target(depth[valid], torch.linspace(*RANGE, NB))
    manual = -(target * (1 - log_q.exp())**gamma * log_q).sum(-1).mean()
    torch.testing.assert_close(loss, manual)
    assert loss < _loss(gamma=0.0, fg_weight=1.0)(logits, depth, fg)


def test_soft_target_is_the_minimum_of_soft_cross_entropy():
    depth, fg = _depth_map()
    valid = (depth >= 2) & (depth <= 9)
    target = torch.zeros(2, 2, 3, NB)
    target[valid] = soft_depth_target(depth[valid], torch.linspace(*RANGE, NB))
    target[~valid] = 1.0 / NB
    target = target.permute(0, 3, 1, 2)
    loss_fn = _loss(gamma=0.0, pred_type='probs')
    at_target = loss_fn(target, depth, fg)
    gen = torch.Generator().manual_seed(0)
    for _ in range(10):
        other = torch.rand(2, NB, 2, 3, generator=gen)
        other = other / other.sum(1, keepdim=True)
        for mix in (0.01, 0.3, 1.0):
            perturbed = (1 - mix) * target + mix * other
            assert loss_fn(perturbed, depth, fg) > at_target
    # focal version: the target also beats shifted / flattened guesses
    focal = _loss(gamma=2.0, pred_type='probs')
    shifted = torch.roll(target, 1, dims=1)
    uniform = torch.full_like(target, 1.0 / NB)
    for guess in (shifted, uniform):
        assert focal(guess, depth, fg) > focal(target, depth, fg)


def test_loss_decreases_under_optimization():
    torch.manual_seed(0)
    depth, fg = _depth_map()
    logits = torch.zeros(2, NB, 2, 3, requires_grad=True)
    loss_fn = _loss()
    opt = torch.optim.Adam([logits], lr=0.3)
    history = []
    for _ in range(20):
        opt.zero_grad()
        loss = loss_fn(logits, depth, fg)
        loss.backward()
        opt.step()
        history.append(float(loss))
    assert history[-1] < 0.2 * history[0]
    # the optimized distribution puts its mass around the targets
    centres = torch.linspace(*RANGE, NB)
    expected = torch.einsum('bdhw,d->bhw', logits.detach().softmax(1), centres)
    valid = (depth >= 2) & (depth <= 9)
    assert (expected[valid] - depth[valid]).abs().max() < 0.3


def test_foreground_weight_scales_foreground_pixels():
    torch.manual_seed(0)
    depth, _ = _depth_map()
    logits = torch.randn(2, NB, 2, 3, requires_grad=True)
    loss_fn = _loss(fg_weight=5.0, bg_weight=1.0)
    none = torch.zeros_like(depth, dtype=torch.bool)
    every = torch.ones_like(depth, dtype=torch.bool)
    base = loss_fn(logits, depth, none)
    torch.testing.assert_close(loss_fn(logits, depth, every), 5 * base)
    torch.testing.assert_close(loss_fn(logits, depth, None), base)
    one = none.clone()
    one[0, 1, 1] = True  # a valid pixel (6.0 m)
    grad_bg, = torch.autograd.grad(loss_fn(logits, depth, none), logits)
    grad_fg, = torch.autograd.grad(loss_fn(logits, depth, one), logits)
    torch.testing.assert_close(grad_fg[0, :, 1, 1], 5 * grad_bg[0, :, 1, 1])
    torch.testing.assert_close(grad_fg[1], grad_bg[1])
    # ignored pixels get no gradient
    assert grad_bg[0, :, 0, 1].abs().sum() == 0  # no LiDAR
    assert grad_bg[1, :, 0, 2].abs().sum() == 0  # beyond the range


def test_empty_valid_mask_gives_zero_loss_with_gradient():
    logits = torch.randn(1, NB, 2, 3, requires_grad=True)
    depth = torch.zeros(1, 2, 3)
    depth[0, 0, 0] = 30.0  # out of range only
    loss = _loss()(logits, depth, depth > 0)
    assert loss == 0
    loss.backward()
    assert torch.equal(logits.grad, torch.zeros_like(logits))


def test_batch_is_pixel_weighted_not_sample_weighted():
    torch.manual_seed(0)
    depth, fg = _depth_map()
    logits = torch.randn(2, NB, 2, 3)
    loss_fn = _loss()
    n0 = int(((depth[0] >= 2) & (depth[0] <= 9)).sum())
    n1 = int(((depth[1] >= 2) & (depth[1] <= 9)).sum())
    whole = loss_fn(logits, depth, fg)
    parts = (loss_fn(logits[:1], depth[:1], fg[:1]) * n0 +
             loss_fn(logits[1:], depth[1:], fg[1:]) * n1) / (
                 n0 + n1)
    torch.testing.assert_close(whole, parts)


def test_bad_inputs_raise():
    depth, fg = _depth_map()
    loss_fn = _loss()
    logits = torch.randn(2, NB, 2, 3)
    with pytest.raises(ValueError, match='pred: expected'):
        loss_fn(logits[:, 1:], depth, fg)
    with pytest.raises(ValueError, match='depth_map: expected'):
        loss_fn(logits, depth[:, :1], fg)
    with pytest.raises(ValueError, match='fg_mask'):
        loss_fn(logits, depth, fg[:1])
    bad = depth.clone()
    bad[0, 0, 0] = float('nan')
    with pytest.raises(ValueError, match='finite'):
        loss_fn(logits, bad, fg)
    with pytest.raises(ValueError, match='pred_type'):
        DfMDepthLoss(pred_type='log_probs')
