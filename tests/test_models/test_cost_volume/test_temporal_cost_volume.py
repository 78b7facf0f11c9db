import math

import numpy as np
import pytest
import torch
from mmdet3d.registry import MODELS

from dfm.geometry import depth_bin_centers
from dfm.models.cost_volume import SplitConv3d, TemporalCostVolume

P2 = torch.tensor([[7.215377e+02, 0.0, 6.095593e+02, 4.485728e+01],
                   [0.0, 7.215377e+02, 1.728540e+02, 2.163791e-01],
                   [0.0, 0.0, 1.0, 2.745884e-03], [0.0, 0.0, 0.0, 1.0]],
                  dtype=torch.float64)
EYE = torch.eye(4, dtype=torch.float64)


def _small_cam2img(focal=8.0, cx=9.0, cy=5.0):
    """Pinhole for a ~20x12 image (stride 1)."""
    mat = torch.eye(4, dtype=torch.float64)
    mat[0, 0] = mat[1, 1] = focal
    mat[0, 2], mat[1, 2] = cx, cy
    return mat


def _pose(yaw_deg=0.0, t=(0.0, 0.0, 0.0)):
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    mat = torch.eye(4, dtype=torch.float64)
    mat[:3, :3] = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]],
                               dtype=torch.float64)
    mat[:3, 3] = torch.tensor(t, dtype=torch.float64)
    return mat


def _neck(depths=(2.0, 8.0, 4), stride=1):
    return TemporalCostVolume(
        depth_cfg=dict(min=depths[0], max=depths[1], num_bins=depths[2]),
        stride=stride)


def test_registered_and_depth_buffer_shared_with_depth_bins():
    """The default candidate depths are the paper's 72 over [2, 59.6] m,
    both ends included (hand-computed: ``2 + 57.6 i / 71``), and the same
    centres as the depth head's (``depth_bin_centers``).

    Catches (verified) centres of half-open bins (``2 + 57.6 (i + 0.5) /
    72``) in ``depth_bin_centers``, which the comparison with
    ``depth_bin_centers`` alone cannot see."""
    neck = MODELS.build(dict(type='TemporalCostVolume'))
    assert isinstance(neck, TemporalCostVolume)
    hand = 2.0 + 57.6 * np.arange(72) / 71
    # float32 centres of values up to 59.6: 4e-6 rounding
    np.testing.assert_allclose(neck.depths.numpy(), hand, rtol=0, atol=1e-5)
    torch.testing.assert_close(neck.depths, depth_bin_centers(2.0, 59.6, 72))
    assert neck.num_depths == 72 and neck.stride == 4
    assert 'depths' not in neck.state_dict()
    assert 'depths' in dict(neck.named_buffers())
    assert isinstance(
        MODELS.build(
            dict(
                type='SplitConv3d',
                cur_channels=2,
                warp_channels=2,
                out_channels=3)), SplitConv3d)


@pytest.mark.parametrize('cam2img, stride, hw',
                         [(P2, 4, (6, 9)), (_small_cam2img(), 1, (12, 20))])
def test_identity_pose_warps_current_features_onto_themselves(
        cam2img, stride, hw):
    neck = _neck(stride=stride)
    cur = torch.randn(2, 3, *hw)
    cams = cam2img.expand(2, 2, 4, 4)
    volume, valid = neck(cur, cur[:, None], cams, EYE.expand(2, 1, 4, 4))
    assert volume.shape == (2, 6, 4, *hw) and valid.shape == (2, 4, *hw)
    assert valid.all() and torch.isfinite(volume).all()
    expected = cur[:, :, None].expand(2, 3, 4, *hw)
    torch.testing.assert_close(volume[:, :3], expected, atol=0, rtol=0)
    torch.testing.assert_close(volume[:, 3:], expected, atol=1e-5, rtol=0)


