"""mmdet3d's unchanged ``KittiMetric`` on CPU, end to end, with the CPU
rotated overlaps installed."""
import logging
import sys

import numpy as np
import pytest
import torch
from mmdet3d.evaluation import KittiMetric
from mmdet3d.structures import (Box3DMode, CameraInstance3DBoxes,
                                Det3DDataSample, points_cam2img)
from mmengine import dump
from mmengine.evaluator import Evaluator
from mmengine.logging import MMLogger
from mmengine.structures import InstanceData

from dfm.evaluation import cpu_rotate_iou, install_cpu_rotate_iou

CLASSES = ['Pedestrian', 'Cyclist', 'Car']
# (l, h, w) in metres
DIMS = {
    'Pedestrian': (0.8, 1.75, 0.6),
    'Cyclist': (1.76, 1.74, 0.6),
    'Car': (3.9, 1.56, 1.6)
}
IMG_H, IMG_W = 375, 1242
CAM2IMG = np.array([[721.5377, 0., 609.5593, 44.85728],
                    [0., 721.5377, 172.854, 0.2163791],
                    [0., 0., 1., 0.002745884], [0., 0., 0., 1.]])
# LiDAR (x forward, y left, z up) to the rectified camera, LiDAR 1.73 m above
# the ground (camera y = 1.65 m is the ground plane)
VELO2CAM = np.array([[0., -1., 0., 0.], [0., 0., -1., -0.08],
                     [1., 0., 0., -0.27], [0., 0., 0., 1.]])
NUM_SAMPLES = 36


def project_box(box_cam: np.ndarray) -> np.ndarray:
    """Image box (x1, y1, x2, y2) of a camera box, clipped to the image."""
    boxes = CameraInstance3DBoxes(torch.tensor(box_cam[None]))
    corners = points_cam2img(boxes.corners,
                             torch.tensor(CAM2IMG, dtype=torch.float32))[0]
    lo, hi = corners.min(0).values.numpy(), corners.max(0).values.numpy()
    return np.array(
        [max(lo[0], 0.),
         max(lo[1], 0.),
         min(hi[0], IMG_W),
         min(hi[1], IMG_H)])


def make_split(rng: np.random.Generator) -> list:
    """KITTI-like samples of six objects at depths 7.5-38.5 m in separate
    6 m bands (so they never overlap), with easy, moderate and hard
    occlusion/truncation levels. AP40 samples 40 recall levels, so each class
    needs more than 40 valid boxes per difficulty to reach 100."""
    levels = [(0, 0.), (1, 0.25), (2, 0.4)]  # (occluded, truncated)
    data_list = []
    for sample_idx in range(NUM_SAMPLES):
        instances = []
        for band in np.arange(6) * 6. + 5.:
            name = CLASSES[int(rng.integers(0, 3))]
            occluded, truncated = levels[rng.choice(3, p=[0.4, 0.35, 0.25])]
            depth = float(band + rng.uniform(2.5, 3.5))
            x = float(rng.uniform(-0.3, 0.3) * depth)
            dims = np.array(DIMS[name]) * rng.uniform(0.9, 1.1, 3)
            ry = float(rng.uniform(-np.pi, np.pi))
            box_cam = np.array([x, 1.65, depth, *dims, ry])
            instances.append(
                dict(
                    bbox=project_box(box_cam).tolist(),
                    bbox_label=CLASSES.index(name),
                    bbox_3d=box_cam.tolist(),
                    bbox_label_3d=CLASSES.index(name),
                    truncated=truncated,
                    occluded=occluded,
                    alpha=float(ry - np.arctan2(x, depth)),
                    score=0.,
                    difficulty=0))
        data_list.append(
            dict(
                sample_idx=sample_idx,
                images=dict(
                    CAM2=dict(
                        img_path=f'{sample_idx:06d}.png',
                        height=IMG_H,
                        width=IMG_W,
                        cam2img=CAM2IMG.tolist(),
                        lidar2cam=VELO2CAM.tolist(),
                        lidar2img=(CAM2IMG @ VELO2CAM).tolist()),
                    R0_rect=np.eye(4).tolist()),
                lidar_points=dict(
                    num_pts_feats=4,
                    lidar_path=f'{sample_idx:06d}.bin',
                    Tr_velo_to_cam=VELO2CAM.tolist()),
                instances=instances))
    return data_list


def lidar_predictions(instances: list,
                      rng: np.random.Generator,
                      shift_every: int = 0) -> InstanceData:
    """The ground truth as LiDAR-box predictions; with ``shift_every=n``,
    every n-th box is moved 3 m sideways (a miss plus a false positive)."""
    boxes = np.array([inst['bbox_3d'] for inst in instances])
    if shift_every:
        boxes[::shift_every, 0] += 3.
    cam_boxes = CameraInstance3DBoxes(torch.tensor(boxes, dtype=torch.float32))
    pred = InstanceData()
    pred.bboxes_3d = cam_boxes.convert_to(Box3DMode.LIDAR,
                                          np.linalg.inv(VELO2CAM))
    pred.scores_3d = torch.tensor(
        rng.uniform(0.2, 1., len(boxes)), dtype=torch.float32)
    pred.labels_3d = torch.tensor(
        [inst['bbox_label_3d'] for inst in instances])
    return pred


def dump_split(data_list: list, ann_file: str) -> None:
    """An mmdet3d v2 KITTI info file of ``data_list``."""
    dump(
        dict(
            metainfo=dict(
                categories={
                    name: i
                    for i, name in enumerate(CLASSES)
                },
                dataset='kitti',
                info_version='1.1'),
            data_list=data_list), ann_file)


