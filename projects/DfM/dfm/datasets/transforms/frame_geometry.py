"""How a pixel matrix ``A`` (original pixel -> augmented pixel, see
``augmentation.py``) updates a multi-frame sample, and the base class of the
multi-frame transforms.

Each transform updates, for every frame ``i``, ``cam2img[i] <- A @
cam2img[i]`` (``A`` lifted to 4x4, acting on ``(u*d, v*d, d, 1)``) and
``img_aug_mat[i] <- A @ img_aug_mat[i]``, and recomputes ``lidar2img =
cam2img[0] @ lidar2cam``. A flip is a mirror of the world ``M = diag(-1, 1,
1, 1)`` in ``cam``: ``cam2img' = A @ cam2img @ M``, ``lidar2cam' = M @
lidar2cam``, ``cur2prev' = M @ cur2prev @ M``, so every ``cam2img`` stays a
pinhole projection (with KITTI's baseline term) and the canonical-space
identity ``cam2img'_prev @ cur2prev' @ inv(cam2img'_cur) = A_prev @
cam2img_prev @ cur2prev @ inv(cam2img_cur) @ inv(A_cur)`` holds.

Annotations follow the same matrices:

- ``gt_bboxes_3d`` (``CameraInstance3DBoxes``) are mirrored by a flip with
  ``CameraInstance3DBoxes.flip('horizontal')`` (``x -> -x``, ``ry -> pi -
  ry``, the mirror ``M``; yaw is not wrapped, as in mmdet3d);
  ``LiDARInstance3DBoxes`` and ``points`` stay unchanged because
  ``lidar2cam`` carries the mirror. Resize and crop do not change 3D boxes.
- ``gt_bboxes`` ``(K, 4)`` ``(x1, y1, x2, y2)`` and ``centers_2d`` ``(K, 2)``
  are positions in the pixel frame above (the KITTI label convention: a box
  touching both image borders is ``[0, W - 1]``); both box corners are mapped
  by ``A`` and re-sorted, so a flip gives ``x1' = W - 1 - x2``, ``x2' = W - 1
  - x1``. ``depths`` never change (``A`` keeps the third coordinate).
- The crop clips ``gt_bboxes`` to the pixel-centre range ``[0, W' - 1] x [0,
  H' - 1]`` and drops the instances whose clipped box is empty (``x2 <= x1``
  or ``y2 <= y1``) from every per-instance key at once (``gt_bboxes``,
  ``gt_bboxes_labels``, ``gt_ignore_flags``, ``gt_bboxes_3d``,
  ``gt_labels_3d``, ``centers_2d``, ``depths``, ``attr_labels``), as mmdet's
  ``RandomCrop`` does. ``centers_2d`` are not clipped (the projected centre
  of a truncated object may lie outside the image).
"""
from abc import abstractmethod
from typing import List, Tuple

import numpy as np
import torch
from mmcv.transforms import BaseTransform
from mmdet3d.structures import CameraInstance3DBoxes, LiDARInstance3DBoxes

from ...geometry.image_transform import MIRROR_X, lift_pixel_matrix

#: Per-instance annotation keys, filtered together when instances are dropped.
INSTANCE_KEYS = ('gt_bboxes', 'gt_bboxes_labels', 'gt_ignore_flags',
                 'gt_bboxes_3d', 'gt_labels_3d', 'centers_2d', 'depths',
                 'attr_labels')

#: Keys computed after augmentation; they must not exist before it.
_POST_AUG_KEYS = ('depth_map', 'fg_mask')


