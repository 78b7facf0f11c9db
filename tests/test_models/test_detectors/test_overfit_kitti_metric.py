"""Overfit test of the whole DfMDetector, scored by mmdet3d's unchanged
``KittiMetric``: 48 Adam steps on four fixed synthetic samples bring the
losses down and the detections of those samples from a Car AP40 of 0 to a
high one at KITTI's strict 0.7 IoU (3D and BEV, Moderate).

What makes it converge within the budget (the detector itself is the real
``DfMDetector``, the tiny config reduced in :func:`car_only_config`): one
class (Car), no auxiliary 2D head, no random augmentation, depth bins and
BEV grid restricted to [2, 18] m (the objects are within 12 m), 48-row
crops, Adam at 3e-3 then 3e-4 for the last 12 steps, the direction loss at
weight 1.0.

The 3D/BEV IoUs do not depend on the heading sign: the heading is checked
by KITTI's AOS (the 2D AP with each true positive weighted by ``(1 +
cos(heading error)) / 2``), which ``KittiMetric`` computes and logs but
does not return; it is read from the logged report. Catches (verified) a
heading reversed in the BEV -> camera conversion of the predictions (yaw +
pi: 3D/BEV AP unchanged, AOS 0).

KittiMetric's AP40 reads precision at 40 recall levels, at score thresholds
one ground-truth box apart: with n < 40 boxes at most n - 1 levels are
filled (a perfect detector of this tree's 3 Moderate cars scores 5.0). The
evaluation set is therefore the four samples and their predictions repeated
until it holds more than 40 Moderate cars: the precision-recall curve is
the four samples' own, sampled at 40 levels.

Measured: ~45 s on the 2-core machine with three training jobs running
beside it (``--durations``), ~30 s after other KittiMetric tests of the
session (numba's kernels already compiled). Initialisation seeds 0-4 all
reach 3D/BEV AP40 = 100 on this tree (seed 3 of the generator; seed 0 of
the model is used); the untrained model scores 0.
"""
import copy
import logging
import math
import re
from pathlib import Path
from typing import Optional

import numpy as np
import pytest
import torch
from mmdet3d.evaluation import KittiMetric
from mmdet3d.registry import DATASETS, MODELS
from mmengine import dump, load
from mmengine.config import Config
from mmengine.evaluator import Evaluator
from mmengine.logging import MMLogger

CLASSES = ['Car']
NUM_SAMPLES = 4
NUM_ITERS = 48
LR_DROP_ITER = 36
LR = 3e-3
# KITTI's moderate difficulty (mmdet3d's kitti_utils/eval.py): box height
# > 25 px, truncation <= 0.3, occlusion <= 1
MODERATE = dict(min_height=25.0, max_truncation=0.3, max_occlusion=1)
# Moderate cars in the (repeated) evaluation set, see the module docstring
MIN_EVAL_BOXES = 41
# depth range of the bins and of the BEV grid: the objects are within 12 m
DEPTH_MAX = 18.0
CROP_HEIGHT = 48  # bottom rows of the 75x248 images (scale 0.2)
PAD_DIVISOR = 16


def car_only_config(tiny_cfg: Config) -> Config:
    """The tiny DfM reduced for a fast overfit: one class (Car anchors and
    assigner), no auxiliary 2D head, depth bins and a BEV grid of the tiny
    config's 0.8 m cells over [2, 18] m depth and +-16 m width, padding to
    multiples of 16."""
    cfg = copy.deepcopy(tiny_cfg)
    model = cfg.model
    depth_range = (2.0, DEPTH_MAX)
    model.data_preprocessor.pad_size_divisor = PAD_DIVISOR
    model.depth_bins.update(min=depth_range[0], max=depth_range[1])
    pcr = [2.0, -16.0, -3.0, DEPTH_MAX, 16.0, 1.0]
    model.voxel_lifting.update(point_cloud_range=pcr)
    head = model.bbox_head
    car = cfg.class_names.index('Car')
    head.num_classes = 1
    generator = head.anchor_generator
    ground_z = generator.ranges[car][2]
    generator.ranges = [[pcr[0], pcr[1], ground_z, pcr[3], pcr[4], ground_z]]
    generator.sizes = [generator.sizes[car]]
    model.train_cfg.assigner = [model.train_cfg.assigner[car]]
    model.aux_2d_head = None
    model.test_cfg.update(score_thr=0.05)
    # the direction classifier at the weight of the box terms (0.2 in the
    # paper config): at 0.2 the 48 steps left one car in three reversed
    # where oneDNN and ATen run AVX2 kernels (AOS 66.7 for 2D AP 100);
    # measured at 1.0: AOS 91.9 / 2D 91.9 (AVX2), 99.99 / 100 (AVX-512)
    head.loss_dir.loss_weight = 1.0
    return cfg


