"""Photometric distortion of multi-frame samples, drawn per frame or once per
sample; the geometry is unchanged (the geometric augmentation is in
``augmentation.py``)."""
from typing import List, Sequence

import mmcv
import numpy as np
from mmcv.transforms import BaseTransform
from mmcv.transforms.utils import cache_randomness
from mmdet3d.registry import TRANSFORMS

__all__ = ['MultiFramePhotoMetricDistortion']


@TRANSFORMS.register_module()
class MultiFramePhotoMetricDistortion(BaseTransform):
    """mmdet's ``PhotoMetricDistortion`` on every frame of a sample.

    The steps and parameters of mmdet's transform, each with probability
    0.5: brightness offset, contrast factor (before or after the colour
    steps, a fair coin), saturation factor and hue offset (in HSV), then,
    with probability ``channel_swap_prob``, a uniformly random permutation
    of the three channels (the identity included, as in mmdet, which uses
    0.5). The saturation is clipped to ``[0, 1]`` as mmdet 3.x does (2.x
    lets a factor > 1 push colours below 0).

    ``share_across_frames=False`` draws every frame independently: what the
    DfM release does, whose ``VideoPipeline`` reruns mmdet's transform on
    each frame. ``True`` draws once per sample and applies the same
    distortion to every frame, so the frames stay photometrically consistent
    (identical frames give identical outputs; a channel swap, if drawn, is
    the same in all of them).

    Images must be 3-channel BGR; they come out float32, values not clipped.
    Geometry and metainfo are unchanged.

    Args:
        brightness_delta: >= 0, brightness offset drawn from
            ``U(-delta, delta)``.
        contrast_range: ``(low, high)`` with ``0 <= low <= high``.
        saturation_range: ``(low, high)`` with ``0 <= low <= high``.
        hue_delta: in ``[0, 180]``, hue offset in degrees drawn from
            ``U(-delta, delta)``.
        channel_swap_prob: in ``[0, 1]``, probability of the channel
            permutation.
        share_across_frames: one draw for all frames of a sample (True) or
            one per frame (False).
    """

    def __init__(self,
                 brightness_delta: float = 32,
                 contrast_range: Sequence[float] = (0.5, 1.5),
                 saturation_range: Sequence[float] = (0.5, 1.5),
                 hue_delta: float = 18,
                 channel_swap_prob: float = 0.,
                 share_across_frames: bool = False) -> None:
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
        if not 0 <= channel_swap_prob <= 1:
            raise ValueError('channel_swap_prob must be in [0, 1], got '
                             f'{channel_swap_prob}')
        if not isinstance(share_across_frames, bool):
            raise ValueError('share_across_frames must be a bool, got '
                             f'{share_across_frames!r}')
        self.brightness_delta = float(brightness_delta)
        self.contrast_range = (float(contrast_range[0]),
                               float(contrast_range[1]))
        self.saturation_range = (float(saturation_range[0]),
                                 float(saturation_range[1]))
        self.hue_delta = float(hue_delta)
        self.channel_swap_prob = float(channel_swap_prob)
        self.share_across_frames = share_across_frames

    def _draw(self) -> dict:
        """One frame's parameters (None: the step is skipped)."""
        flags = np.random.randint(2, size=4).astype(bool)
        swap = np.random.rand() < self.channel_swap_prob
        return dict(
            contrast_first=bool(np.random.randint(2)),
            brightness=np.random.uniform(-self.brightness_delta,
                                         self.brightness_delta)
            if flags[0] else None,
            contrast=np.random.uniform(
                *self.contrast_range) if flags[1] else None,
            saturation=np.random.uniform(
                *self.saturation_range) if flags[2] else None,
            hue=np.random.uniform(-self.hue_delta, self.hue_delta)
            if flags[3] else None,
            channel_order=np.random.permutation(3) if swap else None)

    @cache_randomness
    def _sample_params(self, num_frames: int) -> List[dict]:
        if self.share_across_frames:
            return [self._draw()] * num_frames
        return [self._draw() for _ in range(num_frames)]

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
        if params['channel_order'] is not None:
            img = np.ascontiguousarray(img[..., params['channel_order']])
        return img

    def transform(self, results: dict) -> dict:
        """Distort every frame of ``results['img']``.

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
                f'hue_delta={self.hue_delta}, '
                f'channel_swap_prob={self.channel_swap_prob}, '
                f'share_across_frames={self.share_across_frames})')
