"""Pure-PyTorch differentiable rotated IoU and the DfM rotated IoU 3D loss."""
import math

import numpy as np
import pytest
import torch
from mmcv.ops import box_iou_rotated
from mmdet3d.registry import MODELS
from shapely.geometry import Polygon

from dfm.geometry.rotated_boxes import (rotated_box_corners,
                                        rotated_intersection_2d,
                                        rotated_iou_2d, rotated_iou_3d)
from dfm.models.losses.rotated_iou import (DfMRotatedIoU3DLoss,
                                           diff_rotated_iou_2d,
                                           diff_rotated_iou_3d)


def random_boxes(num, generator, spread=4.):
    return torch.cat([
        torch.rand(num, 2, generator=generator) * spread,
        torch.rand(num, 2, generator=generator) * 3 + 0.2,
        (torch.rand(num, 1, generator=generator) - 0.5) * 4 * math.pi
    ],
                     dim=1)


def shapely_iou(box1, box2):
    p1 = Polygon(rotated_box_corners(torch.as_tensor(box1)).tolist())
    p2 = Polygon(rotated_box_corners(torch.as_tensor(box2)).tolist())
    inter = p1.intersection(p2).area
    return inter / (p1.area + p2.area - inter)


def special_pairs():
    """Named pairs of boxes (x, y, w, h, angle) and their exact IoU."""
    theta = 0.4
    c, s = math.cos(theta), math.sin(theta)

    def along(du, dv):  # offset in the local frame of a box turned by theta
        return du * c - dv * s, du * s + dv * c

    square = [1., 2., 2., 2., theta]
    pairs = {
        'identical': (square, square, 1.),
        'half_turn': (square, [1., 2., 2., 2., theta + math.pi], 1.),
        'parallel_shift': ([0., 0., 4., 2.,
                            theta], [*along(1., 0.5), 4., 2.,
                                     theta], 4.5 / 11.5),
        'contained': ([0.5, 0.5, 6., 5., 0.2], [0.7, 0.3, 1., 2.,
                                                -0.9], 2. / 30.),
        'cross': ([0., 0., 4., 1.,
                   theta], [0., 0., 4., 1., theta + math.pi / 2], 1. / 7.),
        'disjoint': ([0., 0., 1., 1., 0.3], [5., -3., 1., 2., 1.1], 0.),
        'shared_edge':
        (square, [1 + along(2., 0.)[0], 2 + along(2., 0.)[1], 2., 2.,
                  theta], 0.),
        'shared_half_edge':
        (square, [1 + along(2., 1.)[0], 2 + along(2., 1.)[1], 2., 2.,
                  theta], 0.),
        'shared_corner':
        (square, [1 + along(2., 2.)[0], 2 + along(2., 2.)[1], 2., 2.,
                  theta], 0.),
        'tiny_offset': ([0.01, 0.02, 2e-3, 1e-3, theta],
                        [0.01 + 1e-3 * c, 0.02 + 1e-3 * s, 2e-3, 1e-3,
                         theta], 1. / 3.),
        'octagon': ([0., 0., 2., 2., 0.], [0., 0., 2., 2., math.pi / 4],
                    (8 * (math.sqrt(2) - 1)) / (8 - 8 * (math.sqrt(2) - 1))),
    }
    return pairs


def test_corners_follow_mmcv_convention():
    box = torch.tensor([[1., 2., 4., 2., 0.5]])
    corners = rotated_box_corners(box)[0]
    # mmcv's box_iou_rotated docstring: corner A at local (-w/2, -h/2) is
    # (x - w/2 cos + h/2 sin, y - w/2 sin - h/2 cos)
    c, s = math.cos(0.5), math.sin(0.5)
    expected_a = [1 - 2 * c + 1 * s, 2 - 2 * s - 1 * c]
    torch.testing.assert_close(corners[2], torch.tensor(expected_a))
    # counter-clockwise: positive shoelace area equal to w * h
    x, y = corners[:, 0], corners[:, 1]
    area = 0.5 * (x * y.roll(-1) - y * x.roll(-1)).sum()
    assert area.item() == pytest.approx(8., rel=1e-6)