def test_static_camera_with_identity_fallback_has_no_nan():
    """The pipeline's fallback: the current frame stands in for the
    preceding one with cur2prev = I; prev_feats equal cur_feats."""
    neck = _neck(depths=(2.0, 59.6, 72), stride=4)
    cur = torch.randn(1, 4, 8, 10, requires_grad=True)
    volume, valid = neck(cur, cur[:, None],
                         [[P2.numpy(), P2.numpy()]], [EYE.numpy()[None]])
    assert valid.all() and torch.isfinite(volume).all()
    volume.sum().backward()
    assert torch.isfinite(cur.grad).all()


def test_lateral_translation_shifts_by_integer_disparity():
    """f = 8 px, baseline 1 m: disparity f b / d = 4, 2, 1 px at d = 2, 4, 8;
    the warped feature at (u, d) is exactly the preceding one at u - f b / d.
    """
    neck = TemporalCostVolume(
        depth_cfg=dict(min=2.0, max=8.0, num_bins=4), stride=1)
    neck.depths = torch.tensor([2.0, 4.0, 8.0, 1e9])  # the last: far away
    cam = _small_cam2img()
    prev = torch.randn(1, 1, 2, 12, 20)
    cur2prev = _pose(t=(-1.0, 0.0, 0.0))  # preceding camera 1 m to the right
    warped, valid = neck.warp(prev, cam.expand(1, 2, 4, 4), cur2prev[None,
                                                                     None])
    for k, disparity in enumerate([4, 2, 1]):
        torch.testing.assert_close(
            warped[0, :, k, :, disparity:],
            prev[0, 0, :, :, :-disparity],
            atol=1e-5,
            rtol=0)
        assert not valid[0, k, :, :disparity].any()
        assert valid[0, k, :, disparity:].all()
        assert (warped[0, :, k, :, :disparity] == 0).all()
    torch.testing.assert_close(warped[0, :, 3], prev[0, 0], atol=1e-4, rtol=0)


def test_validity_mask_behind_camera_and_outside():
    neck = _neck()
    cam = _small_cam2img()
    prev = torch.rand(1, 2, 2, 12, 20) + 1  # strictly positive features
    # frame 1 faces backwards: everything is behind it;
    # frame 2 moved 3 m sideways: most candidates fall outside
    poses = torch.stack([_pose(yaw_deg=180.0), _pose(t=(-3.0, 0.0, 0.0))])
    frames, valid = neck.warp_frames(prev, cam.expand(1, 3, 4, 4), poses[None])
    assert not valid[0, 0].any() and (frames[0, 0] == 0).all()
    disparity = 8.0 * 3.0 / neck.depths  # 12, 6, 4, 3 px
    us = torch.arange(20.0)
    expected = (us[None, :] - disparity[:, None]
                >= 0)[:, None, :].expand(4, 12, 20)
    assert torch.equal(valid[0, 1], expected)
    assert ((frames[0, 1] > 0) == expected).all()
    assert torch.isfinite(frames).all()


def test_img_shape_limits_validity_to_the_unpadded_image():
    neck = _neck(stride=4)
    cam = _small_cam2img(focal=30.0, cx=20.0, cy=10.0)
    prev = torch.rand(2, 1, 2, 6, 12) + 1
    args = (cam.expand(2, 2, 4, 4), EYE.expand(2, 1, 4, 4))
    _, full = neck.warp(prev, *args)
    assert full.all()
    # sample 0: image 21 x 30 inside the 24 x 48 padded frame (feature
    # u <= 29/4 = 7.25, v <= 5); sample 1: the whole frame
    warped, valid = neck.warp(prev, *args, img_shape=[(21, 30), (24, 48)])
    us = torch.arange(12.0)[None, :].expand(6, 12)
    vs = torch.arange(6.0)[:, None].expand(6, 12)
    assert torch.equal(valid[0], ((us <= 7.25) & (vs <= 5.0)).expand(4, 6, 12))
    assert valid[1].all()
    assert (warped[0][:, ~valid[0]] == 0).all()
    with pytest.raises(ValueError, match='img_shape'):
        neck.warp(prev, *args, img_shape=(25, 48))
    with pytest.raises(ValueError, match='img_shape'):
        neck.warp(prev, *args, img_shape=[(21, 30)])