def _check_frames(results: dict) -> Tuple[int, Tuple[int, int]]:
    """Validate the multi-frame keys of ``results`` and normalize the
    per-frame matrices to float64 arrays.

    Returns:
        tuple: number of frames ``N + 1`` and the common ``(H, W)``.
    """
    imgs = results.get('img')
    if not isinstance(imgs, (list, tuple)) or len(imgs) == 0:
        raise ValueError('img: expected a non-empty list of N+1 (H, W, C) '
                         f'arrays (current frame first), got '
                         f'{type(imgs).__name__}')
    shapes = []
    for img in imgs:
        if not isinstance(img, np.ndarray) or img.ndim not in (2, 3):
            raise ValueError('img: every frame must be an (H, W) or (H, W, C) '
                             f'array, got {getattr(img, "shape", type(img))}')
        shapes.append(img.shape)
    if any(shape != shapes[0] for shape in shapes):
        raise ValueError('img: all frames of a sample must have the same '
                         f'size, got shapes {shapes}')
    num_frames = len(imgs)
    for key in _POST_AUG_KEYS:
        if key in results:
            raise ValueError(f'{key}: found before the augmentation '
                             'transforms; compute it after them so that it '
                             'stays aligned with the augmented image')
    results['cam2img'] = _matrix_list(results, 'cam2img', num_frames, 4)
    if 'img_aug_mat' in results:
        results['img_aug_mat'] = _matrix_list(results, 'img_aug_mat',
                                              num_frames, 3)
    else:
        results['img_aug_mat'] = [np.eye(3) for _ in range(num_frames)]
    if 'cur2prev' in results:
        cur2prev = np.asarray(results['cur2prev'], dtype=np.float64)
        if cur2prev.shape != (num_frames - 1, 4, 4):
            raise ValueError(f'cur2prev: expected shape ({num_frames - 1}, 4, '
                             f'4) for {num_frames} frames, got '
                             f'{cur2prev.shape}')
        results['cur2prev'] = cur2prev
    if 'lidar2cam' in results:
        lidar2cam = np.asarray(results['lidar2cam'], dtype=np.float64)
        if lidar2cam.shape != (4, 4):
            raise ValueError('lidar2cam: expected shape (4, 4), got '
                             f'{lidar2cam.shape}')
        results['lidar2cam'] = lidar2cam
    elif 'lidar2img' in results:
        raise ValueError('lidar2img: present without lidar2cam, so it cannot '
                         'be recomputed after augmentation')
    return num_frames, shapes[0][:2]


def _matrix_list(results: dict, key: str, num_frames: int,
                 size: int) -> List[np.ndarray]:
    if key not in results:
        raise ValueError(f'{key}: missing (expected {num_frames} per-frame '
                         f'({size}, {size}) matrices)')
    mats = results[key]
    if len(mats) != num_frames:
        raise ValueError(f'{key}: expected {num_frames} matrices (one per '
                         f'frame of img), got {len(mats)}')
    out = []
    for mat in mats:
        mat = np.asarray(mat, dtype=np.float64)
        if mat.shape != (size, size) or not np.isfinite(mat).all():
            raise ValueError(f'{key}: expected finite ({size}, {size}) '
                             f'matrices, got shape {mat.shape}')
        out.append(mat)
    return out


def _transform_2d(results: dict, mat: np.ndarray) -> None:
    """Map ``gt_bboxes`` and ``centers_2d`` through the pixel matrix."""
    if 'gt_bboxes' in results:
        boxes = results['gt_bboxes']
        if not isinstance(boxes, np.ndarray) or boxes.ndim != 2 or \
                boxes.shape[1] != 4:
            raise ValueError('gt_bboxes: expected a (K, 4) array, got '
                             f'{getattr(boxes, "shape", type(boxes))}')
        corners = boxes.reshape(-1, 2).astype(np.float64)
        corners = corners @ mat[:2, :2].T + mat[:2, 2]
        corners = corners.reshape(-1, 2, 2)
        new_boxes = np.concatenate(
            [corners.min(axis=1), corners.max(axis=1)], axis=1)
        results['gt_bboxes'] = new_boxes.astype(boxes.dtype)
    if 'centers_2d' in results:
        centers = results['centers_2d']
        if not isinstance(centers, np.ndarray) or centers.ndim != 2 or \
                centers.shape[1] != 2:
            raise ValueError('centers_2d: expected a (K, 2) array, got '
                             f'{getattr(centers, "shape", type(centers))}')
        new_centers = centers.astype(np.float64) @ mat[:2, :2].T + mat[:2, 2]
        results['centers_2d'] = new_centers.astype(centers.dtype)


