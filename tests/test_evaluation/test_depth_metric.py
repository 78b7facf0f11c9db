import math

import numpy as np
import pytest
import torch
from mmdet3d.registry import METRICS
from mmdet3d.structures import Det3DDataSample

from dfm.evaluation.depth_metric import DfMDepthMetric


def _sample(pred, gt, fg):
    sample = Det3DDataSample()
    sample.pred_depth_map = torch.tensor(pred, dtype=torch.float32)
    sample.gt_depth_map = torch.tensor(gt, dtype=torch.float32)
    sample.gt_fg_mask = torch.tensor(fg, dtype=torch.bool)
    return sample.to_dict()


def _known_samples():
    # sample 1: 4 valid pixels, errors 0.1 (fg), 0.5 (fg), 1.0, 2.0; one
    # pixel without LiDAR (error ignored however large)
    s1 = _sample([[10.1, 20.5, 99.0], [5.0, 30.0, 7.0]],
                 [[10.0, 20.0, 0.0], [6.0, 32.0, 0.0]],
                 [[True, True, True], [False, False, False]])
    # sample 2: errors 0.3 (fg), 0.9 (fg); 70 m is outside (2, 59.6)
    s2 = _sample([[3.3, 40.0], [8.1, 12.0]], [[3.0, 70.0], [9.0, 0.0]],
                 [[True, True], [True, False]])
    return [s1, s2]


def test_known_inputs():
    metric = METRICS.build(dict(type='DfMDepthMetric'))
    metric.dataset_meta = {}
    metric.process({}, _known_samples()[:1])
    metric.process({}, _known_samples()[1:])
    out = metric.evaluate(size=2)
    # all: errors 0.1, 0.5, 1.0, 2.0, 0.3, 0.9 -> sorted 0.1 0.3 0.5 0.9 1 2
    assert out['depth/all_num_pixels'] == 6
    assert out['depth/all_median_err'] == pytest.approx(0.7, abs=1e-5)
    assert out['depth/all_err>0.2m'] == pytest.approx(500 / 6, abs=1e-4)
    assert out['depth/all_err>0.4m'] == pytest.approx(400 / 6, abs=1e-4)
    assert out['depth/all_err>0.8m'] == pytest.approx(300 / 6, abs=1e-4)
    assert out['depth/all_err>1.6m'] == pytest.approx(100 / 6, abs=1e-4)
    # fg: 0.1, 0.5, 0.3, 0.9 -> median (0.3 + 0.5) / 2
    assert out['depth/fg_num_pixels'] == 4
    assert out['depth/fg_median_err'] == pytest.approx(0.4, abs=1e-5)
    assert out['depth/fg_err>0.2m'] == pytest.approx(75.0, abs=1e-4)
    assert out['depth/fg_err>0.4m'] == pytest.approx(50.0, abs=1e-4)
    assert out['depth/fg_err>0.8m'] == pytest.approx(25.0, abs=1e-4)
    assert out['depth/fg_err>1.6m'] == pytest.approx(0.0, abs=1e-4)


def test_odd_count_median_and_no_range_filter():
    metric = DfMDepthMetric(depth_range=None)
    metric.process({}, _known_samples())
    out = metric.compute_metrics(metric.results)
    # the 70 m pixel (error 30) now enters: 7 errors, median 0.9
    assert out['all_num_pixels'] == 7
    assert out['all_median_err'] == pytest.approx(0.9, abs=1e-5)
    assert out['fg_num_pixels'] == 5
    assert out['fg_median_err'] == pytest.approx(0.5, abs=1e-5)


def test_dataset_median_is_not_a_mean_of_sample_medians():
    metric = DfMDepthMetric()
    metric.process({}, [
        _sample([[11.0]], [[10.0]], [[False]]),
        _sample([[10.0, 10.0, 10.0]], [[10.0, 10.0, 10.0]],
                [[False, False, False]])
    ])
    out = metric.compute_metrics(metric.results)
    assert out['all_median_err'] == 0.0  # pooled: 0, 0, 0, 1
    assert math.isnan(out['fg_median_err']) and out['fg_num_pixels'] == 0


def test_deterministic_subsampling():
    rng = np.random.default_rng(0)
    gt = rng.uniform(3, 50, size=(20, 30)).astype(np.float32)
    pred = gt + rng.normal(0, 1, size=gt.shape).astype(np.float32)
    fg = np.zeros_like(gt, dtype=bool)
    fg[5:10, 5:20] = True
    runs = []
    for _ in range(2):
        metric = DfMDepthMetric(max_pixels_per_sample=100)
        metric.process({}, [_sample(pred, gt, fg)])
        runs.append(metric.compute_metrics(metric.results))
    assert runs[0] == runs[1]
    assert runs[0]['all_num_pixels'] == 100
    assert runs[0]['fg_num_pixels'] == 75  # fewer than the cap: all kept
    exact = DfMDepthMetric()
    exact.process({}, [_sample(pred, gt, fg)])
    full = exact.compute_metrics(exact.results)
    assert full['all_num_pixels'] == 600
    assert full['fg_median_err'] == runs[0]['fg_median_err']
    assert abs(full['all_median_err'] - runs[0]['all_median_err']) < 0.2


def test_bad_inputs_raise():
    metric = DfMDepthMetric()
    sample = _known_samples()[0]
    missing = dict(sample)
    missing.pop('gt_fg_mask')
    with pytest.raises(ValueError, match='gt_fg_mask'):
        metric.process({}, [missing])
    wrong = dict(sample)
    wrong['pred_depth_map'] = sample['pred_depth_map'][:, :2]
    with pytest.raises(ValueError, match='one size'):
        metric.process({}, [wrong])
    nan = dict(sample)
    nan['pred_depth_map'] = sample['pred_depth_map'].clone()
    nan['pred_depth_map'][0, 0] = float('nan')
    with pytest.raises(ValueError, match='non-finite'):
        metric.process({}, [nan])
    with pytest.raises(ValueError, match='depth_range'):
        DfMDepthMetric(depth_range=(5.0, 1.0))
