"""Photometric loss and view synthesis on analytic scenes."""
import cv2
import numpy as np
import pytest
import torch

from dfm.models.pose.photometric import (denormalize_images,
                                         edge_aware_smoothness,
                                         photometric_error, photometric_loss,
                                         ssim, synthesize_view)

FOCAL, CX, CY = 300., 96., 32.
HEIGHT, WIDTH = 64, 192
BASELINE, DISPARITY = 0.2, 10
PLANE_DEPTH = FOCAL * BASELINE / DISPARITY  # 6 m


def _cam2img(batch=1, frames=2):
    mat = torch.tensor([[FOCAL, 0., CX, 0.], [0., FOCAL, CY, 0.],
                        [0., 0., 1., 0.], [0., 0., 0., 1.]],
                       dtype=torch.float64)
    return mat.expand(batch, frames, 4, 4).clone()


def _texture(height, width, seed=0):
    """Smooth-ish random RGB texture in [0, 1], (3, H, W) float32."""
    rng = np.random.default_rng(seed)
    tex = np.zeros((height, width, 3))
    for scale in (1, 3, 9):
        noise = rng.standard_normal(
            (height // scale + 2, width // scale + 2, 3))
        tex += cv2.resize(
            noise, (width, height), interpolation=cv2.INTER_CUBIC)
    tex = np.clip(0.5 + tex / tex.std() * 0.15, 0, 1)
    return torch.from_numpy(tex).permute(2, 0, 1).float()


def _lateral_pair():
    """A fronto-parallel textured plane at 6 m seen by two cameras 0.2 m
    apart along x: the preceding pixel of ``(u, v)`` is ``(u + 10, v)``.

    Returns ``img_cur`` (1, 3, H, W), ``img_prev`` (1, 1, 3, H, W), the
    depth (1, H, W) and ``cur2prev`` (1, 1, 4, 4).
    """
    tex = _texture(HEIGHT, WIDTH + DISPARITY)
    img_cur = tex[None, :, :, DISPARITY:]
    img_prev = tex[None, None, :, :, :WIDTH]
    cur2prev = torch.eye(4, dtype=torch.float64)
    cur2prev[0, 3] = BASELINE
    depth = torch.full((1, HEIGHT, WIDTH), PLANE_DEPTH)
    return img_cur, img_prev, depth, cur2prev.expand(1, 1, 4, 4).clone()


def test_ssim_and_error_of_identical_images():
    img = _texture(20, 30)[None]
    torch.testing.assert_close(ssim(img, img), torch.ones_like(img))
    assert photometric_error(img, img).abs().max() < 1e-6
    other = _texture(20, 30, seed=1)[None]
    torch.testing.assert_close(ssim(img, other), ssim(other, img))
    err = photometric_error(img, other)
    assert err.shape == (1, 20, 30) and (err > 0.01).float().mean() > 0.9
    # L1 part alone with alpha = 0
    torch.testing.assert_close(
        photometric_error(img, other, alpha=0.),
        0.5 * (img - other).abs().mean(dim=1) * 2)


@pytest.mark.parametrize('automask', [True, False])
def test_identical_frames_identity_pose_give_zero(automask):
    img = _texture(HEIGHT, WIDTH)[None]
    depth = torch.rand(1, HEIGHT, WIDTH) * 30 + 2
    loss, maps = photometric_loss(
        img,
        img[:, None],
        depth,
        _cam2img(),
        torch.eye(4, dtype=torch.float64)[None, None],
        automask=automask)
    assert torch.isfinite(loss) and loss.abs() < 1e-5
    assert maps['counted'].all()


def test_automask_drops_pixels_the_unwarped_frame_explains():
    """Identical frames under a wrong pose (the scene moves with the
    camera): auto-masking keeps the identity error, 0; without it the
    reprojection error counts."""
    img = _texture(HEIGHT, WIDTH)[None]
    cur2prev = torch.eye(4, dtype=torch.float64)
    cur2prev[0, 3] = BASELINE
    args = (img, img[:, None], torch.full(
        (1, HEIGHT, WIDTH), PLANE_DEPTH), _cam2img(), cur2prev[None, None])
    masked, maps = photometric_loss(*args)
    plain, _ = photometric_loss(*args, automask=False)
    assert masked.abs() < 1e-6 and not maps['automask'].any()
    assert plain > 0.05


def test_textureless_frames_give_zero_for_any_pose():
    grey = torch.full((1, 3, HEIGHT, WIDTH), 0.4)
    cur2prev = torch.eye(4, dtype=torch.float64)
    cur2prev[:3, 3] = torch.tensor([0.3, -0.1, -1.0], dtype=torch.float64)
    loss, maps = photometric_loss(grey, grey[:, None],
                                  torch.full((1, HEIGHT, WIDTH), 5.),
                                  _cam2img(), cur2prev[None, None])
    assert torch.isfinite(loss) and loss.abs() < 1e-5
    # the pixels that leave the view count too, with the identity error
    assert maps['counted'].all()
    assert (maps['reprojection'] >= 1e3).any()


def test_leaving_the_view_does_not_lower_the_loss():
    """A pose that moves every pixel out of the preceding image must not
    beat the true pose (a loss of 0 over no pixel would be a degenerate
    optimum of pose-free training): such pixels take the identity error."""
    img_cur, img_prev, depth, cur2prev = _lateral_pair()
    true_loss, _ = photometric_loss(img_cur, img_prev, depth, _cam2img(),
                                    cur2prev)
    away = torch.eye(4, dtype=torch.float64)[None, None].clone()
    away[..., 0, 3] = 50.0  # 50 m sideways: nothing stays in view
    away_loss, maps = photometric_loss(img_cur, img_prev, depth, _cam2img(),
                                       away)
    assert not (maps['reprojection'] < 1e3).any()
    assert maps['counted'].all()
    identity = photometric_error(img_cur, img_prev[:, 0]).mean()
    torch.testing.assert_close(away_loss, identity)
    assert away_loss > 5 * true_loss
    for automask in (True, False):
        loss, _ = photometric_loss(
            img_cur, img_prev, depth, _cam2img(), away, automask=automask)
        torch.testing.assert_close(loss, identity)


def test_lateral_plane_synthesis_is_exact():
    img_cur, img_prev, depth, cur2prev = _lateral_pair()
    warped, valid = synthesize_view(img_prev, depth, _cam2img(), cur2prev)
    assert warped.shape == (1, 1, 3, HEIGHT, WIDTH)
    # the last DISPARITY columns reproject beyond the preceding image
    assert valid[..., :WIDTH - DISPARITY].all()
    assert not valid[..., WIDTH - DISPARITY + 1:].any()
    torch.testing.assert_close(
        warped[0, 0][:, valid[0, 0]],
        img_cur[0][:, valid[0, 0]],
        atol=1e-4,
        rtol=0)
    assert (warped[0, 0][:, ~valid[0, 0]] == 0).all()
    loss, maps = photometric_loss(img_cur, img_prev, depth, _cam2img(),
                                  cur2prev)
    # synthesized exactly where the whole 3x3 SSIM window is valid (one
    # column less); the columns beyond take the (constant) identity error
    last = int(valid[0, 0, 0].nonzero().max())
    assert maps['counted'].all()
    assert maps['error'][..., :last].max() < 1e-4
    identity = photometric_error(img_cur, img_prev[:, 0])
    torch.testing.assert_close(maps['error'][..., last:], identity[..., last:])
    # a wrong pose or depth costs; so does no motion
    for scale in (0.5, 1.5, 0.):
        wrong = cur2prev.clone()
        wrong[..., 0, 3] *= scale
        assert photometric_loss(img_cur, img_prev, depth, _cam2img(),
                                wrong)[0] > loss + 0.02


def test_flip_canonical_space_identity():
    """Flipping both images, with ``cam2img' = A K M`` and ``cur2prev' = M T
    M`` (docs/conventions.md), synthesizes the flipped view."""
    img_cur, img_prev, depth, cur2prev = _lateral_pair()
    flip_px = torch.tensor([[-1., 0., 0., WIDTH - 1], [0., 1., 0., 0.],
                            [0., 0., 1., 0.], [0., 0., 0., 1.]],
                           dtype=torch.float64)
    mirror = torch.diag(torch.tensor([-1., 1., 1., 1.], dtype=torch.float64))
    cam2img_flip = flip_px @ _cam2img() @ mirror
    cur2prev_flip = mirror @ cur2prev @ mirror
    warped, valid = synthesize_view(img_prev, depth, _cam2img(), cur2prev)
    warped_f, valid_f = synthesize_view(
        img_prev.flip(-1), depth.flip(-1), cam2img_flip, cur2prev_flip)
    assert torch.equal(valid_f, valid.flip(-1))
    torch.testing.assert_close(warped_f, warped.flip(-1), atol=1e-5, rtol=0)


def test_masks_and_padding():
    img_cur, img_prev, depth, cur2prev = _lateral_pair()
    cam2img = _cam2img()
    # no frame counted: exactly 0, still in the graph
    pose = cur2prev.clone().requires_grad_()
    loss, maps = photometric_loss(
        img_cur,
        img_prev,
        depth,
        cam2img,
        pose,
        frame_mask=torch.zeros(1, 1, dtype=torch.bool))
    assert loss.item() == 0 and loss.requires_grad
    assert not maps['counted'].any()
    loss.backward()
    assert torch.isfinite(pose.grad).all()
    # pixel mask restricts; img_shape invalidates padding in both frames
    mask = torch.zeros(1, HEIGHT, WIDTH, dtype=torch.bool)
    mask[:, 10:20, 30:60] = True
    _, maps = photometric_loss(
        img_cur, img_prev, depth, cam2img, cur2prev, pixel_mask=mask)
    assert torch.equal(maps['counted'], mask)
    _, valid = synthesize_view(
        img_prev,
        depth,
        cam2img,
        cur2prev,
        img_shape=torch.tensor([[50, 150]]))
    assert not valid[..., 50:, :].any() and not valid[..., 140:].any()
    assert valid[..., :50, :140].all()
    # zero depth (no depth known) is invalid
    holes = depth.clone()
    holes[:, :, :20] = 0
    _, valid = synthesize_view(img_prev, holes, cam2img, cur2prev)
    assert not valid[..., :20].any()


def test_two_frames_take_the_better_one_per_pixel():
    img_cur, img_prev, depth, cur2prev = _lateral_pair()
    cam2img = _cam2img(frames=3)
    noise = _texture(HEIGHT, WIDTH, seed=7)[None, None]
    good, good_maps = photometric_loss(img_cur, img_prev, depth,
                                       cam2img[:, :2], cur2prev)
    static = torch.eye(4, dtype=torch.float64)[None, None]
    both, maps = photometric_loss(img_cur, torch.cat([img_prev, noise], 1),
                                  depth, cam2img,
                                  torch.cat([cur2prev, static], 1))
    bad, _ = photometric_loss(img_cur, noise, depth, cam2img[:, :2], cur2prev)
    assert bad > 3 * good
    seen = good_maps['automask']
    assert (maps['error'][seen] <= good_maps['error'][seen] + 1e-6).all()
    assert maps['error'][seen].mean() < 1e-4
    # the noise frame alone fills the columns the good frame cannot see
    assert maps['counted'][..., -5:].all()


def test_gradients_reach_pose_and_depth():
    img_cur, img_prev, depth, cur2prev = _lateral_pair()
    pose = cur2prev.clone()
    pose[..., 0, 3] = 0.19
    pose.requires_grad_()
    depth = depth.clone().requires_grad_()
    loss, _ = photometric_loss(img_cur, img_prev, depth, _cam2img(), pose)
    loss.backward()
    assert torch.isfinite(pose.grad).all() and torch.isfinite(depth.grad).all()
    # the loss decreases along the baseline towards the true 0.2 m
    assert pose.grad[0, 0, 0, 3] < 0
    assert depth.grad.abs().sum() > 0


def test_smoothness():
    img = _texture(HEIGHT, WIDTH)[None]
    flat = torch.full((1, HEIGHT, WIDTH), 7.)
    assert edge_aware_smoothness(flat, img).abs() < 1e-7
    # a depth step costs less where the image has an edge
    edge_img = torch.full((1, 3, HEIGHT, WIDTH), 0.2)
    edge_img[..., WIDTH // 2:] = 0.9
    step = flat.clone()
    step[..., WIDTH // 2:] = 20.
    shifted = flat.clone()
    shifted[..., WIDTH // 4:] = 20.
    at_edge = edge_aware_smoothness(step, edge_img)
    off_edge = edge_aware_smoothness(shifted, edge_img)
    assert 0 < at_edge < 0.6 * off_edge
    # scale invariant (mean-normalized inverse depth); zero depth is finite
    torch.testing.assert_close(
        edge_aware_smoothness(3 * step, edge_img), at_edge)
    holes = step.clone()
    holes[:, :4] = 0
    assert torch.isfinite(edge_aware_smoothness(holes, edge_img))


def test_bad_input():
    img_cur, img_prev, depth, cur2prev = _lateral_pair()
    cam2img = _cam2img()
    with pytest.raises(ValueError, match=r'img_cur.*\[0, 1\]'):
        photometric_loss(img_cur * 255, img_prev, depth, cam2img, cur2prev)
    with pytest.raises(ValueError, match='img_prev'):
        photometric_loss(img_cur, img_prev[0], depth, cam2img, cur2prev)
    with pytest.raises(ValueError, match='depth'):
        photometric_loss(img_cur, img_prev, depth[:, 1:], cam2img, cur2prev)
    with pytest.raises(ValueError, match='cam2img'):
        photometric_loss(img_cur, img_prev, depth, cam2img[:, :1], cur2prev)
    with pytest.raises(ValueError, match='frame_mask'):
        photometric_loss(
            img_cur,
            img_prev,
            depth,
            cam2img,
            cur2prev,
            frame_mask=torch.ones(1, 2, dtype=torch.bool))
    nan_img = img_cur.clone()
    nan_img[0, 0, 0, 0] = float('nan')
    with pytest.raises(ValueError, match='img_cur.*finite'):
        photometric_loss(nan_img, img_prev, depth, cam2img, cur2prev)


def test_denormalize_images():
    mean, std = [123.675, 116.28, 103.53], [58.395, 57.12, 57.375]
    img = _texture(8, 9)
    normalized = (img * 255 - torch.tensor(mean)[:, None, None]
                  ) / torch.tensor(std)[:, None, None]
    torch.testing.assert_close(
        denormalize_images(normalized[None], mean, std)[0], img)
    with pytest.raises(ValueError, match='denormalize_images'):
        denormalize_images(normalized[:2], mean, std)
