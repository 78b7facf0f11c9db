"""Plane-sweep reprojection between frames: where each current pixel, at
each candidate depth (or at its own depth), lands in a preceding frame.

One implementation of pixel -> 3D -> pixel reprojection, shared by the
temporal cost volume and view synthesis, on the matrix of
``projection.pixel_transform``. Pixel, depth and stride conventions are
those of ``projects/DfM/docs/conventions.md``; the grids are for
``F.grid_sample(..., align_corners=True)``. Matrices are composed in
float64; ``sweep_grid`` and ``warp_grid`` return grids in the dtype of the
depths they are given (see ``sweep_grid``).
"""
from typing import Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from torch import Tensor

from .validation import check_hw, check_mat4

#: Grid value of invalid samples: at least 1.5 pixels outside the source for
#: any source size >= 2, so ``F.grid_sample`` (zero padding) returns exactly 0.
INVALID_GRID_VALUE = -4.0

#: Tolerance in normalized units on the image borders: projections within it
#: are counted inside, so that rounding cannot drop the last row/column (the
#: bilinear weight such a sample puts on the zero padding is < 1e-4 for
#: sources up to 2000 pixels wide).
_BORDER_TOL = 1e-7


def _ray_terms(mat: Tensor, out_hw: Tuple[int, int],
               src_hw: Tuple[int, int]) -> Tuple[Tensor, Tensor, Tensor]:
    """Separable float64 ray terms of ``norm @ mat`` for the homogeneous
    pixels ``(u, v, 1)`` of an ``out_hw`` grid, where ``norm`` maps source
    pixels to normalized grid coordinates.

    Returns ``(rows, cols, offsets)`` of shapes ``(..., 3, h, 1)``,
    ``(..., 3, 1, w)`` and ``(..., 3, 1, 1)`` (planar: the coordinate before
    the pixel dims): the normalized homogeneous projection ``(x_h, y_h, z)``
    of pixel ``(u, v)`` at depth ``d`` is ``d * (rows + cols) + offsets``.
    """
    src_h, src_w = src_hw
    mat = mat.double()
    norm = mat.new_tensor([[2. / (src_w - 1), 0., -1.],
                           [0., 2. / (src_h - 1), -1.], [0., 0., 1.]])
    mat3 = norm @ mat[..., :3, :]  # (..., 3, 4)
    height, width = out_hw
    us = torch.arange(width, dtype=mat.dtype, device=mat.device)
    vs = torch.arange(height, dtype=mat.dtype, device=mat.device)
    cols = mat3[..., 0, None] * us + mat3[..., 2, None]  # (..., 3, w)
    rows = mat3[..., 1, None] * vs  # (..., 3, h)
    return rows[..., :, None], cols[..., None, :], mat3[..., 3, None, None]


def _all_in_front(rows: Tensor, cols: Tensor, offsets: Tensor, depths: Tensor,
                  eps: float) -> bool:
    """Whether every pixel at every depth in ``[min, max]`` of ``depths``
    ``(..., D)`` projects to a depth ``> eps``, also after float32 rounding.

    The projected depth ``off + d * (row(v) + col(u))`` is linear in each of
    ``u``, ``v`` and ``d``, so its minimum over the box is at one of the 8
    corners (computed here in float64). The float32 value differs from it
    by a few units in the last place (~6e-8) of the terms' magnitude
    ``scale``; the margin ``1e-5 * scale`` covers that many times over.
    """
    row_z = rows[..., 2, [0, -1], 0]  # (..., 2): v = 0, h - 1
    col_z = cols[..., 2, 0, [0, -1]]  # (..., 2): u = 0, w - 1
    ray_z = row_z[..., :, None] + col_z[..., None, :]  # (..., 2, 2)
    dep = depths.detach().double()
    ends = torch.stack([dep.amin(-1), dep.amax(-1)], -1)[..., :, None, None]
    off_z = offsets[..., 2, :, :, None]  # (..., 1, 1, 1)
    z_corners = off_z + ends * ray_z.unsqueeze(-3)  # (..., 2, 2, 2)
    scale = off_z.abs() + ends.abs() * (
        row_z.abs().amax(-1) + col_z.abs().amax(-1))[..., None, None, None]
    return bool((z_corners > eps + 1e-5 * scale).all())


