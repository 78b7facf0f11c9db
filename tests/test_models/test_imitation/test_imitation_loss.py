import pytest
import torch
from mmdet3d.registry import MODELS
from mmdet3d.structures import LiDARInstance3DBoxes

from dfm.models.imitation import (ChannelScaleNorm, FeatureImitation,
                                  inbox_bev_mask)

# 1 m cells, centres x = 1..8, y = -2..1, 3 heights: (nz, ny, nx) = (3, 4, 8)
RANGE = (0.5, -2.5, -1.0, 8.5, 1.5, 2.0)
VOXEL = (1.0, 1.0, 1.0)
GRID = (3, 4, 8)
BEV_C, VOL_C = 4, 3
# covers the cells x = 2..4, y = -1..0 (centre (3, -0.5), 3.4 x 2.4 m)
BOX = LiDARInstance3DBoxes(
    torch.tensor([[3.0, -0.5, -1.0, 3.4, 2.4, 1.5, 0.0]], dtype=torch.float64))
FAR_BOX = LiDARInstance3DBoxes(
    torch.tensor([[7.0, 1.0, -1.0, 0.5, 0.5, 1.5, 0.3]], dtype=torch.float64))
PAIRS = [
    dict(name='bev', channels=BEV_C, adapter='conv2d', loss_weight=1.0),
    dict(name='volume', channels=VOL_C, adapter='conv3d', loss_weight=1.0),
]


def _imitation(pairs=PAIRS, **kwargs) -> FeatureImitation:
    return MODELS.build(
        dict(
            type='FeatureImitation',
            pairs=pairs,
            point_cloud_range=RANGE,
            voxel_size=VOXEL,
            **kwargs))


def _identity_adapters(module: FeatureImitation) -> None:
    with torch.no_grad():
        for pair in module.pairs.values():
            weight = pair.adapter.weight
            weight.zero_()
            weight.view(weight.shape[0],
                        weight.shape[1]).copy_(torch.eye(weight.shape[0]))
            pair.adapter.bias.zero_()