def apply_pixel_matrix(results: dict,
                       mat: np.ndarray,
                       mirror: bool = False) -> None:
    """Update every frame's geometry and the annotations for a pixel matrix
    (and the world mirror for a flip), in place; see the module docstring.

    Args:
        results: pipeline results with the multi-frame keys, validated by
            :class:`MultiFrameTransform`.
        mat: ``(3, 3)`` pixel matrix ``A``, original -> augmented pixel.
        mirror: whether the transform is a flip (then ``MIRROR_X`` is
            applied in ``cam`` as well).
    """
    lifted = lift_pixel_matrix(mat)
    if mirror:
        results['cam2img'] = [
            lifted @ cam2img @ MIRROR_X for cam2img in results['cam2img']
        ]
        if 'lidar2cam' in results:
            results['lidar2cam'] = MIRROR_X @ results['lidar2cam']
        for key in ('cur2prev', 'cur2prev_exact'):
            if key in results:
                results[key] = MIRROR_X @ results[key] @ MIRROR_X
        if 'gt_bboxes_3d' in results:
            boxes_3d = results['gt_bboxes_3d']
            if isinstance(boxes_3d, CameraInstance3DBoxes):
                boxes_3d = boxes_3d.clone()
                boxes_3d.flip('horizontal')
                results['gt_bboxes_3d'] = boxes_3d
            elif not isinstance(boxes_3d, LiDARInstance3DBoxes):
                raise ValueError(
                    'gt_bboxes_3d: expected CameraInstance3DBoxes '
                    "(box_type_3d='Camera') or LiDARInstance3DBoxes, got "
                    f'{type(boxes_3d).__name__}')
    else:
        results['cam2img'] = [
            lifted @ cam2img for cam2img in results['cam2img']
        ]
    results['img_aug_mat'] = [mat @ aug for aug in results['img_aug_mat']]
    if 'lidar2cam' in results:
        results['lidar2img'] = results['cam2img'][0] @ results['lidar2cam']
    _transform_2d(results, mat)


def drop_instances(results: dict, keep: np.ndarray) -> None:
    """Keep the instances selected by ``keep`` in every per-instance key
    (``INSTANCE_KEYS``), in place.

    Args:
        results: pipeline results.
        keep: ``(K,)`` bool, one per instance of ``gt_bboxes``.
    """
    num = len(keep)
    if num == 0:
        return
    for key in INSTANCE_KEYS:
        if key in results and len(results[key]) != num:
            raise ValueError(f'{key}: expected {num} instances (as in '
                             f'gt_bboxes), got {len(results[key])}')
    if keep.all():
        return
    for key in INSTANCE_KEYS:
        if key not in results:
            continue
        value = results[key]
        if isinstance(value, np.ndarray):
            results[key] = value[keep]
        elif isinstance(value, torch.Tensor):
            results[key] = value[torch.from_numpy(keep).to(value.device)]
        elif hasattr(value, 'tensor'):
            results[key] = value[torch.from_numpy(keep)]
        else:
            results[key] = [v for v, k in zip(value, keep) if k]


class MultiFrameTransform(BaseTransform):
    """Base of the multi-frame transforms: validates the frames and sets
    ``img_shape`` after the subclass changed the images."""

    def transform(self, results: dict) -> dict:
        """Apply the transform to all frames of ``results``.

        Args:
            results: pipeline results with the multi-frame keys of
                ``docs/conventions.md``.

        Returns:
            The updated ``results``.
        """
        num_frames, hw = _check_frames(results)
        self._apply(results, num_frames, hw)
        results['img_shape'] = results['img'][0].shape[:2]
        return results

    @abstractmethod
    def _apply(self, results: dict, num_frames: int, hw: Tuple[int,
                                                               int]) -> None:
        """Change the images and the geometry of all ``num_frames`` frames of
        size ``hw``."""