@pytest.mark.parametrize('name', list(special_pairs()))
def test_special_configurations(name):
    box1, box2, expected = special_pairs()[name]
    b1 = torch.tensor([box1], dtype=torch.float64)
    b2 = torch.tensor([box2], dtype=torch.float64)
    iou = rotated_iou_2d(b1, b2)
    assert iou.item() == pytest.approx(expected, abs=1e-9)
    assert rotated_iou_2d(b2, b1).item() == pytest.approx(expected, abs=1e-9)
    iou32 = rotated_iou_2d(b1.float(), b2.float())
    assert iou32.item() == pytest.approx(expected, abs=1e-5)
    if name != 'tiny_offset':
        # mmcv's CPU op fails on millimetre boxes (it gives 1/7 here): those
        # are checked against shapely in test_tiny_boxes_against_shapely
        mmcv_iou = box_iou_rotated(b1.float(), b2.float(), aligned=True)
        torch.testing.assert_close(iou32, mmcv_iou, atol=1e-4, rtol=0)


def test_matches_mmcv_on_random_boxes():
    gen = torch.Generator().manual_seed(0)
    b1, b2 = random_boxes(3000, gen), random_boxes(3000, gen)
    iou = rotated_iou_2d(b1, b2)
    expected = box_iou_rotated(b1, b2, aligned=True)
    assert ((expected > 0) & (expected < 1)).float().mean() > 0.4
    assert (expected == 0).any()
    torch.testing.assert_close(iou, expected, atol=1e-4, rtol=0)
    # also far from the origin
    shift = torch.tensor([60., -35., 0., 0., 0.])
    torch.testing.assert_close(
        rotated_iou_2d(b1 + shift, b2 + shift), expected, atol=1e-4, rtol=0)


def test_exact_against_shapely_in_float64():
    gen = torch.Generator().manual_seed(1)
    b1 = random_boxes(40, gen, spread=2.).double()
    b2 = random_boxes(40, gen, spread=2.).double()
    iou = rotated_iou_2d(b1, b2)
    expected = torch.tensor([shapely_iou(p, q) for p, q in zip(b1, b2)],
                            dtype=torch.float64)
    torch.testing.assert_close(iou, expected, atol=1e-10, rtol=0)


def test_tiny_boxes_against_shapely():
    gen = torch.Generator().manual_seed(9)
    b1 = random_boxes(40, gen, spread=2.).double() * 1e-3
    b2 = random_boxes(40, gen, spread=2.).double() * 1e-3
    b1[:, 4] *= 1e3
    b2[:, 4] *= 1e3
    expected = torch.tensor([shapely_iou(p, q) for p, q in zip(b1, b2)],
                            dtype=torch.float64)
    assert (expected > 0.05).sum() > 10
    torch.testing.assert_close(
        rotated_iou_2d(b1, b2), expected, atol=1e-9, rtol=0)
    torch.testing.assert_close(
        rotated_iou_2d(b1.float(), b2.float()).double(),
        expected,
        atol=1e-5,
        rtol=0)


def test_nearly_identical_boxes():
    # a box and itself with the angle one float32 step away (mmcv's CPU
    # box_iou_rotated returns values down to 0 for some such pairs)
    gen = torch.Generator().manual_seed(2)
    b1 = random_boxes(500, gen, spread=40.)
    b2 = b1.clone()
    b2[:, 4] = torch.nextafter(b1[:, 4], b1[:, 4] + 1)
    iou = rotated_iou_2d(b1, b2)
    assert iou.min().item() > 1 - 1e-5 and iou.max().item() <= 1


@pytest.mark.numerics
def test_batch_shapes_and_invariance():
    gen = torch.Generator().manual_seed(3)
    b1 = random_boxes(24, gen).reshape(2, 3, 4, 5)
    b2 = random_boxes(24, gen).reshape(2, 3, 4, 5)
    batched = rotated_iou_2d(b1, b2)
    assert batched.shape == (2, 3, 4)
    single = torch.stack([
        rotated_iou_2d(p[None], q[None])[0]
        for p, q in zip(b1.reshape(-1, 5), b2.reshape(-1, 5))
    ])
    torch.testing.assert_close(batched.reshape(-1), single)
    empty = torch.zeros(0, 5, requires_grad=True)
    out = rotated_iou_2d(empty, empty)
    assert out.shape == (0, )
    out.sum().backward()
    assert empty.grad.shape == (0, 5)


