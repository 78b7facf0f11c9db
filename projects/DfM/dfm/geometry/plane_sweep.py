"""Classical (non-learned) plane sweep over image intensities.

For every current pixel and candidate depth, the preceding image is sampled
where that 3D point lands (the cost volume's reprojection,
:func:`~dfm.geometry.projection.pixel_transform` and
:func:`~dfm.geometry.reprojection.sweep_grid`), and the normalized
cross-correlation (NCC) of the ``patch x patch`` neighbourhoods is the
matching score: every pixel of a patch is warped at the patch's candidate
depth (a fronto-parallel plane). The best-scoring depth is a non-learned
baseline for the learned cost volume and a check of poses on real data.

At ``stride`` s the "features" are the gray image low-pass filtered
(Gaussian, sigma ``s / 2``) and sampled at image coordinates ``s * j``, the
feature-pixel convention of ``projects/DfM/docs/conventions.md``.
"""
import math
from typing import Tuple, Union

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from .projection import pixel_transform
from .reprojection import sweep_grid
from .validation import check_cam2img, check_rigid

ArrayLike = Union[np.ndarray, Tensor]

#: Score of pixels with no valid candidate depth (below any NCC in [-1, 1]);
#: their depth is 0.
INVALID_SCORE = -2.0

#: The NCC denominator is ``sqrt(var_cur * var_prev + eps^2)`` with
#: variances in units of each image's global variance: flat patches score
#: about 0 instead of dividing by zero.
_NCC_EPS = 1e-4


def _as_cpu_tensor(data: ArrayLike) -> Tensor:
    if isinstance(data, Tensor):
        return data.detach().cpu()
    return torch.from_numpy(np.ascontiguousarray(data))


def _gray(img: ArrayLike, name: str) -> Tensor:
    """``(H, W)`` float32 gray image (channel mean of ``(H, W, C)``)."""
    ten = _as_cpu_tensor(img)
    if ten.dim() == 3:
        ten = ten.float().mean(dim=2)
    if ten.dim() != 2 or min(ten.shape) < 2:
        raise ValueError(f'{name}: expected an (H, W) or (H, W, C) image, '
                         f'got shape {tuple(ten.shape)}')
    ten = ten.float()
    if not torch.isfinite(ten).all():
        raise ValueError(f'{name}: contains non-finite values')
    return ten


def _gaussian_blur(img: Tensor, sigma: float) -> Tensor:
    """Separable Gaussian blur of ``(N, 1, H, W)`` with reflect padding."""
    radius = max(1, int(math.ceil(3 * sigma)))
    radius = min(radius, img.shape[-1] - 1, img.shape[-2] - 1)
    offsets = torch.arange(-radius, radius + 1, dtype=img.dtype)
    kernel = torch.exp(-0.5 * (offsets / sigma)**2)
    kernel = kernel / kernel.sum()
    out = F.pad(img, (radius, radius, 0, 0), mode='reflect')
    out = F.conv2d(out, kernel.view(1, 1, 1, -1))
    out = F.pad(out, (0, 0, radius, radius), mode='reflect')
    return F.conv2d(out, kernel.view(1, 1, -1, 1))


def gray_feature_map(img: ArrayLike, stride: int = 1) -> Tensor:
    """Gray intensities as a stride-``s`` feature map.

    Args:
        img: ``(H, W)`` or ``(H, W, C)`` image (numpy or tensor, any dtype);
            gray is the channel mean.
        stride: feature stride ``s``; for ``s > 1`` the image is blurred with
            a Gaussian of sigma ``s / 2`` and sampled at ``s * j``.

    Returns:
        ``(ceil(H / s), ceil(W / s))`` float32 tensor in the image's units.
    """
    if int(stride) != stride or stride < 1:
        raise ValueError(f'stride must be a positive integer, got {stride}')
    gray = _gray(img, 'img')
    if stride == 1:
        return gray
    return _gaussian_blur(gray[None, None],
                          stride / 2.)[0, 0, ::stride, ::stride].contiguous()


def _box_mean(x: Tensor, patch: int) -> Tensor:
    """Mean of ``(N, C, h, w)`` over ``patch x patch`` windows, truncated at
    the borders (separable)."""
    pad = patch // 2
    x = F.avg_pool2d(
        x, (1, patch), stride=1, padding=(0, pad), count_include_pad=False)
    return F.avg_pool2d(
        x, (patch, 1), stride=1, padding=(pad, 0), count_include_pad=False)


def _check_patch(patch: int) -> None:
    if int(patch) != patch or patch < 3 or patch % 2 == 0:
        raise ValueError(f'patch must be an odd integer >= 3, got {patch}')


def patch_std(img: ArrayLike, patch: int = 7, stride: int = 1) -> Tensor:
    """Standard deviation of the gray feature map over ``patch x patch``
    windows (truncated at the borders): the texture measure of a pixel.

    Args:
        img: ``(H, W)`` or ``(H, W, C)`` image.
        patch: odd window size in feature pixels.
        stride: feature stride (see :func:`gray_feature_map`).

    Returns:
        ``(ceil(H / s), ceil(W / s))`` float32 tensor in the image's units.
    """
    _check_patch(patch)
    feat = gray_feature_map(img, stride)[None, None].double()
    mean = _box_mean(feat, patch)
    var = (_box_mean(feat * feat, patch) - mean * mean).clamp_min(0)
    return var.sqrt()[0, 0].float()


def _as_mat4(mat: ArrayLike, name: str) -> Tensor:
    ten = _as_cpu_tensor(mat).double()
    if ten.shape != (4, 4):
        raise ValueError(f'{name}: expected shape (4, 4), got '
                         f'{tuple(ten.shape)}')
    return ten