def _teacher(batch=2, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return dict(
        bev=torch.rand(
            batch, BEV_C, *GRID[1:], generator=generator,
            dtype=torch.float64) + 0.5,
        volume=torch.rand(
            batch, VOL_C, *GRID, generator=generator, dtype=torch.float64) +
        0.5)


def test_zero_for_identical_normalized_features():
    module = _imitation().double().train()
    _identity_adapters(module)
    teacher = _teacher()
    # the scales before the update are the ones the targets are divided by
    for pair in module.pairs.values():
        pair.norm.scale.fill_(2.0)
    student = {k: v / 2.0 for k, v in teacher.items()}
    losses = module(student, teacher, [BOX, BOX])
    assert set(losses) == {'loss_imitation_bev', 'loss_imitation_volume'}
    for value in losses.values():
        assert value.item() == 0.0


def test_by_hand_value_inside_the_boxes_only():
    """Sample 0 has BOX (6 cells), sample 1 FAR_BOX (1 cell, (7, 1)); the
    student differs from the normalized teacher by d everywhere: the loss is
    w / B * n * 0.5 d^2 / max(n, 10) with n the in-box positions (volume:
    every height of an in-box column)."""
    module = _imitation(normalizer_min=10.0).double().eval()
    _identity_adapters(module)
    teacher = _teacher()
    d = 0.25
    student = {k: v + d for k, v in teacher.items()}
    losses = module(student, teacher, [BOX, FAR_BOX])
    mask = inbox_bev_mask([BOX, FAR_BOX], RANGE, VOXEL)
    assert mask.sum().item() == 7
    n_bev, n_vol = 7, 7 * GRID[0]
    assert losses['loss_imitation_bev'].item() == pytest.approx(
        n_bev * 0.5 * d**2 / 10 / 2, rel=1e-12)
    assert losses['loss_imitation_volume'].item() == pytest.approx(
        n_vol * 0.5 * d**2 / n_vol / 2, rel=1e-12)


def test_zero_when_every_difference_is_outside_the_boxes():
    module = _imitation().double().eval()
    _identity_adapters(module)
    teacher = _teacher()
    mask = inbox_bev_mask([BOX, BOX], RANGE, VOXEL)
    noise = torch.randn(2, 1, *GRID[1:], dtype=torch.float64)
    student = dict(
        bev=teacher['bev'] + noise * ~mask[:, None],
        volume=teacher['volume'] + noise[:, :, None] * ~mask[:, None, None])
    for value in module(student, teacher, [BOX, BOX]).values():
        assert value.item() == 0.0
    # 'full' compares everywhere
    full = _imitation([dict(p, mode='full') for p in PAIRS]).double().eval()
    _identity_adapters(full)
    for value in full(student, teacher, [BOX, BOX]).values():
        assert value.item() > 0


def test_empty_teacher_voxels_are_no_target():
    """Volume positions where the teacher is zero in every channel (empty
    voxels of its sparse volume) are left out, also from the count."""
    module = _imitation(normalizer_min=1.0).double().eval()
    _identity_adapters(module)
    teacher = _teacher(batch=1)
    teacher['volume'][:, :, 1:] = 0  # only height 0 is occupied
    student = {k: v + 1.0 for k, v in teacher.items()}
    loss = module(student, teacher, [BOX])['loss_imitation_volume']
    # 6 in-box columns x 1 occupied height, each 0.5 * 1^2, / 6 (B = 1)
    assert loss.item() == pytest.approx(0.5, rel=1e-12)


def test_adapter_on_selected_rows_is_the_1x1_convolution():
    module = _imitation().double()
    pair = module.pairs['volume']
    x = torch.randn(2, VOL_C, *GRID, dtype=torch.float64)
    full = pair.adapter(x).movedim(1, -1).reshape(-1, VOL_C)
    rows = pair.adapt(x.movedim(1, -1).reshape(-1, VOL_C))
    torch.testing.assert_close(rows, full, rtol=1e-12, atol=1e-12)


def test_gradients_reach_the_student_and_adapters_only():
    module = _imitation().train()
    teacher = {k: v.float() for k, v in _teacher().items()}
    student = {
        k: torch.randn(v.shape, requires_grad=True)
        for k, v in teacher.items()
    }
    teacher = {k: v.requires_grad_() for k, v in teacher.items()}
    losses = module(student, teacher, [BOX, FAR_BOX])
    sum(losses.values()).backward()
    for name in student:
        assert student[name].grad is not None and student[name].grad.any()
        assert teacher[name].grad is None
    for pair in module.pairs.values():
        assert pair.adapter.weight.grad.abs().sum() > 0
        assert pair.adapter.bias.grad.abs().sum() > 0
        # the scale is a buffer, moved by the update rule only
        assert not pair.norm.scale.requires_grad


def test_shape_and_config_errors():
    module = _imitation()
    teacher = {k: v.float() for k, v in _teacher().items()}
    with pytest.raises(ValueError, match="teacher features lack 'volume'"):
        module(teacher, dict(bev=teacher['bev']), [BOX, BOX])
    with pytest.raises(ValueError, match=r"student 'bev' features must be"):
        module(dict(teacher, bev=teacher['bev'][:, :2]), teacher, [BOX, BOX])
    with pytest.raises(ValueError, match='adapter must be one of'):
        _imitation([dict(PAIRS[0], adapter='linear')])
    with pytest.raises(ValueError, match='unknown keys'):
        _imitation([dict(PAIRS[0], kernel_size=3)])
    with pytest.raises(ValueError, match='unique'):
        _imitation([PAIRS[0], PAIRS[0]])


def test_channel_scale_update_rule():
    """momentum 0.75: every step is exact in binary floating point."""
    norm = ChannelScaleNorm(2, momentum=0.75).double().train()
    x = torch.tensor([[1.0, -4.0]] * 6 + [[3.0, 0.0]] * 6, dtype=torch.float64)
    # normalized with the scale before the update (ones)
    assert torch.equal(norm(x), x)
    # mean |x| per channel: (2, 2); 0.75 * 1 + 0.25 * 2
    assert norm.scale.tolist() == [1.25, 1.25]
    assert torch.equal(norm(x), x / 1.25)
    assert norm.scale.tolist() == [1.4375, 1.4375]
    # at most 10 rows: no update; eval mode: no update
    norm(x[:10])
    assert norm.scale.tolist() == [1.4375, 1.4375]
    norm.eval()
    norm(x)
    assert norm.scale.tolist() == [1.4375, 1.4375]
    with pytest.raises(ValueError, match=r'expected \(N, 2\) features'):
        norm(x[:, :1])