def test_gradient_finite_everywhere():
    pairs = list(special_pairs().values())
    b1 = torch.tensor([p[0] for p in pairs], requires_grad=True)
    b2 = torch.tensor([p[1] for p in pairs], requires_grad=True)
    gen = torch.Generator().manual_seed(4)
    r1 = random_boxes(500, gen).requires_grad_()
    r2 = random_boxes(500, gen).requires_grad_()
    same = random_boxes(50, gen).requires_grad_()
    zero = torch.zeros(3, 5, requires_grad=True)
    loss = (
        rotated_iou_2d(b1, b2).sum() + rotated_iou_2d(r1, r2).sum() +
        rotated_iou_2d(same, same).sum() + rotated_iou_2d(zero, zero).sum())
    loss.backward()
    for tensor in (b1, b2, r1, r2, same, zero):
        assert torch.isfinite(tensor.grad).all()
    # partial overlaps have a nonzero gradient
    partial = (rotated_iou_2d(r1, r2) > 0.05) & (rotated_iou_2d(r1, r2) < 0.9)
    assert (r1.grad[partial].abs().sum(1) > 0).all()


def test_gradcheck_float64():
    b1 = torch.tensor([[0., 0., 3., 2., 0.3], [1., 1., 2., 4., -0.7],
                       [0.5, 0.5, 6., 5., 0.2], [0., 0., 4., 1., 0.1]],
                      dtype=torch.float64,
                      requires_grad=True)
    b2 = torch.tensor([[1., 0.4, 2.5, 2., 1.1], [0.2, 1.5, 3., 1., 0.4],
                       [0.7, 0.3, 1., 2., -0.9], [0.3, 0.2, 4., 1., 1.5]],
                      dtype=torch.float64,
                      requires_grad=True)
    iou = rotated_iou_2d(b1, b2)
    assert ((iou > 0.01) & (iou < 0.99)).all()
    assert torch.autograd.gradcheck(rotated_iou_2d, (b1, b2))
    b3_1 = torch.cat([
        b1[:, :2],
        b1.new_tensor([[0.], [1.], [2.], [0.]]), b1[:, 2:4],
        b1.new_tensor([[1.], [2.], [1.], [3.]]), b1[:, 4:]
    ], 1).detach().requires_grad_()
    b3_2 = torch.cat([
        b2[:, :2],
        b2.new_tensor([[0.5], [0.], [2.2], [1.]]), b2[:, 2:4],
        b2.new_tensor([[1.5], [2.], [0.5], [2.]]), b2[:, 4:]
    ], 1).detach().requires_grad_()
    assert (rotated_iou_3d(b3_1, b3_2) > 0.01).all()
    assert torch.autograd.gradcheck(rotated_iou_3d, (b3_1, b3_2))


def test_iou_3d_hand_computed():
    # (x, y, z, x_size, y_size, z_size, yaw), z the centre height
    base = [1., 2., 0., 4., 2., 2., 0.6]
    cases = [
        ([1., 2., 1., 4., 2., 2., 0.6], 1. / 3.),  # half the height
        ([1., 2., 0., 4., 2., 1., 0.6], 0.5),  # nested heights
        ([1., 2., 2., 4., 2., 2., 0.6], 0.),  # stacked, touching
        ([1., 2., 0., 4., 2., 2., 0.6 + math.pi], 1.),
        (base, 1.),
    ]
    b1 = torch.tensor([base] * len(cases), dtype=torch.float64)
    b2 = torch.tensor([c[0] for c in cases], dtype=torch.float64)
    torch.testing.assert_close(
        rotated_iou_3d(b1, b2),
        torch.tensor([c[1] for c in cases], dtype=torch.float64))


