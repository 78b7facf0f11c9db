"""Pinhole projection and plane-sweep reprojection between frames.

One implementation of pixel -> 3D -> pixel reprojection, shared by the
temporal cost volume and view synthesis. Pixel, depth and stride conventions
are those of ``projects/DfM/docs/conventions.md``: ``cam2img`` maps camera
points to homogeneous pixels ``(u*d, v*d, d, 1)``, pixel centres sit at
integer coordinates, feature pixel ``j`` of a stride-``s`` map is centred on
image coordinate ``s * j`` and ``F.grid_sample`` is called with
``align_corners=True``.

Matrices are composed in float64; ``sweep_grid`` and ``warp_grid`` return
grids in the dtype of the depths they are given (see ``sweep_grid``).
"""
from typing import Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from torch import Tensor

#: Grid value of invalid samples: at least 1.5 pixels outside the source for
#: any source size >= 2, so ``F.grid_sample`` (zero padding) returns exactly 0.
INVALID_GRID_VALUE = -4.0

#: Tolerance in normalized units on the image borders: projections within it
#: are counted inside, so that rounding cannot drop the last row/column (the
#: bilinear weight such a sample puts on the zero padding is < 1e-4 for
#: sources up to 2000 pixels wide).
_BORDER_TOL = 1e-7


def _check_mat4_shape(mat: Tensor, name: str) -> None:
    """Type and shape checks of ``(..., 4, 4)`` tensors (no device sync)."""
    if not isinstance(mat, Tensor):
        raise ValueError(f'{name}: expected a torch.Tensor, got '
                         f'{type(mat).__name__}')
    if mat.dim() < 2 or tuple(mat.shape[-2:]) != (4, 4):
        raise ValueError(f'{name}: expected shape (..., 4, 4), got '
                         f'{tuple(mat.shape)}')


def _check_mat4(mat: Tensor, name: str) -> None:
    """:func:`_check_mat4_shape` and finite values."""
    _check_mat4_shape(mat, name)
    if not torch.isfinite(mat).all():
        raise ValueError(f'{name}: contains non-finite values')


def _check_hw(hw: Sequence[int], name: str, minimum: int) -> Tuple[int, int]:
    if len(hw) != 2 or any(int(x) != x or x < minimum for x in hw):
        raise ValueError(f'{name}: expected (height, width) integers >= '
                         f'{minimum}, got {tuple(hw)}')
    return int(hw[0]), int(hw[1])


def check_cam2img(cam2img: Tensor, name: str = 'cam2img') -> None:
    """Raise ``ValueError`` unless ``cam2img`` is a (batch of) finite,
    invertible 4x4 pinhole projection(s) with nonzero focal lengths and last
    row ``[0, 0, 0, 1]``.

    Validation at the edge: call it once where the matrices enter (a batch,
    a public entry point); :func:`pixel_transform` only checks shapes.

    Args:
        cam2img: ``(..., 4, 4)`` tensor.
        name: what the matrix is, used in the error message.
    """
    _check_mat4(cam2img, name)
    mat = cam2img.detach().double()
    last = mat.new_tensor([0., 0., 0., 1.])
    if (mat[..., 3, :] - last).abs().max() > 1e-9:
        raise ValueError(f'{name}: last row must be [0, 0, 0, 1]')
    if (mat[..., 0, 0] == 0).any() or (mat[..., 1, 1] == 0).any():
        raise ValueError(f'{name}: zero focal length (cam2img[0, 0] and '
                         'cam2img[1, 1] must be nonzero)')
    cond = torch.linalg.cond(mat[..., :3, :3])
    if not (torch.isfinite(cond).all() and (cond < 1e12).all()):
        raise ValueError(f'{name}: not invertible (condition number of the '
                         f'3x3 part {cond.max().item():.3g})')