@pytest.fixture
def one_thread():
    """torch on one intra-op thread (tests/conftest.py's setting, which
    numba's parallel KITTI kernels of earlier KittiMetric runs in the
    session reset; see :func:`kitti_ap40`), restored afterwards."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope='module')
def overfit_root(make_synthetic_tree) -> Path:
    """A converted four-sample synthetic tree with a moving camera and
    objects within 12 m (so that KITTI's 25 px Moderate height holds at
    scale 0.2); only the 3rd preceding frame is kept (deterministic frame
    selection)."""
    return make_synthetic_tree(
        'overfit',
        num_train=NUM_SAMPLES,
        num_val=0,
        seed=3,
        keep_prev_offset=3,
        image_scale=0.2,
        static_camera_fraction=0.0,
        late_start_fraction=0.0,
        max_object_depth=12.0)


def num_moderate_cars(infos: dict) -> int:
    """Car boxes of the info file that KITTI counts at Moderate."""
    car = infos['metainfo']['categories']['Car']
    count = 0
    for info in infos['data_list']:
        for inst in info['instances']:
            height = inst['bbox'][3] - inst['bbox'][1]
            count += (
                inst['bbox_label'] == car and height > MODERATE['min_height']
                and inst['truncated'] <= MODERATE['max_truncation']
                and inst['occluded'] <= MODERATE['max_occlusion'])
    return count


def repeated_ann_file(ann_file: Path, copies: int, out: Path) -> Path:
    """The info file with its ``data_list`` repeated ``copies`` times
    (``sample_idx`` renumbered: KittiMetric indexes the list by it)."""
    infos = load(str(ann_file))
    data_list = []
    for _ in range(copies):
        for info in infos['data_list']:
            info = copy.deepcopy(info)
            info['sample_idx'] = len(data_list)
            data_list.append(info)
    infos['data_list'] = data_list
    dump(infos, str(out))
    return out


def kitti_ap40(model, samples: list, make_batch, ann_file: Path,
               copies: int) -> dict:
    """``{'3D': AP, 'BEV': AP}``: strict Car AP40 at Moderate of the
    model's predictions of ``samples``, repeated ``copies`` times like
    ``ann_file``, by ``KittiMetric`` through mmengine's ``Evaluator``."""
    model.eval()
    with torch.no_grad():
        predictions = model(**make_batch(model, samples), mode='predict')
    model.train()
    repeated = []
    for copy_index in range(copies):
        for pred in predictions:
            pred = pred.clone()
            pred.set_metainfo(
                dict(sample_idx=copy_index * len(predictions) +
                     pred.sample_idx))
            repeated.append(pred)
    evaluator = Evaluator(KittiMetric(ann_file=str(ann_file), metric='bbox'))
    evaluator.dataset_meta = dict(classes=CLASSES)
    evaluator.process(repeated)
    # the KITTI evaluation's numba parallel kernel (OpenMP threading layer)
    # resets the OpenMP thread count torch shares to numba's (the core
    # count): restore torch's, or the training after it runs ~2x slower on
    # a busy 2-core machine
    threads = torch.get_num_threads()
    # KittiMetric returns no AOS; its report, logged through the current
    # MMLogger, has it (computed whenever predictions carry alpha)
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logger = MMLogger.get_current_instance()
    logger.addHandler(handler)
    try:
        results = evaluator.evaluate(len(repeated))
    finally:
        logger.removeHandler(handler)
        torch.set_num_threads(threads)
    aps = {
        kind:
        results['Kitti metric/pred_instances_3d/KITTI/'
                f'Car_{kind}_AP40_moderate_strict']
        for kind in ('3D', 'BEV', '2D')
    }
    aps['AOS'] = aos_ap40_moderate([record.getMessage() for record in records])
    return aps