def test_two_preceding_frames_average_where_valid():
    neck = _neck()
    cam = _small_cam2img()
    prev = torch.rand(1, 2, 3, 12, 20) + 1
    poses = torch.stack([_pose(t=(-1.0, 0, 0)), _pose(t=(-3.0, 0, 0))])
    frames, frame_valid = neck.warp_frames(prev, cam.expand(1, 3, 4, 4),
                                           poses[None])
    warped, valid = neck.warp(prev, cam.expand(1, 3, 4, 4), poses[None])
    assert warped.shape == (1, 3, 4, 12, 20)
    assert torch.equal(valid, frame_valid.any(dim=1))
    both = frame_valid[:, 0] & frame_valid[:, 1]
    only_first = frame_valid[:, 0] & ~frame_valid[:, 1]
    assert both.any() and only_first.any() and (~valid).any()
    mean = (frames[:, 0] + frames[:, 1]) / 2
    torch.testing.assert_close(
        warped.permute(1, 0, 2, 3, 4)[:, both],
        mean.permute(1, 0, 2, 3, 4)[:, both])
    torch.testing.assert_close(
        warped.permute(1, 0, 2, 3, 4)[:, only_first],
        frames[:, 0].permute(1, 0, 2, 3, 4)[:, only_first])
    assert (warped.permute(1, 0, 2, 3, 4)[:, ~valid] == 0).all()
    volume, _ = neck(prev[:, 0], prev, cam.expand(1, 3, 4, 4), poses[None])
    torch.testing.assert_close(volume[:, 3:], warped)


def _augmented_cam(scale, x0, y0, flip, width):
    """Per-sample augmented P2 at image resolution (conventions.md)."""
    aug = torch.eye(4, dtype=torch.float64)
    aug[0, 0] = aug[1, 1] = scale
    aug[0, 2], aug[1, 2] = (scale - 1) * 0.5 - x0, (scale - 1) * 0.5 - y0
    mirror = torch.eye(4, dtype=torch.float64)
    if flip:
        f = torch.eye(4, dtype=torch.float64)
        f[0, 0], f[0, 2] = -1.0, width - 1.0
        aug = aug @ f
        mirror[0, 0] = -1.0
    return aug @ P2 @ mirror


@pytest.mark.numerics
def test_batch_invariance_with_different_augmentations_and_poses():
    torch.manual_seed(0)
    neck = _neck(depths=(2.0, 40.0, 5), stride=4)
    cams = torch.stack([
        torch.stack([
            _augmented_cam(1.0, 400.0, 120.0, False, 1242),
            _augmented_cam(1.0, 400.0, 120.0, False, 1242),
            _augmented_cam(1.0, 400.0, 120.0, False, 1242)
        ]),
        torch.stack([
            _augmented_cam(1.04, 380.0, 110.0, True, 1242),
            _augmented_cam(1.04, 380.0, 110.0, True, 1242),
            _augmented_cam(1.04, 380.0, 110.0, True, 1242)
        ]),
        torch.stack([
            _augmented_cam(0.96, 420.0, 100.0, False, 1242),
            _augmented_cam(0.96, 420.0, 100.0, False, 1242),
            _augmented_cam(0.96, 420.0, 100.0, False, 1242)
        ]),
    ])
    poses = torch.stack([
        torch.stack(
            [_pose(1.0, (0.1, 0.0, -1.0)),
             _pose(2.0, (0.2, 0.0, -2.0))]),
        torch.stack([EYE, _pose(-3.0, (-0.3, 0.05, -1.5))]),
        torch.stack(
            [_pose(7.3, (0.21, 0.06, 0.96)),
             _pose(0.5, (0.0, 0.0, -0.5))]),
    ])
    cur = torch.randn(3, 4, 10, 16)
    prev = torch.randn(3, 2, 4, 10, 16)
    shapes = [(40, 64), (37, 60), (40, 61)]
    volume, valid = neck(cur, prev, cams, poses, img_shape=shapes)
    assert valid.any() and not valid.all()
    for b in range(3):
        single, single_valid = neck(
            cur[b:b + 1],
            prev[b:b + 1],
            cams[b:b + 1],
            poses[b:b + 1],
            img_shape=shapes[b])
        torch.testing.assert_close(volume[b:b + 1], single, atol=1e-6, rtol=0)
        assert torch.equal(valid[b:b + 1], single_valid)
    # samples differ, so a result built from sample 0's metas would not pass
    other, _ = neck(
        cur[1:2], prev[1:2], cams[:1], poses[:1], img_shape=shapes[0])
    assert not torch.allclose(other, volume[1:2])