def pixel_transform(cam2img_cur: Tensor,
                    cam2img_prev: Tensor,
                    cur2prev: Tensor,
                    stride: int = 1) -> Tensor:
    """Matrix mapping homogeneous current feature pixels to homogeneous
    preceding feature pixels.

    ``cur2prev_img = img2feat @ cam2img_prev @ cur2prev @ inv(cam2img_cur)
    @ feat2img`` with ``img2feat = diag(1/s, 1/s, 1, 1)``, acting on
    ``(u*d, v*d, d, 1)`` where ``(u, v)`` are pixel coordinates of a
    stride-``s`` feature grid and ``d`` the depth (third coordinate of
    ``cam2img @ X``). Composed in float64 with a linear solve for the inverse.

    Only the shapes are checked here (this runs on every forward): validate
    the matrices once where they enter, with :func:`check_cam2img` and
    :func:`~dfm.geometry.check_rigid`.

    The inputs broadcast over leading dimensions, but must have the same
    number of them: pass ``cam2img_cur[:, None]`` ``(B, 1, 4, 4)`` together
    with ``cam2img_prev`` / ``cur2prev`` ``(B, N, 4, 4)`` (a ``(B, 4, 4)``
    would silently pair samples with frames, so it is refused).

    Args:
        cam2img_cur: ``(..., 4, 4)`` current-frame projection.
        cam2img_prev: ``(..., 4, 4)`` preceding-frame projection.
        cur2prev: ``(..., 4, 4)`` rigid transform, current camera ->
            preceding camera.
        stride: feature stride ``s`` (1 for image pixels).

    Returns:
        ``(..., 4, 4)`` float64 tensor.
    """
    _check_mat4_shape(cam2img_cur, 'cam2img_cur')
    _check_mat4_shape(cam2img_prev, 'cam2img_prev')
    _check_mat4_shape(cur2prev, 'cur2prev')
    if not cam2img_cur.dim() == cam2img_prev.dim() == cur2prev.dim():
        raise ValueError(
            'cam2img_cur, cam2img_prev and cur2prev must have the same number '
            'of dimensions (add singleton dims explicitly, e.g. '
            f'cam2img_cur[:, None]); got shapes {tuple(cam2img_cur.shape)}, '
            f'{tuple(cam2img_prev.shape)}, {tuple(cur2prev.shape)}')
    try:
        torch.broadcast_shapes(cam2img_cur.shape, cam2img_prev.shape,
                               cur2prev.shape)
    except RuntimeError as err:
        raise ValueError(
            'cam2img_cur, cam2img_prev and cur2prev do not broadcast: '
            f'{tuple(cam2img_cur.shape)}, {tuple(cam2img_prev.shape)}, '
            f'{tuple(cur2prev.shape)}') from err
    if int(stride) != stride or stride < 1:
        raise ValueError(f'stride must be a positive integer, got {stride}')
    k_cur = cam2img_cur.double()
    feat2img = torch.diag(
        k_cur.new_tensor([float(stride), float(stride), 1., 1.]))
    img2feat = torch.diag(k_cur.new_tensor([1. / stride, 1. / stride, 1., 1.]))
    feat2cam = torch.linalg.solve(k_cur, feat2img.expand_as(k_cur))
    return img2feat @ cam2img_prev.double() @ cur2prev.double() @ feat2cam


def pixels_to_grid(uv: Tensor, hw: Sequence[int]) -> Tensor:
    """Pixel coordinates -> normalized ``F.grid_sample`` coordinates
    (``align_corners=True``): ``x = 2 u / (W - 1) - 1``.

    Args:
        uv: ``(..., 2)`` pixel coordinates ``(u, v)``.
        hw: ``(H, W)`` of the sampled image, both >= 2.

    Returns:
        ``(..., 2)`` normalized coordinates, dtype of ``uv``.
    """
    height, width = _check_hw(hw, 'hw', 2)
    scale = uv.new_tensor([2. / (width - 1), 2. / (height - 1)])
    return uv * scale - 1