def _upper_bounds(valid_uv_max: Optional[Tensor], num_lead: int,
                  num_pixel_dims: int, src_hw: Tuple[int, int],
                  dtype: torch.dtype) -> Optional[Tensor]:
    """Normalized upper bounds ``(x_max, y_max)`` of ``valid_uv_max``
    ``(L..., 2)`` (``L`` a prefix of the ``num_lead`` leading dims), shaped
    ``(L..., 1...,  2, 1...)`` to broadcast with a planar grid
    ``(lead..., 2, *pixel_dims)``; None for the whole source."""
    if valid_uv_max is None:
        return None
    src_h, src_w = src_hw
    bound = valid_uv_max.to(dtype)
    x_max = bound[..., 0] * (2. / (src_w - 1)) - 1 + _BORDER_TOL
    y_max = bound[..., 1] * (2. / (src_h - 1)) - 1 + _BORDER_TOL
    upper = torch.stack([x_max, y_max], dim=-1)
    shape = (
        upper.shape[:-1] + (1, ) * (num_lead - upper.dim() + 1) + (2, ) +
        (1, ) * num_pixel_dims)
    return upper.reshape(shape)


def _project(hom: Tensor,
             num_pixel_dims: int,
             eps: float,
             upper: Optional[Tensor],
             in_front: bool = False,
             extra_valid: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
    """Dehomogenize normalized homogeneous projections and test them, in the
    planar layout.

    Written for few passes over memory: this runs on every (depth, pixel) of
    the cost volume. Without autograd, the behind-camera test and the
    division run in place on ``hom``: projected depths ``<= eps`` are set to
    0, so their quotients are infinite or NaN and fail the bounds test. With
    autograd every step is out of place and finite (so are the gradients).

    Args:
        hom: ``(..., 3, *S)`` projections ``(x_h, y_h, z)``.
        num_pixel_dims: ``len(S)``.
        eps: projected depths ``<= eps`` are invalid.
        upper: optional ``(..., 2, *S)`` (broadcastable) normalized upper
            bounds of ``(x, y)``; None for ``1 + _BORDER_TOL``. The lower
            bounds are ``-1 - _BORDER_TOL``.
        in_front: whether every ``z > eps`` is known (the test is skipped).
        extra_valid: optional ``(..., *S)`` (broadcastable) bool, ANDed into
            the validity.

    Returns:
        tuple: ``grid`` ``(..., 2, *S)`` with ``INVALID_GRID_VALUE`` where
        invalid (always finite), and ``valid`` ``(..., *S)`` bool.
    """
    coord = -1 - num_pixel_dims
    xy_h, z = hom.narrow(coord, 0, 2), hom.narrow(coord, 2, 1)
    differentiable = torch.is_grad_enabled() and hom.requires_grad
    z_valid = None
    if differentiable:
        if not in_front:
            z_valid = z > eps
            z = torch.where(z_valid, z, z.new_ones(()))
        grid = xy_h / z
    else:
        grid = xy_h.div_(z if in_front else F.threshold_(z, eps, 0.))
    lim = 1 + _BORDER_TOL
    if upper is None:
        inside = grid.abs() <= lim
    else:
        inside = (grid >= -lim) & (grid <= upper)
    valid = inside.select(coord, 0) & inside.select(coord, 1)
    if z_valid is not None:
        valid = valid & z_valid.squeeze(coord)
    if extra_valid is not None:
        valid = valid & extra_valid
    grid = torch.where(
        valid.unsqueeze(coord), grid, grid.new_tensor(INVALID_GRID_VALUE))
    return grid, valid


def _check_reprojection_args(cur2prev_img: Tensor, depths: Tensor,
                             depth_name: str, out_hw: Sequence[int],
                             src_hw: Sequence[int], eps: float,
                             valid_uv_max: Optional[Tensor]):
    check_mat4(cur2prev_img, 'cur2prev_img')
    if not isinstance(depths, Tensor) or not depths.is_floating_point():
        raise ValueError(f'{depth_name}: expected a floating-point tensor')
    if not torch.isfinite(depths).all():
        raise ValueError(f'{depth_name}: contains non-finite values')
    out_hw = check_hw(out_hw, 'out_hw', 1)
    src_hw = check_hw(src_hw, 'src_hw', 2)
    if not eps >= 0:
        raise ValueError(f'eps must be >= 0, got {eps}')
    if valid_uv_max is not None:
        lead = cur2prev_img.shape[:-2]
        if (valid_uv_max.shape[-1:] != (2, )
                or valid_uv_max.dim() - 1 > len(lead)):
            raise ValueError('valid_uv_max: expected shape (..., 2) with at '
                             f'most the leading dims {tuple(lead)}, got '
                             f'{tuple(valid_uv_max.shape)}')
    return out_hw, src_hw


def sweep_grid_planar(
        cur2prev_img: Tensor,
        depths: Tensor,
        out_hw: Tuple[int, int],
        src_hw: Tuple[int, int],
        eps: float = 1e-6,
        valid_uv_max: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
    """:func:`sweep_grid` with the grid in the planar layout
    ``(..., 2, D, h, w)``.

    ``grid.movedim(-4, -1)`` is the grid of :func:`sweep_grid` (without its
    interleaving copy): ``F.grid_sample`` reads such a view, e.g.
    ``grid.flatten(-3, -2).movedim(-3, -1)`` ``(..., D*h, w, 2)``, as fast as
    a contiguous grid. Same arguments, values and validity as
    :func:`sweep_grid`.

    Returns:
        tuple: contiguous ``grid`` ``(..., 2, D, h, w)`` and ``valid``
        ``(..., D, h, w)`` bool.
    """
    out_hw, src_hw = _check_reprojection_args(cur2prev_img, depths, 'depths',
                                              out_hw, src_hw, eps,
                                              valid_uv_max)
    lead = cur2prev_img.shape[:-2]
    if depths.dim() != 1 and depths.dim() != len(lead) + 1:
        raise ValueError('depths: expected shape (D,) or (..., D) with the '
                         f'leading dims of cur2prev_img {tuple(lead)}, got '
                         f'{tuple(depths.shape)}')
    if not (depths > 0).all():
        raise ValueError('depths: candidate depths must be > 0, got min '
                         f'{depths.min().item()}')
    rows, cols, offsets = _ray_terms(cur2prev_img, out_hw, src_hw)
    upper = _upper_bounds(valid_uv_max, len(lead), 3, src_hw, depths.dtype)
    dep = depths[..., None, :, None, None]  # (..., 1, D, 1, 1)
    # the (..., 3, D, h, 1) part in float64, the per-pixel step in one pass
    base = torch.addcmul(
        offsets.unsqueeze(-3), dep.double(), rows.unsqueeze(-3))
    hom = torch.addcmul(
        base.to(depths.dtype), dep,
        cols.unsqueeze(-3).to(depths.dtype))  # (..., 3, D, h, w)
    return _project(
        hom,
        3,
        eps,
        upper,
        in_front=_all_in_front(rows, cols, offsets, depths, eps))


def sweep_grid(cur2prev_img: Tensor,
               depths: Tensor,
               out_hw: Tuple[int, int],
               src_hw: Tuple[int, int],
               eps: float = 1e-6,
               valid_uv_max: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
    """Plane-sweep sampling grid: where each current pixel at each candidate
    depth lands in the preceding frame.

    For every pixel ``(u, v)`` of an ``out_hw`` grid (centres ``0..w-1``,
    ``0..h-1``) and every depth ``d``, the preceding pixel is the
    dehomogenized ``cur2prev_img @ (u*d, v*d, d, 1)``. The ray terms
    (matrix times ``(u, v, 1)``, normalization folded in, separable in ``u``
    and ``v``) and their per-(depth, row) part are composed in float64; the
    per-pixel affine step and the division run in the dtype of ``depths``
    (float32: < 1e-4 px from the float64 result at the KITTI shape, tested;
    float64 depths give a float64 grid), in a few whole-tensor passes, which
    keeps the grid cheap next to the ``grid_sample`` it feeds (see
    :func:`sweep_grid_planar` for the layout that avoids the final
    interleaving copy).

    Args:
        cur2prev_img: ``(..., 4, 4)`` matrix from
            :func:`~dfm.geometry.pixel_transform`.
        depths: ``(D,)`` candidate depths shared by all leading dims, or
            ``(..., D)`` per leading index; all > 0.
        out_hw: ``(h, w)`` of the current (output) grid.
        src_hw: ``(H, W)`` of the sampled source map, both >= 2.
        eps: projected depths ``<= eps`` (behind or on the camera plane) are
            invalid.
        valid_uv_max: optional ``(..., 2)`` largest source ``(u, v)`` counted
            valid (e.g. the un-padded image extent in feature pixels);
            defaults to ``(W - 1, H - 1)``.

    Returns:
        tuple: ``grid`` ``(..., D, h, w, 2)``: normalized ``(x, y)`` for
        ``F.grid_sample(..., align_corners=True)``, equal to
        ``INVALID_GRID_VALUE`` where invalid (always finite), and ``valid``
        ``(..., D, h, w)`` bool: projected depth > ``eps`` and inside the
        source.
    """
    grid, valid = sweep_grid_planar(cur2prev_img, depths, out_hw, src_hw, eps,
                                    valid_uv_max)
    return grid.movedim(-4, -1).contiguous(), valid


def warp_grid(cur2prev_img: Tensor,
              depth: Tensor,
              src_hw: Tuple[int, int],
              eps: float = 1e-6,
              valid_uv_max: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
    """Sampling grid for a dense per-pixel depth map (view synthesis): the
    same reprojection as :func:`sweep_grid` with one depth per pixel.

    Args:
        cur2prev_img: ``(..., 4, 4)`` matrix from
            :func:`~dfm.geometry.pixel_transform`.
        depth: ``(..., h, w)`` depth of every current pixel (any sign:
            depths <= 0 give invalid samples).
        src_hw: ``(H, W)`` of the sampled source map, both >= 2.
        eps: projected depths ``<= eps`` are invalid.
        valid_uv_max: as in :func:`sweep_grid`.

    Returns:
        tuple: ``grid`` ``(..., h, w, 2)`` in the dtype of ``depth`` and
        ``valid`` ``(..., h, w)`` bool.
    """
    if not isinstance(depth, Tensor) or depth.dim() < 2:
        raise ValueError('depth: expected a (..., h, w) tensor')
    out_hw, src_hw = _check_reprojection_args(cur2prev_img, depth, 'depth',
                                              depth.shape[-2:], src_hw, eps,
                                              valid_uv_max)
    lead = cur2prev_img.shape[:-2]
    if depth.dim() != len(lead) + 2:
        raise ValueError('depth: expected shape (..., h, w) with the leading '
                         f'dims of cur2prev_img {tuple(lead)}, got '
                         f'{tuple(depth.shape)}')
    rows, cols, offsets = _ray_terms(cur2prev_img, out_hw, src_hw)
    upper = _upper_bounds(valid_uv_max, len(lead), 2, src_hw, depth.dtype)
    hom = torch.addcmul(
        offsets.to(depth.dtype), depth.unsqueeze(-3),
        (rows + cols).to(depth.dtype))  # (..., 3, h, w)
    grid, valid = _project(hom, 2, eps, upper, extra_valid=depth > eps)
    return grid.movedim(-3, -1).contiguous(), valid