def test_pipeline_lists_equal_tensors():
    neck = _neck(stride=4)
    cams = torch.stack([P2, P2 * torch.tensor([1.0, 1.0, 1.0, 1.0])])
    cur2prev = _pose(1.0, (0.0, 0.0, -1.0))[None]
    prev = torch.randn(1, 1, 2, 6, 9)
    from_tensor = neck.warp(prev, cams[None], cur2prev[None])
    from_lists = neck.warp(prev, [[c.numpy() for c in cams]],
                           [cur2prev.numpy()])
    for a, b in zip(from_tensor, from_lists):
        assert torch.equal(a, b)


def test_gradients_reach_both_feature_maps_and_gradcheck():
    neck = _neck(depths=(2.0, 8.0, 3))
    cam = _small_cam2img(focal=3.0, cx=2.0, cy=1.5)
    poses = torch.stack(
        [_pose(2.0, (-0.7, 0.1, -0.3)),
         _pose(-1.0, (0.4, 0.0, 0.2))])[None]
    cur = torch.randn(1, 2, 4, 5, requires_grad=True)
    prev = torch.randn(1, 2, 2, 4, 5, requires_grad=True)
    volume, valid = neck(cur, prev, cam.expand(1, 3, 4, 4), poses)
    assert valid.any() and not valid.all()
    (volume * torch.randn_like(volume)).sum().backward()
    assert cur.grad.abs().sum() > 0 and prev.grad.abs().sum() > 0
    assert prev.grad[:, 0].abs().sum() > 0 and prev.grad[:, 1].abs().sum() > 0

    def func(c, p):
        return neck(c, p, cam.expand(1, 3, 4, 4), poses)[0]

    assert torch.autograd.gradcheck(func,
                                    (cur.detach().double().requires_grad_(),
                                     prev.detach().double().requires_grad_()))


def test_mono_volume_is_a_broadcast_view():
    neck = _neck()
    cur = torch.randn(2, 3, 4, 5)
    mono = neck.mono_volume(cur)
    assert mono.shape == (2, 3, 4, 4, 5)
    assert mono.data_ptr() == cur.data_ptr() and mono.stride(2) == 0
    assert torch.equal(mono[:, :, 2], cur)


def _inputs(batch=2, num_prev=1, channels=2, hw=(6, 9)):
    return (torch.randn(batch, channels,
                        *hw), torch.randn(batch, num_prev, channels, *hw),
            P2.expand(batch, num_prev + 1, 4,
                      4).clone(), EYE.expand(batch, num_prev, 4, 4).clone())