def grid_to_pixels(grid: Tensor, hw: Sequence[int]) -> Tensor:
    """Inverse of :func:`pixels_to_grid`.

    Args:
        grid: ``(..., 2)`` normalized coordinates.
        hw: ``(H, W)`` of the sampled image, both >= 2.

    Returns:
        ``(..., 2)`` pixel coordinates ``(u, v)``, dtype of ``grid``.
    """
    height, width = _check_hw(hw, 'hw', 2)
    scale = grid.new_tensor([(width - 1) / 2., (height - 1) / 2.])
    return (grid + 1) * scale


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
    _check_mat4(cur2prev_img, 'cur2prev_img')
    if not isinstance(depths, Tensor) or not depths.is_floating_point():
        raise ValueError(f'{depth_name}: expected a floating-point tensor')
    if not torch.isfinite(depths).all():
        raise ValueError(f'{depth_name}: contains non-finite values')
    out_hw = _check_hw(out_hw, 'out_hw', 1)
    src_hw = _check_hw(src_hw, 'src_hw', 2)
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
        cur2prev_img: ``(..., 4, 4)`` matrix from :func:`pixel_transform`.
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
        cur2prev_img: ``(..., 4, 4)`` matrix from :func:`pixel_transform`.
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


def project_points(points: Tensor,
                   proj: Tensor,
                   eps: float = 1e-6) -> Tuple[Tensor, Tensor]:
    """Project 3D points with a 4x4 projection (e.g. ``cam2img`` or
    ``cam2img @ lidar2cam``).

    Args:
        points: ``(..., P, 3)`` points.
        proj: ``(..., 4, 4)`` projection to homogeneous pixels
            ``(u*d, v*d, d, 1)``; leading dims broadcast with ``points``'.
        eps: points with ``|d| <= eps`` are divided by ``eps`` instead (their
            pixels are finite but meaningless; mask them with ``depth``).

    Returns:
        tuple: pixels ``(..., P, 2)`` and depths ``(..., P)``, computed in
        float64 and returned in the dtype of ``points``.
    """
    if not isinstance(points,
                      Tensor) or points.dim() < 2 or points.shape[-1] != 3:
        raise ValueError('points: expected a (..., P, 3) tensor, got '
                         f'{getattr(points, "shape", type(points))}')
    _check_mat4(proj, 'proj')
    pts = points.double()
    mat = proj.double()
    hom = pts @ mat[..., :3, :3].transpose(-1, -2) + mat[..., None, :3, 3]
    depth = hom[..., 2]
    denom = torch.where(depth.abs() > eps, depth,
                        torch.full_like(depth, max(eps, 1e-12)))
    uv = hom[..., :2] / denom[..., None]
    return uv.to(points.dtype), depth.to(points.dtype)


def unproject_pixels(uv: Tensor, depth: Tensor, cam2img: Tensor) -> Tensor:
    """Back-project pixels with depths to camera points, the inverse of
    :func:`project_points` with ``proj = cam2img``.

    Args:
        uv: ``(..., P, 2)`` pixel coordinates.
        depth: ``(..., P)`` depths (third coordinate of ``cam2img @ X``).
        cam2img: ``(..., 4, 4)`` projection (validated with
            :func:`check_cam2img`); leading dims broadcast.

    Returns:
        ``(..., P, 3)`` camera points, computed in float64 and returned in the
        dtype of ``uv``.
    """
    if not isinstance(uv, Tensor) or uv.dim() < 2 or uv.shape[-1] != 2:
        raise ValueError('uv: expected a (..., P, 2) tensor, got '
                         f'{getattr(uv, "shape", type(uv))}')
    if not isinstance(depth, Tensor) or depth.shape != uv.shape[:-1]:
        raise ValueError(f'depth: expected shape {tuple(uv.shape[:-1])}, got '
                         f'{getattr(depth, "shape", type(depth))}')
    check_cam2img(cam2img)
    dep = depth.double()[..., None]
    hom = torch.cat([uv.double() * dep, dep, torch.ones_like(dep)], dim=-1)
    img2cam = torch.linalg.inv(cam2img.double())
    pts = hom @ img2cam[..., :3, :].transpose(-1, -2)
    return pts.to(uv.dtype)
