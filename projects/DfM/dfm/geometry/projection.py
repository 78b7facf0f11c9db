"""Pinhole projection: 3D points to pixels and back, the matrix that maps
current to preceding (feature) pixels, and pixel <-> ``F.grid_sample``
coordinates.

Pixel, depth and stride conventions are those of
``projects/DfM/docs/conventions.md``: ``cam2img`` maps camera points to
homogeneous pixels ``(u*d, v*d, d, 1)``, pixel centres sit at integer
coordinates, feature pixel ``j`` of a stride-``s`` map is centred on image
coordinate ``s * j`` and ``F.grid_sample`` is called with
``align_corners=True``. Matrices are composed in float64. The sampling grids
of the plane sweep and of view synthesis are in ``reprojection``.
"""
from typing import Sequence, Tuple

import torch
from torch import Tensor

from .validation import check_cam2img, check_hw, check_mat4, check_mat4_shape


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
    the matrices once where they enter, with
    :func:`~dfm.geometry.check_cam2img` and :func:`~dfm.geometry.check_rigid`.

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
    check_mat4_shape(cam2img_cur, 'cam2img_cur')
    check_mat4_shape(cam2img_prev, 'cam2img_prev')
    check_mat4_shape(cur2prev, 'cur2prev')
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
    height, width = check_hw(hw, 'hw', 2)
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
    height, width = check_hw(hw, 'hw', 2)
    scale = grid.new_tensor([(width - 1) / 2., (height - 1) / 2.])
    return (grid + 1) * scale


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
    check_mat4(proj, 'proj')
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