def test_bad_inputs_raise():
    neck = _neck(stride=4)
    cur, prev, cams, poses = _inputs()
    with pytest.raises(ValueError, match='cur_feats .* disagree'):
        neck(cur[:1], prev, cams, poses)  # batch sizes
    with pytest.raises(ValueError, match='cur_feats .* disagree'):
        neck(cur[:, :1], prev, cams, poses)  # channels
    with pytest.raises(ValueError, match=r'cam2img: expected shape \(2, 2'):
        neck(cur, prev, cams[:, :1], poses)  # frame count
    with pytest.raises(ValueError, match=r'cur2prev: expected shape \(2, 1'):
        neck(cur, prev, cams, poses.expand(2, 2, 4, 4))
    with pytest.raises(ValueError, match='cam2img: expected 2 per-sample'):
        neck(cur, prev, [cams[0].numpy()], poses)
    with pytest.raises(ValueError, match='prev_feats'):
        neck(cur, prev[:, 0], cams, poses)
    # rigid poses and invertible projections are validated once per batch
    # by BatchGeometry (tests/test_structures); a non-finite pose still
    # cannot pass
    bad = poses.clone()
    bad[1, 0, 0, 3] = float('nan')
    with pytest.raises(ValueError, match='non-finite'):
        neck(cur, prev, cams, bad)
    for depth_cfg in (dict(min=0.0, max=10.0,
                           num_bins=4), dict(min=-1.0, max=10.0, num_bins=4)):
        with pytest.raises(ValueError, match='depth_min must be > 0'):
            TemporalCostVolume(depth_cfg=depth_cfg)
    with pytest.raises(ValueError, match='depth_cfg: expected keys'):
        TemporalCostVolume(depth_cfg=dict(min=1.0, max=2.0))
    with pytest.raises(ValueError, match='stride'):
        TemporalCostVolume(stride=0)


@pytest.mark.numerics
@pytest.mark.parametrize('kernel, padding, depths', [(3, 1, 6), (3, 0, 5),
                                                     ((5, 3, 3), (2, 1, 1), 7),
                                                     ((3, 1, 1), (1, 0, 0), 4),
                                                     (3, 1, 2), (3, 1, 1)])
@pytest.mark.parametrize('warp_channels', [0, 3])
def test_split_conv3d_equals_conv3d_on_the_concatenation(
        kernel, padding, depths, warp_channels):
    torch.manual_seed(0)
    # float64: the split and the concatenated conv sum K <= 525 (7 x 75)
    # products (weight gradients 588) in other orders, which differs by
    # at most K * 2**-53 * sum|terms| ~ 1e-12 (float32: 5e-5 measured)
    layer = SplitConv3d(4, warp_channels, 5, kernel, padding).double()
    cur = torch.randn(2, 4, 6, 7, dtype=torch.float64, requires_grad=True)
    shape = (2, warp_channels, depths, 6, 7)
    warped = (
        torch.randn(*shape, dtype=torch.float64, requires_grad=True)
        if warp_channels else None)
    volume = cur[:, :, None].expand(2, 4, depths, 6, 7)
    if warped is not None:
        volume = torch.cat([volume, warped], 1)
    expected = layer.conv(volume)
    out = layer(cur, warped, None if warped is not None else depths)
    assert out.shape == expected.shape
    torch.testing.assert_close(out, expected, atol=1e-10, rtol=0)
    grad = torch.randn_like(out)
    inputs = [cur] + ([warped] if warped is not None else [])
    params = list(layer.parameters())
    ref_grads = torch.autograd.grad(expected, inputs + params, grad)
    grads = torch.autograd.grad(out, inputs + params, grad)
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r, atol=1e-10, rtol=0)


def test_split_conv3d_on_the_cost_volume_halves():
    """SplitConv3d(cur, warp(...)) equals the same conv on forward(...)."""
    neck = _neck(depths=(2.0, 20.0, 6), stride=4)
    cur, prev, cams, _ = _inputs(channels=3)
    poses = _pose(2.0, (0.1, 0.0, -1.0)).expand(2, 1, 4, 4)
    layer = SplitConv3d(3, 3, 4)
    volume, _ = neck(cur, prev, cams, poses)
    warped, _ = neck.warp(prev, cams, poses)
    torch.testing.assert_close(
        layer(cur, warped), layer.conv(volume), atol=1e-5, rtol=1e-5)


