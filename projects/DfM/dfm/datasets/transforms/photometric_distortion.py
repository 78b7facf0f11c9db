"""Photometric distortion of multi-frame samples, drawn independently for
every frame; the geometry is unchanged (the geometric augmentation is in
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
