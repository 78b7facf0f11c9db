"""Multi-frame image augmentation expressed as geometry.

The same random flip, resize, crop and padding is applied to the current
frame and to every preceding frame of a sample; photometric distortion is
drawn independently per frame. Every geometric transform is a 3x3 pixel
matrix ``A`` (original pixel -> augmented pixel, built by
``dfm.geometry.image_transform``) following the pixel convention of
``projects/DfM/docs/conventions.md`` (pixel centres at integer coordinates,
the image spans ``[-0.5, W - 0.5]``):

- flip: ``u' = W - 1 - u``,
- resize ``(H, W) -> (H', W')`` (``mmcv.imresize``, cv2 bilinear, half-pixel
  aligned): ``u' = (u + 0.5) * W'/W - 0.5``, ``v' = (v + 0.5) * H'/H - 0.5``,
- crop at ``(x0, y0)``: ``u' = u - x0``, ``v' = v - y0``,
- padding on the right/bottom: identity.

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

``img_shape`` is set to the image size after each transform; the padding
sets ``img_shape`` and ``pad_shape`` to the padded size, like mmcv's
``Pad``. The LiDAR depth map and foreground mask are computed after these
transforms (from ``img_shape`` and ``lidar2img``); finding ``depth_map`` or
``fg_mask`` already in the results is an error.
"""
from abc import abstractmethod
from typing import List, Optional, Sequence, Tuple

import mmcv
import numpy as np
import torch
from mmcv.transforms import BaseTransform
from mmcv.transforms.utils import cache_randomness
from mmdet3d.registry import TRANSFORMS
from mmdet3d.structures import CameraInstance3DBoxes, LiDARInstance3DBoxes

from ...geometry.image_transform import (MIRROR_X, crop_matrix, flip_matrix,
                                         lift_pixel_matrix, resize_matrix)

# the pixel matrices stay importable from dfm.datasets.transforms (where
# dfm.visualization and the tests of dfm.apis import them) until those import
# them from dfm.geometry
__all__ = [
    'MIRROR_X', 'crop_matrix', 'flip_matrix', 'lift_pixel_matrix',
    'resize_matrix', 'MultiFrameRandomFlip', 'MultiFrameRandomResize',
    'MultiFrameBottomCrop', 'MultiFramePad', 'MultiFramePhotoMetricDistortion'
]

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


def _apply_pixel_matrix(results: dict,
                        mat: np.ndarray,
                        mirror: bool = False) -> None:
    """Update every frame's geometry and the annotations for the pixel matrix
    ``mat`` (and the world mirror for a flip); see the module docstring."""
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


def _drop_instances(results: dict, keep: np.ndarray) -> None:
    """Keep the instances selected by ``keep`` in every per-instance key."""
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


class _MultiFrameTransform(BaseTransform):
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


@TRANSFORMS.register_module()
class MultiFrameRandomFlip(_MultiFrameTransform):
    """Flip all frames horizontally, together, with probability ``prob``.

    The flip is represented as the world mirror ``MIRROR_X`` (module
    docstring). Updates ``img``, ``cam2img``, ``img_aug_mat``, ``lidar2cam``,
    ``lidar2img``, ``cur2prev``, ``gt_bboxes_3d``, ``gt_bboxes``,
    ``centers_2d``, ``img_shape``, ``flip`` (the net flip state: flipping a
    flipped sample un-flips it) and ``flip_direction``.

    Args:
        prob: probability of flipping, in ``[0, 1]``.
    """

    def __init__(self, prob: float = 0.5) -> None:
        if not 0. <= prob <= 1.:
            raise ValueError(f'prob must be in [0, 1], got {prob}')
        self.prob = prob

    @cache_randomness
    def _sample_flip(self) -> bool:
        return bool(np.random.rand() < self.prob)

    def _apply(self, results: dict, num_frames: int, hw: Tuple[int,
                                                               int]) -> None:
        if num_frames > 1 and 'cur2prev' not in results:
            raise ValueError('cur2prev: missing; a flip must mirror the '
                             f'motion of the {num_frames - 1} preceding '
                             'frame(s)')
        flipped = self._sample_flip()
        if flipped:
            results['img'] = [
                mmcv.imflip(img, 'horizontal') for img in results['img']
            ]
            _apply_pixel_matrix(results, flip_matrix(hw[1]), mirror=True)
        net_flip = bool(results.get('flip', False)) != flipped
        results['flip'] = net_flip
        results['flip_direction'] = 'horizontal' if net_flip else None

    def __repr__(self) -> str:
        return f'{self.__class__.__name__}(prob={self.prob})'