@pytest.fixture(scope='module')
def kitti_split(tmp_path_factory):
    assert install_cpu_rotate_iou() is True or torch.cuda.is_available()
    data_list = make_split(np.random.default_rng(0))
    ann_file = tmp_path_factory.mktemp('kitti') / 'kitti_infos_val.pkl'
    dump_split(data_list, str(ann_file))
    return str(ann_file), data_list


def evaluate(ann_file: str, predictions: list) -> dict:
    """Run ``KittiMetric`` through mmengine's ``Evaluator``, as the test loop
    does, on ``Det3DDataSample`` outputs."""
    evaluator = Evaluator(KittiMetric(ann_file=ann_file, metric='bbox'))
    evaluator.dataset_meta = dict(classes=CLASSES)
    samples = []
    for sample_idx, pred in enumerate(predictions):
        sample = Det3DDataSample(metainfo=dict(sample_idx=sample_idx))
        sample.pred_instances_3d = pred
        sample.pred_instances = InstanceData()
        samples.append(sample)
    evaluator.process(samples)
    return evaluator.evaluate(len(samples))


def ap(results: dict, name: str, kind: str, difficulty: str) -> float:
    return results[f'Kitti metric/pred_instances_3d/KITTI/{name}_{kind}_'
                   f'AP40_{difficulty}_strict']


def test_split_covers_all_difficulties(kitti_split):
    _, data_list = kitti_split
    instances = [inst for info in data_list for inst in info['instances']]
    heights = np.array(
        [inst['bbox'][3] - inst['bbox'][1] for inst in instances])
    occluded = np.array([inst['occluded'] for inst in instances])
    truncated = np.array([inst['truncated'] for inst in instances])
    labels = np.array([inst['bbox_label'] for inst in instances])
    moderate = (heights > 25) & (occluded <= 1) & (truncated <= 0.3)
    for label in range(len(CLASSES)):
        assert (moderate & (labels == label)).sum() > 40
    assert (moderate & ~((heights > 40) & (occluded == 0))).any()
    assert ((heights > 40) & (occluded == 0) & (truncated == 0)).any()
    assert (occluded == 2).any() and (heights > 25).all()


def test_ground_truth_as_predictions_scores_100(kitti_split):
    ann_file, data_list = kitti_split
    rng = np.random.default_rng(1)
    results = evaluate(
        ann_file,
        [lidar_predictions(info['instances'], rng) for info in data_list])
    for name in CLASSES:
        for kind in ('3D', 'BEV', '2D'):
            for difficulty in ('moderate', 'hard'):
                assert ap(results, name, kind,
                          difficulty) == 100., (name, kind, difficulty)


def test_perturbed_and_empty_predictions_score_lower(kitti_split):
    ann_file, data_list = kitti_split
    rng = np.random.default_rng(2)
    shifted = evaluate(ann_file, [
        lidar_predictions(info['instances'], rng, shift_every=2)
        for info in data_list
    ])
    for name in CLASSES:
        for kind in ('3D', 'BEV'):
            value = ap(shifted, name, kind, 'moderate')
            assert 5. < value < 90., (name, kind, value)
    empty_pred = InstanceData()
    empty_pred.bboxes_3d = CameraInstance3DBoxes(torch.zeros(0, 7)).convert_to(
        Box3DMode.LIDAR, np.linalg.inv(VELO2CAM))
    empty_pred.scores_3d = torch.zeros(0)
    empty_pred.labels_3d = torch.zeros(0, dtype=torch.long)
    empty = evaluate(ann_file, [empty_pred] * len(data_list))
    for name in CLASSES:
        assert ap(empty, name, '3D', 'moderate') == 0.
        assert ap(empty, name, 'BEV', 'easy') == 0.


@pytest.mark.skipif(
    torch.cuda.is_available(),
    reason='the CPU overlaps are not installed '
    'where mmdet3d\'s CUDA kernel may run')
def test_cpu_overlap_info_line_once_at_first_evaluation(
        kitti_split, monkeypatch, tmp_path):
    """Every tool (even ``create_data.py --help``) printed the INFO line
    about the CPU overlaps at ``import dfm``; it must appear only when the
    KITTI evaluation first uses them, and only once per process."""
    monkeypatch.setattr(cpu_rotate_iou, '_first_use_logged', False)
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logger = MMLogger.get_current_instance()
    logger.addHandler(handler)
    data_list = kitti_split[1][:2]
    ann_file = str(tmp_path / 'kitti_infos_val.pkl')
    dump_split(data_list, ann_file)
    try:
        # what ``import dfm`` runs: a fresh install (mmdet3d's module not
        # yet replaced) logs nothing
        monkeypatch.delitem(sys.modules, cpu_rotate_iou.ROTATE_IOU_MODULE)
        assert install_cpu_rotate_iou() is True
        assert not records
        for seed in (3, 4):
            rng = np.random.default_rng(seed)
            evaluate(ann_file, [
                lidar_predictions(info['instances'], rng) for info in data_list
            ])
    finally:
        logger.removeHandler(handler)
    lines = [
        r.getMessage() for r in records
        if 'rotate_iou_cpu_eval' in r.getMessage()
    ]
    assert lines == [
        'mmdet3d KITTI evaluation: rotated BEV overlaps use '
        'dfm.evaluation.rotate_iou_cpu_eval (numba CUDA kernel unusable '
        'here)'
    ]