def test_iou_3d_matches_mmcv_bev_times_height():
    gen = torch.Generator().manual_seed(5)
    bev1, bev2 = random_boxes(1000, gen), random_boxes(1000, gen)
    z1 = torch.rand(1000, 2, generator=gen) * torch.tensor([2., 3.]) + 0.1
    z2 = torch.rand(1000, 2, generator=gen) * torch.tensor([2., 3.]) + 0.1
    b1 = torch.cat(
        [bev1[:, :2], z1[:, :1], bev1[:, 2:4], z1[:, 1:], bev1[:, 4:]], 1)
    b2 = torch.cat(
        [bev2[:, :2], z2[:, :1], bev2[:, 2:4], z2[:, 1:], bev2[:, 4:]], 1)
    inter_bev = box_iou_rotated(
        bev1, bev2, mode='iof', aligned=True) * bev1[:, 2] * bev1[:, 3]
    height = (torch.minimum(z1[:, 0] + z1[:, 1] / 2, z2[:, 0] + z2[:, 1] / 2) -
              torch.maximum(z1[:, 0] - z1[:, 1] / 2,
                            z2[:, 0] - z2[:, 1] / 2)).clamp(min=0)
    inter = inter_bev * height
    volume1 = b1[:, 3] * b1[:, 4] * b1[:, 5]
    volume2 = b2[:, 3] * b2[:, 4] * b2[:, 5]
    expected = inter / (volume1 + volume2 - inter)
    assert (expected > 0.05).sum() > 100
    torch.testing.assert_close(
        rotated_iou_3d(b1, b2), expected, atol=1e-4, rtol=0)
    torch.testing.assert_close(
        rotated_intersection_2d(bev1, bev2), inter_bev, atol=1e-4, rtol=1e-4)


def test_bad_inputs():
    box = torch.zeros(3, 5)
    with pytest.raises(ValueError, match=r'same shape \(\.\.\., 5\)'):
        rotated_iou_2d(box, torch.zeros(2, 5))
    with pytest.raises(ValueError, match=r'\(\.\.\., 7\)'):
        rotated_iou_3d(box, box)
    with pytest.raises(ValueError, match='floating point'):
        rotated_iou_2d(box.long(), box.long())
    with pytest.raises(ValueError, match='boxes2: contains non-finite'):
        rotated_iou_2d(box, torch.full((3, 5), float('nan')))
    with pytest.raises(ValueError, match='boxes1: box sizes must be >= 0'):
        rotated_iou_2d(torch.tensor([[0., 0., -1., 1., 0.]]), box[:1])
    with pytest.raises(ValueError, match='torch.Tensor'):
        rotated_iou_2d(np.zeros((1, 5)), box[:1])


def test_dispatch_on_cpu_is_differentiable_and_exact():
    """On CPU ``diff_rotated_iou_2d`` / ``_3d`` (what the IoU loss calls)
    give the exact IoU (float64, against shapely's polygons, times the
    height overlap in 3D) and a gradient for both boxes.

    Catches (verified) a CPU dispatch to mmcv's ``box_iou_rotated`` (float32
    values, no gradient) and a dispatch that detaches the boxes (no
    gradient reaches the predicted boxes). The comparison of the function
    with :func:`rotated_iou_2d` that this test replaces could see neither
    a wrong value nor a missing gradient common to both."""
    gen = torch.Generator().manual_seed(6)
    b1 = random_boxes(50, gen, spread=2.).double().requires_grad_(True)
    b2 = random_boxes(50, gen, spread=2.).double().requires_grad_(True)
    iou = diff_rotated_iou_2d(b1, b2)
    expected = torch.tensor(
        [shapely_iou(p, q) for p, q in zip(b1.detach(), b2.detach())],
        dtype=torch.float64)
    assert ((expected > 0) & (expected < 1)).sum() > 10
    torch.testing.assert_close(iou.detach(), expected, atol=1e-10, rtol=0)
    grad1, grad2 = torch.autograd.grad(iou.sum(), (b1, b2))
    assert grad1.abs().sum() > 0 and grad2.abs().sum() > 0

    z = torch.rand(50, 4, generator=gen, dtype=torch.float64) + 0.5
    b3_1 = torch.cat([b1[:, :2], z[:, :1], b1[:, 2:4], z[:, 1:2], b1[:, 4:]],
                     1)
    b3_2 = torch.cat([b2[:, :2], z[:, 2:3], b2[:, 2:4], z[:, 3:], b2[:, 4:]],
                     1)
    iou_3d = diff_rotated_iou_3d(b3_1, b3_2)
    area1, area2 = b1[:, 2] * b1[:, 3], b2[:, 2] * b2[:, 3]
    inter_bev = expected * (area1 + area2).detach() / (1 + expected)
    top = torch.minimum(z[:, 0] + z[:, 1] / 2, z[:, 2] + z[:, 3] / 2)
    bottom = torch.maximum(z[:, 0] - z[:, 1] / 2, z[:, 2] - z[:, 3] / 2)
    inter = inter_bev * (top - bottom).clamp(min=0)
    volumes = area1.detach() * z[:, 1] + area2.detach() * z[:, 3]
    torch.testing.assert_close(
        iou_3d.detach(), inter / (volumes - inter), atol=1e-10, rtol=0)
    grad1, grad2 = torch.autograd.grad(iou_3d.sum(), (b1, b2))
    assert grad1.abs().sum() > 0 and grad2.abs().sum() > 0