def ncc_plane_sweep(img_cur: ArrayLike,
                    img_prev: ArrayLike,
                    cur2prev: ArrayLike,
                    cam2img_cur: ArrayLike,
                    cam2img_prev: ArrayLike,
                    depths: ArrayLike,
                    patch: int = 7,
                    stride: int = 1,
                    max_chunk_elements: int = 2**23) -> Tuple[Tensor, Tensor]:
    """Best-matching depth of every current pixel by NCC plane sweep.

    A candidate ``(pixel, depth)`` is valid when every sample of its warped
    patch lands inside the preceding feature map and in front of its
    camera; the current patch is truncated at the current borders.
    Candidates are processed in chunks of depths so that one chunk holds at
    most ``max_chunk_elements`` samples (all depths at once when they fit).

    Under the identity pose every candidate samples the same place (no depth
    signal): the scores agree up to rounding and the best depth is
    arbitrary, but finite and valid.

    Args:
        img_cur: ``(H, W)`` or ``(H, W, C)`` current image.
        img_prev: ``(H', W')`` or ``(H', W', C)`` preceding image.
        cur2prev: ``(4, 4)`` rigid transform, current -> preceding camera.
        cam2img_cur: ``(4, 4)`` current projection (of ``img_cur``).
        cam2img_prev: ``(4, 4)`` preceding projection (of ``img_prev``).
        depths: ``(D,)`` candidate depths, all > 0 (third coordinate of
            ``cam2img_cur @ X``).
        patch: odd NCC window size in feature pixels.
        stride: feature stride (see :func:`gray_feature_map`).
        max_chunk_elements: memory bound of one chunk (samples).

    Returns:
        tuple: ``best_depth`` ``(h, w)`` float32 (0 where no candidate is
        valid) and ``score`` ``(h, w)`` float32, the NCC of that depth in
        ``[-1, 1]`` (``INVALID_SCORE`` where no candidate is valid), with
        ``(h, w) = (ceil(H / s), ceil(W / s))``.
    """
    _check_patch(patch)
    if int(max_chunk_elements) != max_chunk_elements or max_chunk_elements < 1:
        raise ValueError('max_chunk_elements must be a positive integer, got '
                         f'{max_chunk_elements}')
    depths = _as_cpu_tensor(depths).float()
    if depths.dim() != 1 or len(depths) == 0:
        raise ValueError('depths: expected a non-empty (D,) array, got shape '
                         f'{tuple(depths.shape)}')
    cam2img_cur = _as_mat4(cam2img_cur, 'cam2img_cur')
    cam2img_prev = _as_mat4(cam2img_prev, 'cam2img_prev')
    cur2prev = _as_mat4(cur2prev, 'cur2prev')
    check_cam2img(cam2img_cur, 'cam2img_cur')
    check_cam2img(cam2img_prev, 'cam2img_prev')
    check_rigid(cur2prev, 'cur2prev')
    cur2prev_img = pixel_transform(cam2img_cur, cam2img_prev, cur2prev, stride)
    feat_cur = gray_feature_map(_gray(img_cur, 'img_cur'), stride)
    feat_prev = gray_feature_map(_gray(img_prev, 'img_prev'), stride)
    if min(feat_prev.shape) < 2:
        raise ValueError('img_prev: too small for stride '
                         f'{stride}: {tuple(feat_prev.shape)} feature pixels')

    # Standardize globally: NCC is invariant to it, and it keeps the
    # E[x^2] - E[x]^2 variances well conditioned in float32.
    feat_cur = (feat_cur - feat_cur.mean()) / feat_cur.std().clamp_min(1e-6)
    feat_prev = (feat_prev -
                 feat_prev.mean()) / feat_prev.std().clamp_min(1e-6)
    out_hw, src_hw = tuple(feat_cur.shape), tuple(feat_prev.shape)
    cur = feat_cur[None, None]
    mean_cur = _box_mean(cur, patch)
    var_cur = (_box_mean(cur * cur, patch) - mean_cur**2).clamp_min(0)
    prev = feat_prev[None, None]

    chunk = max(1, max_chunk_elements // (out_hw[0] * out_hw[1]))
    best_score = torch.full(out_hw, INVALID_SCORE)
    best_depth = torch.zeros(out_hw)
    for depth_chunk in depths.split(chunk):
        grid, valid = sweep_grid(cur2prev_img, depth_chunk, out_hw, src_hw)
        num = len(depth_chunk)
        warped = F.grid_sample(
            prev.expand(num, -1, -1, -1),
            grid,
            mode='bilinear',
            padding_mode='zeros',
            align_corners=True)
        invalid = (~valid).to(warped.dtype)[:, None]
        mean_prev, mean_sq_prev, mean_cross, invalid_frac = _box_mean(
            torch.cat([warped, warped * warped, cur * warped, invalid], dim=1),
            patch).split(
                1, dim=1)
        # A candidate is valid only if its whole patch is (any invalid
        # sample makes the fraction >= 1 / patch^2).
        patch_valid = invalid_frac < 0.5 / patch**2
        var_prev = (mean_sq_prev - mean_prev**2).clamp_min(0)
        cov = mean_cross - mean_cur * mean_prev
        ncc = cov / torch.sqrt(var_cur * var_prev + _NCC_EPS**2)
        ncc = torch.where(patch_valid, ncc.clamp(-1, 1),
                          ncc.new_tensor(INVALID_SCORE))[:, 0]
        chunk_score, chunk_idx = ncc.max(dim=0)
        better = chunk_score > best_score
        best_score = torch.where(better, chunk_score, best_score)
        best_depth = torch.where(better, depth_chunk[chunk_idx], best_depth)
    return best_depth, best_score
