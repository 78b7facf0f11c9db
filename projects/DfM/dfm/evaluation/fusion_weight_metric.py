"""Where a fused DfM model trusts matching (stereo) rather than monocular
cues: the stereo fusion weight on static- vs moving-camera samples and on
moving vs static objects (the analysis of the paper's Fig. 5)."""
import logging
from typing import Dict, List, Optional, Sequence

import mmengine
import numpy as np
from mmdet3d.registry import METRICS
from mmengine.evaluator import BaseMetric
from mmengine.logging import print_log

from .depth_metric import _as_numpy

_NAME = 'DfMFusionWeightMetric'
#: Tolerance (pixels) of the "cell centre inside an interval" tests, so that
#: a centre on a box edge stays inside despite rounding of the mapping.
_EDGE_TOL = 1e-6


def _aug_matrix(value) -> np.ndarray:
    """The current frame's ``(3, 3)`` original -> augmented pixel matrix.

    Args:
        value: metainfo ``img_aug_mat``: a list / array of ``(3, 3)``
            matrices, one per frame (the current first), or one ``(3, 3)``.

    Raises:
        ValueError: not an axis-aligned affine map (the flips, resizes,
            crops and paddings of the pipeline are).
    """
    mat = np.asarray(value, dtype=np.float64)
    if mat.ndim == 3 and len(mat) > 0:
        mat = mat[0]
    if mat.shape != (3, 3) or not np.isfinite(mat).all():
        raise ValueError(f'{_NAME}: img_aug_mat must be a finite (3, 3) '
                         'matrix or a list of them (current frame first), '
                         f'got shape {np.asarray(value).shape}')
    if mat[0, 1] != 0 or mat[1, 0] != 0 or mat[0, 0] == 0 or (
            mat[1, 1] == 0) or not np.array_equal(mat[2], [0., 0., 1.]):
        raise ValueError(f'{_NAME}: img_aug_mat must be an axis-aligned '
                         'affine map (flip / resize / crop / pad), got '
                         f'{mat.tolist()}')
    return mat


def _map_boxes(boxes: np.ndarray, aug: np.ndarray) -> np.ndarray:
    """Map ``(K, 4)`` boxes ``x1, y1, x2, y2`` by an axis-aligned affine
    ``(3, 3)`` pixel matrix; returns ``(K, 4)`` ``(lo_u, lo_v, hi_u, hi_v)``
    (a flip swaps the edges)."""
    scale = np.array([aug[0, 0], aug[1, 1]])
    shift = np.array([aug[0, 2], aug[1, 2]])
    first = boxes[:, :2] * scale + shift
    second = boxes[:, 2:] * scale + shift
    return np.concatenate(
        [np.minimum(first, second),
         np.maximum(first, second)], axis=1)


def _cells_inside(low: np.ndarray, high: np.ndarray, num: int,
                  stride: int) -> np.ndarray:
    """``(K, num)`` bool: feature cell ``j`` (centred on image coordinate
    ``stride * j``) lies in ``[low_k, high_k]``."""
    centres = stride * np.arange(num, dtype=np.float64)
    return (centres >= low[:, None] - _EDGE_TOL) & (
        centres <= high[:, None] + _EDGE_TOL)


def _mean_or_nan(total: float, count: int, what: str) -> float:
    if count == 0:
        print_log(
            f'{_NAME}: no {what}; its mean fusion weight is nan',
            logger='current',
            level=logging.WARNING)
        return float('nan')
    return float(total / count)