@TRANSFORMS.register_module()
class MultiFrameRandomResize(_MultiFrameTransform):
    """Resize all frames by the same random factor ``s ~ U(scale_range)``.

    The output size is ``(int(H * s + 0.5), int(W * s + 0.5))`` (as mmcv
    rounds); the pixel matrix uses the exact size ratio of each axis. Updates
    ``img``, ``cam2img``, ``img_aug_mat``, ``lidar2img``, ``gt_bboxes``,
    ``centers_2d``, ``img_shape`` and ``scale_factor`` (cumulative ``(w, h)``
    factor).

    Interpolation is cv2 bilinear (``mmcv.imresize``), which is half-pixel
    aligned; cv2's nearest mode is not, so it is not offered.

    Args:
        scale_range: ``(low, high)`` with ``0 < low <= high`` (the paper:
            ``(0.95, 1.05)``); ``low == high`` resizes by a fixed factor.
    """

    def __init__(self, scale_range: Sequence[float] = (0.95, 1.05)) -> None:
        if len(scale_range) != 2 or not 0 < scale_range[0] <= scale_range[1]:
            raise ValueError('scale_range must be (low, high) with 0 < low <= '
                             f'high, got {tuple(scale_range)}')
        self.scale_range = (float(scale_range[0]), float(scale_range[1]))

    @cache_randomness
    def _sample_scale(self) -> float:
        return float(np.random.uniform(*self.scale_range))

    def _apply(self, results: dict, num_frames: int, hw: Tuple[int,
                                                               int]) -> None:
        scale = self._sample_scale()
        height, width = hw
        new_hw = (int(height * scale + 0.5), int(width * scale + 0.5))
        if min(new_hw) < 1:
            raise ValueError(f'img: a {height}x{width} image resized by '
                             f'{scale:.3f} would be empty')
        results['img'] = [
            mmcv.imresize(
                img, (new_hw[1], new_hw[0]),
                interpolation='bilinear',
                backend='cv2') for img in results['img']
        ]
        _apply_pixel_matrix(results, resize_matrix(hw, new_hw))
        w_scale, h_scale = results.get('scale_factor', (1., 1.))
        results['scale_factor'] = (w_scale * new_hw[1] / width,
                                   h_scale * new_hw[0] / height)

    def __repr__(self) -> str:
        return f'{self.__class__.__name__}(scale_range={self.scale_range})'


@TRANSFORMS.register_module()
class MultiFrameBottomCrop(_MultiFrameTransform):
    """Crop all frames to their bottom ``crop_height`` rows (and optionally
    to ``crop_width`` columns at one random horizontal offset).

    Images with at most ``crop_height`` rows (``crop_width`` columns) keep
    all of them. Updates ``img``, ``cam2img``, ``img_aug_mat``, ``lidar2img``,
    ``gt_bboxes`` (clipped; empty instances dropped from every per-instance
    key), ``centers_2d`` and ``img_shape``.

    Args:
        crop_height: rows kept at the bottom (the paper: 320), > 0.
        crop_width: columns kept, > 0, or None to keep the full width.
    """

    def __init__(self,
                 crop_height: int = 320,
                 crop_width: Optional[int] = None) -> None:
        if int(crop_height) != crop_height or crop_height <= 0:
            raise ValueError(
                f'crop_height must be a positive integer, got {crop_height}')
        if crop_width is not None and (int(crop_width) != crop_width
                                       or crop_width <= 0):
            raise ValueError('crop_width must be None or a positive integer, '
                             f'got {crop_width}')
        self.crop_height = int(crop_height)
        self.crop_width = None if crop_width is None else int(crop_width)

    @cache_randomness
    def _sample_x0(self, width: int) -> int:
        if self.crop_width is None or width <= self.crop_width:
            return 0
        return int(np.random.randint(0, width - self.crop_width + 1))

    def _apply(self, results: dict, num_frames: int, hw: Tuple[int,
                                                               int]) -> None:
        height, width = hw
        new_h = min(height, self.crop_height)
        new_w = width if self.crop_width is None else min(
            width, self.crop_width)
        y0 = height - new_h
        x0 = self._sample_x0(width)
        results['img'] = [
            np.ascontiguousarray(img[y0:, x0:x0 + new_w])
            for img in results['img']
        ]
        _apply_pixel_matrix(results, crop_matrix(x0, y0))
        if 'gt_bboxes' in results:
            boxes = results['gt_bboxes']
            boxes[:, 0::2] = boxes[:, 0::2].clip(0, new_w - 1)
            boxes[:, 1::2] = boxes[:, 1::2].clip(0, new_h - 1)
            keep = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
            _drop_instances(results, keep)

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(crop_height={self.crop_height}, '
                f'crop_width={self.crop_width})')