def test_split_conv3d_bad_inputs():
    with pytest.raises(ValueError, match='padding'):
        SplitConv3d(2, 2, 2, kernel_size=3, padding=3)
    layer = SplitConv3d(2, 2, 2)
    with pytest.raises(ValueError, match='cur: expected'):
        layer(torch.randn(1, 3, 4, 4), torch.randn(1, 2, 3, 4, 4))
    with pytest.raises(ValueError, match='warped: expected'):
        layer(torch.randn(1, 2, 4, 4), torch.randn(1, 2, 3, 4, 5))
    with pytest.raises(ValueError, match='warped: expected'):
        layer(torch.randn(1, 2, 4, 4))
    mono = SplitConv3d(2, 0, 2)
    with pytest.raises(ValueError, match='num_depths'):
        mono(torch.randn(1, 2, 4, 4))
    with pytest.raises(ValueError, match='too small'):
        SplitConv3d(2, 0, 2, 3, 0)(torch.randn(1, 2, 4, 4), None, 2)


def test_numpy_pose_inputs_are_float64():
    neck = _neck(stride=4)
    cur, prev, cams, poses = _inputs(batch=1)
    cams32 = [np.asarray(cams[0].numpy(), dtype=np.float32)]
    warped, valid = neck.warp(prev, cams32, [poses[0].numpy()])
    assert valid.all() and torch.isfinite(warped).all()


def test_full_resolution_source_equals_stride_source_on_affine_features():
    """``source_stride=1`` reads the preceding features from the stride-1
    map at the reprojected image position; ``source_stride=4`` reads the
    stride-4 map. For features affine in the image coordinates both are
    exact samples of the same function, so the volumes agree (float64), at
    the volume's stride-4 size, with the same validity inside the image.

    Catches a source map read at volume-pixel coordinates (off by the
    stride ratio) or a validity limit in the wrong pixels."""
    full_hw, stride = (24, 40), 4
    cam = P2.clone()
    cam[0, 0] = cam[1, 1] = 30.0
    cam[0, 2], cam[1, 2] = 19.0, 11.0
    vs, us = torch.meshgrid(
        torch.arange(full_hw[0], dtype=torch.float64),
        torch.arange(full_hw[1], dtype=torch.float64),
        indexing='ij')
    full = torch.stack([0.3 * us - 0.2 * vs + 1.0, vs])
    coarse = full[:, ::stride, ::stride]
    cams = cam.expand(1, 2, 4, 4)
    pose = _pose(2.0, (0.3, 0.0, -1.0))[None, None]
    depths = dict(min=2.0, max=20.0, num_bins=6)
    by_full = TemporalCostVolume(depths, stride=stride, source_stride=1)
    by_coarse = TemporalCostVolume(depths, stride=stride)
    img_shape = (22, 37)
    warped_full, valid_full = by_full.warp(full[None, None], cams, pose,
                                           img_shape)
    warped_coarse, valid_coarse = by_coarse.warp(coarse[None, None], cams,
                                                 pose, img_shape)
    assert warped_full.shape == (1, 2, 6, 6, 10) == warped_coarse.shape
    # the stride-4 map's last pixel centre is image column 36 < 36.x: the
    # coarse source is valid on a subset of the full source's validity
    assert (valid_coarse <= valid_full).all() and valid_coarse.sum() > 100
    both = valid_full & valid_coarse
    torch.testing.assert_close(
        warped_full * both[:, None],
        warped_coarse * both[:, None],
        atol=1e-10,
        rtol=0)
    volume, _ = by_full(coarse[None], full[None, None], cams, pose)
    assert volume.shape == (1, 4, 6, 6, 10)
    with pytest.raises(ValueError, match='source_stride'):
        TemporalCostVolume(depths, stride=4, source_stride=3)
    with pytest.raises(ValueError, match='disagree'):
        by_full(coarse[None], coarse[None, None], cams, pose)
