"""Depth errors of the paper's appendix (Table "Depth estimation errors"):
median absolute error and the share of pixels with an error above 0.2 / 0.4
/ 0.8 / 1.6 m, on foreground pixels and on all pixels with LiDAR."""
import logging
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch
from mmdet3d.registry import METRICS
from mmengine.evaluator import BaseMetric
from mmengine.logging import print_log


def _as_numpy(value, name: str, shape: str = '(H, W)') -> np.ndarray:
    """numpy view of a tensor (detached, on the CPU) or array.

    Args:
        value: ``torch.Tensor`` or ``numpy.ndarray``.
        name: the field, used in the error message.
        shape: the expected shape, used in the error message.

    Raises:
        ValueError: ``value`` is neither a tensor nor an array.
    """
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy()
    if isinstance(value, np.ndarray):
        return value
    raise ValueError(f'{name}: expected a {shape} tensor or array, got '
                     f'{type(value).__name__}')


def _subsample(values: np.ndarray, max_count: Optional[int]) -> np.ndarray:
    """Deterministic, evenly spaced subset (raster order) of at most
    ``max_count`` values."""
    if max_count is None or values.size <= max_count:
        return values
    idx = np.linspace(0, values.size - 1, max_count).round().astype(np.int64)
    return values[idx]


@METRICS.register_module()
class DfMDepthMetric(BaseMetric):
    """Pixel-wise depth errors aggregated over the whole dataset.

    Per sample it reads, from the (dict-converted) data sample:

    - ``pred_depth_map``: ``(H, W)`` predicted depth (metres, e.g.
      ``DfMDepthHead.predict_depth_map``),
    - ``gt_depth_map``: ``(H, W)`` LiDAR depth at the same pixels (0 = no
      LiDAR), put there by the data pipeline,
    - ``gt_fg_mask``: ``(H, W)`` bool, pixels inside a GT 2D box,

    keeps the absolute errors ``|pred - gt|`` of the evaluated pixels (GT > 0,
    and inside ``depth_range`` when given), and reports over the
    concatenation of all samples' errors, separately for all and for
    foreground pixels (prefix ``depth/``):

    - ``{all,fg}_median_err``: the exact median (``numpy.median``: the mean of
      the two middle values for an even count), metres,
    - ``{all,fg}_err>{t}m``: percentage of pixels with error > ``t``,
    - ``{all,fg}_num_pixels``: how many pixels entered.

    The paper averages foreground errors per object (objects with >= 5 LiDAR
    points); without instance masks in the data sample this metric pools
    foreground pixels instead. A set with no pixel gives ``nan`` for its
    median and percentages, with a warning.

    Args:
        thresholds: error thresholds in metres.
        depth_range: ``(d_min, d_max)`` of GT depths evaluated (the model's
            bin range: it cannot predict outside it); ``None``: all LiDAR.
        max_pixels_per_sample: if set, at most this many pixels per sample
            and per set (all / fg), taken evenly spaced in raster order
            (deterministic); ``None`` keeps every pixel (exact).
        collect_device: ``'cpu'`` or ``'gpu'``, for distributed collection.
        prefix: metric name prefix (default ``'depth'``).
    """
    default_prefix = 'depth'

    def __init__(self,
                 thresholds: Sequence[float] = (0.2, 0.4, 0.8, 1.6),
                 depth_range: Optional[Sequence[float]] = (2.0, 59.6),
                 max_pixels_per_sample: Optional[int] = None,
                 collect_device: str = 'cpu',
                 prefix: Optional[str] = None) -> None:
        super().__init__(collect_device=collect_device, prefix=prefix)
        if depth_range is not None and not (len(depth_range) == 2 and
                                            depth_range[0] < depth_range[1]):
            raise ValueError('depth_range must be (d_min, d_max) with d_min '
                             f'< d_max, or None; got {depth_range}')
        if max_pixels_per_sample is not None and max_pixels_per_sample < 1:
            raise ValueError('max_pixels_per_sample must be >= 1 or None, '
                             f'got {max_pixels_per_sample}')
        self.thresholds = tuple(float(t) for t in thresholds)
        self.depth_range = None if depth_range is None else (float(
            depth_range[0]), float(depth_range[1]))
        self.max_pixels_per_sample = max_pixels_per_sample

    def process(self, data_batch: dict, data_samples: Sequence[dict]) -> None:
        """Store the per-pixel errors of each sample of the batch."""
        for sample in data_samples:
            arrays = {}
            for key in ('pred_depth_map', 'gt_depth_map', 'gt_fg_mask'):
                if key not in sample:
                    raise ValueError(
                        f'DfMDepthMetric: data sample has no {key!r} field '
                        f'(has {sorted(sample)})')
                arrays[key] = _as_numpy(sample[key], key)
            pred = arrays['pred_depth_map'].astype(np.float32)
            gt = arrays['gt_depth_map'].astype(np.float32)
            fg = arrays['gt_fg_mask'].astype(bool)
            if pred.ndim != 2 or pred.shape != gt.shape or (fg.shape
                                                            != gt.shape):
                raise ValueError(
                    'DfMDepthMetric: pred_depth_map, gt_depth_map and '
                    'gt_fg_mask must be (H, W) of one size, got '
                    f'{pred.shape}, {gt.shape}, {fg.shape}')
            if not np.isfinite(pred).all():
                raise ValueError('DfMDepthMetric: pred_depth_map has '
                                 'non-finite values')
            if not np.isfinite(gt).all() or (gt < 0).any():
                raise ValueError('DfMDepthMetric: gt_depth_map must be '
                                 'finite and >= 0 (0 = no LiDAR)')
            valid = gt > 0
            if self.depth_range is not None:
                valid &= (gt >= self.depth_range[0]) & (
                    gt <= self.depth_range[1])
            err = np.abs(pred - gt)
            self.results.append(
                dict(
                    err_all=_subsample(err[valid], self.max_pixels_per_sample),
                    err_fg=_subsample(err[valid & fg],
                                      self.max_pixels_per_sample)))

    def compute_metrics(self, results: List[dict]) -> Dict[str, float]:
        """Median and threshold percentages over all stored errors."""
        metrics = {}
        for name in ('all', 'fg'):
            errors = np.concatenate([
                np.asarray(r[f'err_{name}'], dtype=np.float32) for r in results
            ]) if results else np.zeros(0, np.float32)
            metrics[f'{name}_num_pixels'] = int(errors.size)
            if errors.size == 0:
                print_log(
                    f'DfMDepthMetric: no {name} pixel with LiDAR depth; its '
                    'errors are nan',
                    logger='current',
                    level=logging.WARNING)
                metrics[f'{name}_median_err'] = float('nan')
                for t in self.thresholds:
                    metrics[f'{name}_err>{t:g}m'] = float('nan')
                continue
            metrics[f'{name}_median_err'] = float(
                np.median(errors.astype(np.float64)))
            for t in self.thresholds:
                metrics[f'{name}_err>{t:g}m'] = float(
                    100.0 * np.count_nonzero(errors > t) / errors.size)
        return metrics