@pytest.mark.skipif(not torch.cuda.is_available(), reason='needs CUDA')
def test_cuda_op_agrees_with_torch_implementation():
    gen = torch.Generator().manual_seed(7)
    b1, b2 = random_boxes(500, gen), random_boxes(500, gen)
    z = torch.rand(500, 2, generator=gen) + 0.5
    b3_1 = torch.cat([b1[:, :2], z[:, :1], b1[:, 2:4], z[:, 1:], b1[:, 4:]], 1)
    b3_2 = torch.cat([b2[:, :2], z[:, 1:], b2[:, 2:4], z[:, :1], b2[:, 4:]], 1)
    torch.testing.assert_close(
        diff_rotated_iou_3d(b3_1.cuda(), b3_2.cuda()).cpu(),
        rotated_iou_3d(b3_1, b3_2),
        atol=1e-4,
        rtol=0)


def test_loss_registered_and_reductions():
    loss_fn = MODELS.build(
        dict(type='DfMRotatedIoU3DLoss', reduction='mean', loss_weight=2.))
    assert isinstance(loss_fn, DfMRotatedIoU3DLoss)
    assert MODELS.get('RotatedIoU3DLoss') is not DfMRotatedIoU3DLoss
    gen = torch.Generator().manual_seed(8)
    pred = torch.cat([
        torch.rand(6, 3, generator=gen),
        torch.rand(6, 3, generator=gen) + 1,
        torch.rand(6, 1, generator=gen)
    ], 1)
    target = pred + 0.3 * torch.rand(6, 7, generator=gen)
    per_box = 1 - rotated_iou_3d(pred, target)
    assert (per_box > 0).all()
    weight = torch.tensor([1., 0., 2., 1., 0.5, 0.])
    torch.testing.assert_close(
        loss_fn(pred, target, reduction_override='none'), 2 * per_box)
    torch.testing.assert_close(
        loss_fn(pred, target, reduction_override='sum'), 2 * per_box.sum())
    torch.testing.assert_close(loss_fn(pred, target), 2 * per_box.mean())
    torch.testing.assert_close(
        loss_fn(pred, target, weight, avg_factor=4.),
        2 * (per_box * weight).sum() / 4)
    torch.testing.assert_close(
        loss_fn(pred, target, weight[:, None].expand(6, 7)),
        2 * (per_box * weight).mean())
    zero_weight = loss_fn(pred.requires_grad_(), target, torch.zeros(6))
    assert zero_weight.item() == 0
    zero_weight.backward()
    with pytest.raises(ValueError, match='reduction_override'):
        loss_fn(pred, target, reduction_override='max')
    with pytest.raises(ValueError, match='reduction must be'):
        DfMRotatedIoU3DLoss(reduction='avg')


def test_loss_decreases_towards_target():
    target = torch.tensor([[10., -2., -0.8, 3.9, 1.6, 1.5, 0.7]])
    start = torch.tensor([[10.8, -1.5, -0.5, 3.0, 2.0, 1.2, 0.2]])
    params = start.clone().requires_grad_()
    loss_fn = DfMRotatedIoU3DLoss()
    optimizer = torch.optim.Adam([params], lr=0.05)
    losses = []
    for _ in range(30):
        optimizer.zero_grad()
        loss = loss_fn(params, target)
        loss.backward()
        assert torch.isfinite(params.grad).all()
        optimizer.step()
        losses.append(loss.item())
    assert losses[0] > 0.5 and losses[-1] < 0.1
    assert all(b < a for a, b in zip(losses[:15], losses[1:15]))
    assert (params.detach() - target).abs().max() < 0.15