def aos_ap40_moderate(messages: list) -> Optional[float]:
    """The strict Car AOS AP40 at Moderate in KittiMetric's logged report
    of ``pred_instances_3d`` (``aos  AP40:easy, moderate, hard`` under
    ``Car AP40@0.70, 0.70, 0.70:``); None when the report has none (no
    detection above the score threshold: KITTI computes AOS only when some
    detection has an alpha)."""
    report = [
        m for m in messages if m.startswith('Results of pred_instances_3d:')
    ]
    assert len(report) == 1, messages
    strict = report[0].split('Car AP40@0.70, 0.70, 0.70:')[1]
    block = strict.split('Car AP40@')[0]
    match = re.search(r'aos  AP40:([-\d.]+), ([-\d.]+), ([-\d.]+)', block)
    return None if match is None else float(match.group(2))


@pytest.mark.numerics
def test_overfit_scores_high_kitti_ap(tiny_cfg, overfit_root, make_batch,
                                      dfm_pipeline, tmp_path, one_thread):
    cfg = car_only_config(tiny_cfg)
    dataset = DATASETS.build(
        dict(
            type='MultiFrameKittiDataset',
            data_root=str(overfit_root),
            ann_file='kitti_infos_train.pkl',
            # no random augmentation
            pipeline=dfm_pipeline(False, CROP_HEIGHT, PAD_DIVISOR),
            metainfo=dict(classes=CLASSES),
            box_type_3d='Camera',
            serialize_data=False))
    samples = [dataset[i] for i in range(NUM_SAMPLES)]
    assert [s['data_samples'].sample_idx
            for s in samples] == list(range(NUM_SAMPLES))
    ann_file = overfit_root / 'kitti_infos_train.pkl'
    num_moderate = num_moderate_cars(load(str(ann_file)))
    assert num_moderate >= 3  # the AP below is about several cars
    copies = math.ceil(MIN_EVAL_BOXES / num_moderate)
    eval_file = repeated_ann_file(ann_file, copies,
                                  tmp_path / 'kitti_infos_repeated.pkl')

    torch.manual_seed(0)
    model = MODELS.build(cfg.model)
    model.init_weights()
    model.train()
    before = kitti_ap40(model, samples, make_batch, eval_file, copies)
    assert before['3D'] < 10 and before['BEV'] < 10, before

    batch = make_batch(model, samples, training=True)
    optimizer = torch.optim.Adam(model.parameters(), lr=LR)
    groups = (('loss_depth', ), ('loss_cls', ), ('loss_bbox', 'loss_iou'))
    history = []
    for step in range(NUM_ITERS):
        if step == LR_DROP_ITER:
            for group in optimizer.param_groups:
                group['lr'] = LR * 0.1
        losses = model(**batch, mode='loss')
        terms = {
            name: sum(value) if isinstance(value, list) else value
            for name, value in losses.items()
        }
        loss = sum(terms.values())
        assert torch.isfinite(loss), terms
        history.append(
            [float(loss)] +
            [float(sum(terms[name] for name in group)) for group in groups])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    history = np.array(history)
    first, last = history[:2].mean(0), history[-2:].mean(0)
    # measured (seed 0): total 13.5 -> 2.7, depth 11.5 -> 2.3, cls 1.1 ->
    # 0.13, box 0.8 -> 0.11
    assert last[0] < 0.35 * first[0], history
    assert (last[1:] < 0.5 * first[1:]).all(), history

    after = kitti_ap40(model, samples, make_batch, eval_file, copies)
    # measured: 100 / 100 for initialisation seeds 0-4
    assert after['3D'] >= 70 and after['BEV'] >= 70, after
    # the heading: AOS weighs each true positive of the 2D AP by (1 +
    # cos(heading error)) / 2, so it equals the 2D AP when every heading is
    # right, half of it for random heading signs and ~0 when all are
    # reversed (measured: 2D AP and AOS 100)
    assert after['2D'] >= 70 and after['AOS'] >= 0.9 * after['2D'], after