@TRANSFORMS.register_module()
class MultiFramePad(_MultiFrameTransform):
    """Pad all frames on the right and bottom to multiples of
    ``size_divisor``; no pixel coordinate changes.

    Updates ``img``, ``img_shape`` and ``pad_shape`` (both the padded
    ``(H, W)``, as mmcv's ``Pad``), ``pad_size_divisor``.

    Args:
        size_divisor: > 0 (32 for the backbone).
        pad_val: value of the padded pixels.
    """

    def __init__(self, size_divisor: int = 32, pad_val: float = 0) -> None:
        if int(size_divisor) != size_divisor or size_divisor <= 0:
            raise ValueError('size_divisor must be a positive integer, got '
                             f'{size_divisor}')
        self.size_divisor = int(size_divisor)
        self.pad_val = pad_val

    def _apply(self, results: dict, num_frames: int, hw: Tuple[int,
                                                               int]) -> None:
        div = self.size_divisor
        padded = (-(-hw[0] // div) * div, -(-hw[1] // div) * div)
        results['img'] = [
            mmcv.impad(img, shape=padded, pad_val=self.pad_val)
            for img in results['img']
        ]
        results['pad_shape'] = padded
        results['pad_size_divisor'] = div

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(size_divisor={self.size_divisor}, '
                f'pad_val={self.pad_val})')


@TRANSFORMS.register_module()
class MultiFramePhotoMetricDistortion(BaseTransform):
    """Photometric distortion drawn independently for every frame.

    Per frame, as mmdet's ``PhotoMetricDistortion`` and with its parameters,
    each step with probability 0.5: brightness, contrast (before or after the
    colour steps), saturation and hue (in HSV). mmdet's random channel swap
    is not applied: a different channel order per frame would break the
    photometric consistency that matching relies on. Images must be 3-channel
    BGR; they come out float32. Geometry is unchanged.

    Args:
        brightness_delta: >= 0, brightness offset drawn from
            ``U(-delta, delta)``.
        contrast_range: ``(low, high)`` with ``0 <= low <= high``.
        saturation_range: ``(low, high)`` with ``0 <= low <= high``.
        hue_delta: in ``[0, 180]``, hue offset in degrees drawn from
            ``U(-delta, delta)``.
    """

    def __init__(self,
                 brightness_delta: float = 32,
                 contrast_range: Sequence[float] = (0.5, 1.5),
                 saturation_range: Sequence[float] = (0.5, 1.5),
                 hue_delta: float = 18) -> None:
        if not brightness_delta >= 0:
            raise ValueError(
                f'brightness_delta must be >= 0, got {brightness_delta}')
        for name, rng in (('contrast_range', contrast_range),
                          ('saturation_range', saturation_range)):
            if len(rng) != 2 or not 0 <= rng[0] <= rng[1]:
                raise ValueError(f'{name} must be (low, high) with 0 <= low '
                                 f'<= high, got {tuple(rng)}')
        if not 0 <= hue_delta <= 180:
            raise ValueError(f'hue_delta must be in [0, 180], got {hue_delta}')
        self.brightness_delta = float(brightness_delta)
        self.contrast_range = (float(contrast_range[0]),
                               float(contrast_range[1]))
        self.saturation_range = (float(saturation_range[0]),
                                 float(saturation_range[1]))
        self.hue_delta = float(hue_delta)

    @cache_randomness
    def _sample_params(self, num_frames: int) -> List[dict]:
        params = []
        for _ in range(num_frames):
            flags = np.random.randint(2, size=5).astype(bool)
            params.append(
                dict(
                    contrast_first=bool(np.random.randint(2)),
                    brightness=np.random.uniform(-self.brightness_delta,
                                                 self.brightness_delta)
                    if flags[0] else None,
                    contrast=np.random.uniform(
                        *self.contrast_range) if flags[1] else None,
                    saturation=np.random.uniform(
                        *self.saturation_range) if flags[2] else None,
                    hue=np.random.uniform(-self.hue_delta, self.hue_delta)
                    if flags[3] else None))
        return params

    @staticmethod
    def _distort(img: np.ndarray, params: dict) -> np.ndarray:
        img = img.astype(np.float32)
        if params['brightness'] is not None:
            img += params['brightness']
        if params['contrast_first'] and params['contrast'] is not None:
            img *= params['contrast']
        if params['saturation'] is not None or params['hue'] is not None:
            hsv = mmcv.bgr2hsv(img)
            if params['saturation'] is not None:
                hsv[..., 1] *= params['saturation']
                hsv[..., 1] = hsv[..., 1].clip(0, 1)
            if params['hue'] is not None:
                hsv[..., 0] = np.mod(hsv[..., 0] + params['hue'], 360.)
            img = mmcv.hsv2bgr(hsv)
        if not params['contrast_first'] and params['contrast'] is not None:
            img *= params['contrast']
        return img

    def transform(self, results: dict) -> dict:
        """Distort every frame of ``results['img']`` independently.

        Args:
            results: pipeline results with ``img``, a list of ``(H, W, 3)``
                BGR arrays.

        Returns:
            The updated ``results`` (float32 images).
        """
        imgs = results.get('img')
        if not isinstance(imgs, (list, tuple)) or len(imgs) == 0:
            raise ValueError('img: expected a non-empty list of (H, W, 3) '
                             f'arrays, got {type(imgs).__name__}')
        for img in imgs:
            if not isinstance(img, np.ndarray) or img.ndim != 3 or \
                    img.shape[2] != 3:
                raise ValueError(
                    'img: photometric distortion needs (H, W, 3) BGR frames, '
                    f'got {getattr(img, "shape", type(img))}')
        params = self._sample_params(len(imgs))
        results['img'] = [
            self._distort(img, prm) for img, prm in zip(imgs, params)
        ]
        return results

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}('
                f'brightness_delta={self.brightness_delta}, '
                f'contrast_range={self.contrast_range}, '
                f'saturation_range={self.saturation_range}, '
                f'hue_delta={self.hue_delta})')