@METRICS.register_module()
class DfMFusionWeightMetric(BaseMetric):
    """Mean stereo fusion weight by camera motion and by object motion.

    Per sample it reads, from the (dict-converted) data sample:

    - ``pred_fusion_weight``: ``(h, w)`` weight of the stereo path in
      ``[0, 1]`` (``DfMDetector.predict``; absent for the ``'shared'``
      fusion, which has no weight) at feature stride ``s`` of the augmented
      image, cropped to ``(ceil(H / s), ceil(W / s))`` of ``img_shape``
      ``(H, W)``; cell ``j`` is centred on augmented coordinate ``s * j``,
    - metainfo ``img_aug_mat`` (current frame's original -> augmented
      pixel matrix), ``ori_shape``, ``img_shape``, ``sample_idx``,
      ``static_camera`` and, with ``min_baseline > 0``, ``cur2prev``
      (``cur2prev_exact`` instead when present) and ``pose_valid``.

    A feature cell is *valid* when its centre, mapped back to the original
    image, lies inside it (``[-0.5, W - 0.5] x [-0.5, H - 0.5]``), i.e. not
    in padding. A sample is a *static-camera* sample when its metainfo
    ``static_camera`` is True (no preceding frame, the current one stands
    in) or when the largest translation of its valid ``cur2prev`` is below
    ``min_baseline`` (the camera did not move, e.g. a car waiting at a
    light); otherwise it is a *moving-camera* sample.

    Objects are the GT instances of the info file ``ann_file`` (mmdet3d's
    v2 format) entry at the data sample's ``sample_idx`` -- the dataset
    index (mmengine's ``BaseDataset.get_data_info`` sets it), which is how
    ``KittiMetric`` reads it too -- except ``bbox_label == -1``
    (``DontCare``). An object's
    weight is the mean over the valid cells whose centre lies inside its 2D
    ``bbox`` (original pixels, mapped by ``img_aug_mat``); objects with no
    such cell (boxes narrower than a cell, cropped away) are left out.
    Objects are analysed on moving-camera samples only: without camera
    motion the stereo volume carries no depth cue anywhere, whether the
    object moves or not.

    ``moving_flags_file`` is the synthetic tree's ``synthetic_kitti.json``
    (``dfm.synthetic.generate``): each entry of its ``samples`` has
    ``sample_idx`` and ``label_moving``, one bool per line of the label
    file (``DontCare`` lines included), matched by the info entry's own
    ``sample_idx`` (the frame number). Flag ``k`` belongs to instance
    ``k`` of the info file; checked against the converter
    (``dfm.datasets.converters``): ``read_label`` keeps every non-empty
    label line in file order (the generator writes no empty line) and
    ``_instances_v2`` writes one instance per line in that order,
    ``DontCare`` included with ``bbox_label`` -1. A sample whose flag count
    differs from its instance count raises ``ValueError``.

    Reported (prefix ``fusion_weight/``), pooled over cells or averaged over
    objects:

    - ``{all,static_cam,moving_cam}_mean``: mean weight of the valid cells
      of all / static-camera / moving-camera samples, with
      ``..._num_pixels`` (cells) and ``..._num_samples``,
    - ``objects_mean``, ``objects_num``: mean over objects (moving-camera
      samples) of the object's weight,
    - with ``moving_flags_file`` also ``{moving,static}_obj_mean`` and
      ``{moving,static}_obj_num``: the same over moving / static objects.

    An empty set gives ``nan`` for its mean, with a warning.

    Args:
        ann_file: v2 info file (``.pkl``) with the GT ``instances``.
        moving_flags_file: ``synthetic_kitti.json`` with per-label moving
            flags; ``None``: no moving / static object split.
        stride: feature stride ``s`` of ``pred_fusion_weight``.
        min_baseline: samples whose preceding cameras are all closer than
            this (metres) count as static-camera samples; ``0``: only the
            metainfo ``static_camera`` flag decides.
        backend_args: file backend arguments of ``mmengine.load``.
        collect_device: ``'cpu'`` or ``'gpu'``, for distributed collection.
        prefix: metric name prefix (default ``'fusion_weight'``).
    """
    default_prefix = 'fusion_weight'

    def __init__(self,
                 ann_file: str,
                 moving_flags_file: Optional[str] = None,
                 stride: int = 4,
                 min_baseline: float = 0.05,
                 backend_args: Optional[dict] = None,
                 collect_device: str = 'cpu',
                 prefix: Optional[str] = None) -> None:
        super().__init__(collect_device=collect_device, prefix=prefix)
        if isinstance(stride,
                      bool) or not isinstance(stride, int) or stride < 1:
            raise ValueError(f'{_NAME}: stride must be an integer >= 1, got '
                             f'{stride!r}')
        if not np.isfinite(min_baseline) or min_baseline < 0:
            raise ValueError(f'{_NAME}: min_baseline must be a finite number '
                             f'>= 0 (metres), got {min_baseline!r}')
        self.ann_file = ann_file
        self.moving_flags_file = moving_flags_file
        self.stride = stride
        self.min_baseline = float(min_baseline)
        self.backend_args = backend_args
        self._instances: Optional[List[dict]] = None
        self._moving_flags: Optional[Dict[int, np.ndarray]] = None

    def _load_instances(self) -> List[dict]:
        """``dict(sample_idx, bbox (M, 4), label (M,))`` of every entry of
        the info file's ``data_list``, in file order (``sample_idx`` is the
        info's own, e.g. the KITTI frame number)."""
        infos = mmengine.load(self.ann_file, backend_args=self.backend_args)
        if not isinstance(infos, dict) or 'data_list' not in infos:
            raise ValueError(f'{_NAME}: ann_file {self.ann_file} is not a v2 '
                             "info file (a dict with 'data_list')")
        out = []
        for info in infos['data_list']:
            instances = info.get('instances', [])
            bbox = np.array([inst['bbox'] for inst in instances],
                            dtype=np.float64).reshape(-1, 4)
            if not np.isfinite(bbox).all() or (bbox[:, 2:]
                                               < bbox[:, :2]).any():
                raise ValueError(
                    f'{_NAME}: ann_file sample {info["sample_idx"]} has a '
                    'bbox that is not finite x1, y1, x2, y2 with x1 <= x2, '
                    'y1 <= y2')
            out.append(
                dict(
                    sample_idx=int(info['sample_idx']),
                    bbox=bbox,
                    label=np.array([inst['bbox_label'] for inst in instances],
                                   dtype=np.int64)))
        return out

    def _load_moving_flags(self) -> Dict[int, np.ndarray]:
        """``sample_idx -> (M,) bool`` moving flag of every label line."""
        meta = mmengine.load(
            self.moving_flags_file,
            file_format='json',
            backend_args=self.backend_args)
        samples = meta.get('samples') if isinstance(meta, dict) else None
        if not isinstance(samples, list) or any('label_moving' not in s
                                                for s in samples):
            raise ValueError(
                f'{_NAME}: moving_flags_file {self.moving_flags_file} must '
                "hold a 'samples' list whose entries have 'sample_idx' and "
                "'label_moving' (synthetic_kitti.json of "
                'dfm.synthetic.generate)')
        return {
            int(s['sample_idx']): np.array(s['label_moving'], dtype=bool)
            for s in samples
        }

    def _objects(self, position: int) -> Dict[str, np.ndarray]:
        """Boxes ``(K, 4)`` (original pixels) of the cared objects of the
        ``position``-th entry of the info file and, with moving flags, their
        ``(K,)`` flags."""
        if self._instances is None:
            self._instances = self._load_instances()
        if not 0 <= position < len(self._instances):
            raise ValueError(
                f'{_NAME}: data sample sample_idx {position} is not an entry '
                f'of ann_file {self.ann_file} ({len(self._instances)} '
                'entries; the dataset index, as KittiMetric reads it)')
        inst = self._instances[position]
        sample_idx = inst['sample_idx']
        cared = inst['label'] != -1
        out = dict(bbox=inst['bbox'][cared])
        if self.moving_flags_file is not None:
            if self._moving_flags is None:
                self._moving_flags = self._load_moving_flags()
            flags = self._moving_flags.get(sample_idx)
            if flags is None or len(flags) != len(cared):
                raise ValueError(
                    f'{_NAME}: moving_flags_file has '
                    f'{"no" if flags is None else len(flags)} label_moving '
                    f'flags for sample_idx {sample_idx}, ann_file has '
                    f'{len(cared)} instances (expected one flag per '
                    'instance, DontCare included)')
            out['moving'] = flags[cared]
        return out

    def _baseline_static(self, sample: dict) -> bool:
        """True when every valid preceding camera lies closer than
        ``min_baseline`` (False without a valid one)."""
        if self.min_baseline == 0:
            return False
        key = 'cur2prev_exact' if 'cur2prev_exact' in sample else 'cur2prev'
        if key not in sample:
            raise ValueError(f'{_NAME}: data sample has no {key!r} (needed '
                             'with min_baseline > 0)')
        cur2prev = np.asarray(sample[key], dtype=np.float64)
        if cur2prev.ndim != 3 or cur2prev.shape[1:] != (4, 4):
            raise ValueError(f'{_NAME}: {key} must be (N, 4, 4), got '
                             f'{cur2prev.shape}')
        valid = np.asarray(
            sample.get('pose_valid', np.ones(len(cur2prev), dtype=bool)),
            dtype=bool)
        if valid.shape != (len(cur2prev), ):
            raise ValueError(f'{_NAME}: pose_valid must be ({len(cur2prev)},)'
                             f', got {valid.shape}')
        if not valid.any():
            return False
        baseline = np.linalg.norm(cur2prev[valid, :3, 3], axis=-1)
        if not np.isfinite(baseline).all():
            raise ValueError(f'{_NAME}: {key} has non-finite translations')
        return bool(baseline.max() < self.min_baseline)

    def process(self, data_batch: dict, data_samples: Sequence[dict]) -> None:
        """Store each sample's weight sum over valid cells, their count, its
        camera class and its objects' weights."""
        for sample in data_samples:
            if 'pred_fusion_weight' not in sample:
                raise ValueError(
                    f'{_NAME}: data sample has no pred_fusion_weight (has '
                    f'{sorted(sample)}); the model must fuse with a weight '
                    "(the 'shared' fusion has none)")
            for key in ('img_aug_mat', 'ori_shape', 'img_shape', 'sample_idx',
                        'static_camera'):
                if key not in sample:
                    raise ValueError(f'{_NAME}: data sample has no {key!r} '
                                     f'metainfo (has {sorted(sample)})')
            weight = _as_numpy(
                sample['pred_fusion_weight'],
                f'{_NAME}: pred_fusion_weight',
                shape='(h, w)').astype(np.float64)
            height, width = (int(v) for v in sample['img_shape'][:2])
            expected = (-(-height // self.stride), -(-width // self.stride))
            if weight.shape != expected:
                raise ValueError(
                    f'{_NAME}: pred_fusion_weight must be {expected} '
                    f'(img_shape {(height, width)} at stride {self.stride}), '
                    f'got {weight.shape}')
            # False for NaN too
            if not ((weight >= 0) & (weight <= 1)).all():
                raise ValueError(f'{_NAME}: pred_fusion_weight must be '
                                 'finite and in [0, 1]')
            aug = _aug_matrix(sample['img_aug_mat'])
            ori_h, ori_w = (int(v) for v in sample['ori_shape'][:2])
            content = _map_boxes(
                np.array([[-0.5, -0.5, ori_w - 0.5, ori_h - 0.5]]), aug)
            rows_valid = _cells_inside(content[:, 1], content[:, 3],
                                       expected[0], self.stride)[0]
            cols_valid = _cells_inside(content[:, 0], content[:, 2],
                                       expected[1], self.stride)[0]

            objects = self._objects(int(sample['sample_idx']))
            boxes = _map_boxes(objects['bbox'], aug)
            rows = _cells_inside(boxes[:, 1], boxes[:, 3], expected[0],
                                 self.stride) & rows_valid
            cols = _cells_inside(boxes[:, 0], boxes[:, 2], expected[1],
                                 self.stride) & cols_valid
            counts = rows.sum(1) * cols.sum(1)
            sums = ((rows.astype(np.float64) @ weight) * cols).sum(1)
            entered = counts > 0
            self.results.append(
                dict(
                    static_camera=bool(sample['static_camera'])
                    or self._baseline_static(sample),
                    weight_sum=float(
                        rows_valid.astype(np.float64) @ weight
                        @ cols_valid.astype(np.float64)),
                    num_pixels=int(rows_valid.sum() * cols_valid.sum()),
                    object_means=sums[entered] / counts[entered],
                    object_moving=objects['moving'][entered]
                    if 'moving' in objects else None))

    def compute_metrics(self, results: List[dict]) -> Dict[str, float]:
        """Pooled cell means per camera class and object means."""
        static = np.array([r['static_camera'] for r in results], dtype=bool)
        sums = np.array([r['weight_sum'] for r in results], dtype=np.float64)
        pixels = np.array([r['num_pixels'] for r in results], dtype=np.int64)
        metrics = {}
        for name, sel, what in (('all', np.ones_like(static),
                                 'samples'), ('static_cam', static,
                                              'static-camera samples'),
                                ('moving_cam', ~static,
                                 'moving-camera samples')):
            num = int(pixels[sel].sum())
            metrics[f'{name}_mean'] = _mean_or_nan(
                float(sums[sel].sum()), num, f'valid cell in {what}')
            metrics[f'{name}_num_pixels'] = num
            metrics[f'{name}_num_samples'] = int(sel.sum())
        moving_cam = [r for r, s in zip(results, static) if not s]
        means = np.concatenate([r['object_means']
                                for r in moving_cam] + [np.zeros(0)])
        sets = [('objects', np.ones(means.shape, dtype=bool), 'object')]
        if self.moving_flags_file is not None:
            moving = np.concatenate([r['object_moving'] for r in moving_cam] +
                                    [np.zeros(0, dtype=bool)])
            sets += [('moving_obj', moving, 'moving object'),
                     ('static_obj', ~moving, 'static object')]
        for name, sel, what in sets:
            num = int(sel.sum())
            metrics[f'{name}_mean'] = _mean_or_nan(
                float(means[sel].sum()), num,
                f'{what} in moving-camera samples')
            metrics[f'{name}_num'] = num
        return metrics
