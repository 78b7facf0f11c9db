"""DfMFusionWeightMetric: hand-built maps and annotations (flip, resize, crop,
padding, static and moving cameras and objects), the real synthetic pipeline,
empty sets and bad input."""
import json
import math

import mmengine
import numpy as np
import pytest
import torch
from mmdet3d.registry import METRICS
from mmdet3d.structures import Det3DDataSample

from dfm.evaluation import DfMFusionWeightMetric


def _translation(t):
    mat = np.eye(4)
    mat[:3, 3] = t
    return mat[None]


def _sample(idx,
            weight,
            aug=np.eye(3),
            ori_shape=(24, 32),
            img_shape=None,
            static=False,
            baseline=1.0):
    """A dict-converted data sample; ``img_shape`` defaults to the map
    size times the stride."""
    weight = np.asarray(weight, dtype=np.float32)
    meta = dict(
        sample_idx=idx,
        img_aug_mat=[np.asarray(aug, np.float64)] * 2,
        ori_shape=ori_shape,
        img_shape=img_shape or (4 * weight.shape[0], 4 * weight.shape[1]),
        static_camera=static,
        cur2prev=_translation((0., 0., baseline)),
        pose_valid=np.array([True]))
    sample = Det3DDataSample(metainfo=meta)
    sample.pred_fusion_weight = torch.from_numpy(weight)
    return sample.to_dict()


# Instances of the info file per sample: (bbox in original pixels, label,
# moving flag), in label-file order.
INSTANCES = {
    # A: no augmentation, 24x32 -> 6x8 cells at u = 4j, v = 4i
    0: [
        ([4., 4., 12., 8.], 2, False),  # cells i 1..2, j 1..3
        ([0., 0., 31., 23.], -1, False),  # DontCare: ignored
        ([18., 10., 26., 17.], 0, True),  # cells i 3..4, j 5..6
        ([13.5, 13.5, 14.5, 15.], 1, True),  # contains no cell centre
    ],
    # B: flipped (u' = 31 - u), padded to 32x40
    1: [([20., 2., 27., 9.], 2, False)],  # u' 4..11: cells i 1..2, j 1..2
    # C: 48x64 resized by 0.5 (u' = 0.5 u - 0.25), top 4 rows cropped
    2: [([16.5, 16.5, 33.5, 32.5], 2, True)],  # u' 8..16.5, v' 4..12
    # D: static camera (metainfo flag)
    3: [([4., 4., 12., 8.], 2, True)],
    # E: camera moved 1 cm only
    4: [([4., 4., 12., 8.], 2, True)],
}

#: the info entries' own sample_idx (frame numbers) differ from their
#: position, which is what a data sample's sample_idx is (the dataset index)
FRAME_OFFSET = 100


def _files(tmp_path, instances=INSTANCES):
    ann_file = tmp_path / 'infos.pkl'
    mmengine.dump(
        dict(
            metainfo=dict(categories=dict(Pedestrian=0, Cyclist=1, Car=2)),
            data_list=[
                dict(
                    sample_idx=FRAME_OFFSET + idx,
                    instances=[
                        dict(bbox=box, bbox_label=label, bbox_label_3d=label)
                        for box, label, _ in inst
                    ]) for idx, inst in instances.items()
            ]), str(ann_file))
    flags_file = tmp_path / 'synthetic_kitti.json'
    flags_file.write_text(
        json.dumps(
            dict(samples=[
                dict(
                    sample_idx=FRAME_OFFSET + idx,
                    label_moving=[m for _, _, m in inst])
                for idx, inst in instances.items()
            ])))
    return str(ann_file), str(flags_file)


def _samples():
    a = np.full((6, 8), 0.2)
    a[1:3, 1:4] = 0.9
    a[3:5, 5:7] = [[0.1, 0.3], [0.5, 0.7]]  # box mean 0.4
    b = np.full((8, 10), 1.0)  # padding (not counted)
    b[:6, :8] = 0.5
    b[1:3, 1:3] = 0.0
    flip = np.array([[-1., 0., 31.], [0., 1., 0.], [0., 0., 1.]])
    c = np.full((5, 8), 0.3)
    c[1:4, 2:5] = 0.8
    resize_crop = np.array([[0.5, 0., -0.25], [0., 0.5, -4.25], [0., 0., 1.]])
    return [
        _sample(0, a),
        _sample(1, b, aug=flip, img_shape=(32, 40)),
        _sample(2, c, aug=resize_crop, ori_shape=(48, 64), img_shape=(20, 32)),
        _sample(3, np.full((6, 8), 0.05), static=True),
        _sample(4, np.full((6, 8), 0.15), baseline=0.01),
    ]


def test_known_regions(tmp_path):
    ann_file, flags_file = _files(tmp_path)
    metric = METRICS.build(
        dict(
            type='DfMFusionWeightMetric',
            ann_file=ann_file,
            moving_flags_file=flags_file))
    metric.dataset_meta = {}
    samples = _samples()
    metric.process({}, samples[:2])
    metric.process({}, samples[2:])
    out = metric.evaluate(size=5)
    # cell sums: A 38 * 0.2 + 6 * 0.9 + 1.6 = 14.6 (48 cells), B 44 * 0.5
    # (48 of its 80 cells are image), C 31 * 0.3 + 9 * 0.8 = 16.5 (40),
    # D 48 * 0.05, E 48 * 0.15 (static: 1 cm < min_baseline)
    expected = {
        'all_mean': 62.7 / 232,
        'all_num_pixels': 232,
        'all_num_samples': 5,
        'moving_cam_mean': 53.1 / 136,
        'moving_cam_num_pixels': 136,
        'moving_cam_num_samples': 3,
        'static_cam_mean': 0.1,
        'static_cam_num_pixels': 96,
        'static_cam_num_samples': 2,
        # objects of A (0.9 static, 0.4 moving), B (0.0), C (0.8 moving)
        'objects_mean': 2.1 / 4,
        'objects_num': 4,
        'moving_obj_mean': 0.6,
        'moving_obj_num': 2,
        'static_obj_mean': 0.45,
        'static_obj_num': 2,
    }
    assert set(out) == {f'fusion_weight/{k}' for k in expected}
    for key, value in expected.items():
        assert out[f'fusion_weight/{key}'] == pytest.approx(
            value, abs=1e-6), key


def test_without_baseline_rule_and_flags(tmp_path):
    ann_file, _ = _files(tmp_path)
    metric = DfMFusionWeightMetric(ann_file=ann_file, min_baseline=0)
    metric.process({}, _samples())
    out = metric.compute_metrics(metric.results)
    # E (1 cm) is now a moving-camera sample, with its object (0.15)
    assert out['static_cam_num_samples'] == 1
    assert out['static_cam_mean'] == pytest.approx(0.05, abs=1e-6)
    assert out['moving_cam_num_pixels'] == 184
    assert out['moving_cam_mean'] == pytest.approx(60.3 / 184, abs=1e-6)
    assert out['objects_num'] == 5
    assert out['objects_mean'] == pytest.approx(2.25 / 5, abs=1e-6)
    assert not any('_obj_' in k for k in out)


def test_empty_sets_are_nan_with_warning(tmp_path, warnings_logged):
    ann_file, flags_file = _files(tmp_path)
    metric = DfMFusionWeightMetric(
        ann_file=ann_file, moving_flags_file=flags_file)
    metric.process({}, _samples()[3:])  # static-camera samples only
    out = metric.compute_metrics(metric.results)
    assert out['static_cam_mean'] == pytest.approx(0.1, abs=1e-6)
    for key in ('moving_cam_mean', 'objects_mean', 'moving_obj_mean',
                'static_obj_mean'):
        assert math.isnan(out[key]), key
    assert out['moving_cam_num_pixels'] == 0 and out['objects_num'] == 0
    messages = warnings_logged()
    assert any('moving-camera samples' in m and 'nan' in m for m in messages)
    assert any('moving object' in m for m in messages)


@pytest.mark.parametrize('change, match', [
    (lambda s: s.pop('pred_fusion_weight'), "'shared' fusion"),
    (lambda s: s.pop('ori_shape'), 'ori_shape'),
    (lambda s: s.update(pred_fusion_weight=torch.zeros(6, 9)),
     r'must be \(6, 8\)'),
    (lambda s: s.update(pred_fusion_weight=torch.full(
        (6, 8), 1.5)), r'\[0, 1\]'),
    (lambda s: s.update(pred_fusion_weight=torch.full(
        (6, 8), np.nan)), 'finite'),
    (lambda s: s.update(pred_fusion_weight=[[0.5]]), 'tensor or array'),
    (lambda s: s.update(img_aug_mat=[np.eye(4)]), r'\(3, 3\)'),
    (lambda s: s.update(
        img_aug_mat=[np.array([[0., 1., 0.], [1., 0., 0.], [0., 0., 1.]])]),
     'axis-aligned'),
    (lambda s: s.update(sample_idx=7), 'sample_idx 7 is not an entry'),
    (lambda s: s.update(cur2prev=np.eye(4)), r'\(N, 4, 4\)'),
])
def test_bad_input(tmp_path, change, match):
    ann_file, _ = _files(tmp_path)
    sample = _samples()[0]
    change(sample)
    with pytest.raises(ValueError, match=match):
        DfMFusionWeightMetric(ann_file=ann_file).process({}, [sample])


def test_bad_files(tmp_path):
    ann_file, flags_file = _files(tmp_path)
    # a flag per cared instance only (DontCare line missing)
    short = tmp_path / 'short.json'
    short.write_text(
        json.dumps(
            dict(samples=[
                dict(
                    sample_idx=FRAME_OFFSET, label_moving=[False, True, True])
            ])))
    with pytest.raises(
            ValueError,
            match='3 label_moving flags for '
            f'sample_idx {FRAME_OFFSET}, ann_file has 4 instances'):
        DfMFusionWeightMetric(
            ann_file=ann_file,
            moving_flags_file=str(short)).process({},
                                                  _samples()[:1])
    old = tmp_path / 'old.json'
    old.write_text(json.dumps(dict(samples=[dict(sample_idx=0)])))
    with pytest.raises(ValueError, match="'label_moving'"):
        DfMFusionWeightMetric(
            ann_file=ann_file,
            moving_flags_file=str(old)).process({},
                                                _samples()[:1])
    v1 = tmp_path / 'v1.pkl'
    mmengine.dump([dict(image=dict(image_idx=0))], str(v1))
    with pytest.raises(ValueError, match='not a v2 info file'):
        DfMFusionWeightMetric(ann_file=str(v1)).process({}, _samples()[:1])
    (tmp_path / 'bad_box').mkdir()
    bad_box, _ = _files(tmp_path / 'bad_box',
                        {0: [([5., 4., 1., 8.], 2, False)]})
    with pytest.raises(ValueError, match='x1 <= x2'):
        DfMFusionWeightMetric(ann_file=bad_box).process({}, _samples()[:1])
    for kwargs, match in ((dict(stride=0), 'stride'), (dict(stride=4.0),
                                                       'stride'),
                          (dict(min_baseline=-1.0), 'min_baseline')):
        with pytest.raises(ValueError, match=match):
            DfMFusionWeightMetric(ann_file=ann_file, **kwargs)


# ---- the real data pipeline on a small synthetic tree ------------------
AUG_PIPELINE = [
    dict(type='LoadPointsFromFile', coord_type='LIDAR', load_dim=4, use_dim=4),
    dict(type='LoadMultiFrameImages'),
    dict(
        type='LoadAnnotations3D',
        with_bbox=True,
        with_label=True,
        with_bbox_3d=True,
        with_label_3d=True),
    dict(type='MultiFrameRandomFlip', prob=1.0),
    dict(type='MultiFrameRandomResize', scale_range=(1.25, 1.25)),
    dict(type='MultiFrameBottomCrop', crop_height=120),
    dict(type='MultiFramePad', size_divisor=32),
    dict(type='PointsToDepthMap'),
    dict(
        type='PackDfMInputs',
        keys=[
            'img', 'gt_bboxes', 'gt_bboxes_labels', 'gt_bboxes_3d',
            'gt_labels_3d', 'fg_mask'
        ]),
]


@pytest.fixture(scope='module')
def synthetic_tree(make_synthetic_tree):
    """4 val samples at 373x112 (seed 7: one static-camera drive, moving
    and static objects, DontCare lines before cared ones), with infos; 2
    train samples come first, so the val frames are 2..5 at dataset
    indices 0..3."""
    return make_synthetic_tree(
        'fusion_weight',
        num_train=2,
        num_val=4,
        seed=7,
        image_scale=0.3,
        static_camera_fraction=0.5,
        moving_object_fraction=0.5,
        max_object_depth=20)


def _cells_of(boxes, num_rows, num_cols):
    """Test-local: does each ``(x1, y1, x2, y2)`` box (augmented pixels)
    hold a stride-4 cell centre among the first rows / columns?"""
    u = 4 * np.arange(num_cols)
    v = 4 * np.arange(num_rows)
    return np.array([((x1 <= u) & (u <= x2)).any() and ((y1 <= v) &
                                                        (v <= y2)).any()
                     for x1, y1, x2, y2 in boxes],
                    dtype=bool)


def test_synthetic_pipeline(synthetic_tree):
    """Flip + resize + crop + pad through the real transforms; the weight is
    ``0.25 + 0.5 * fg`` with the pipeline's own foreground mask of its
    augmented GT boxes, so every object must read 0.75, and the counts
    must follow the label files and the generator's facts."""
    from mmdet3d.registry import DATASETS
    from mmengine.registry import init_default_scope
    init_default_scope('mmdet3d')
    root = synthetic_tree
    dataset = DATASETS.build(
        dict(
            type='MultiFrameKittiDataset',
            data_root=str(root),
            ann_file='kitti_infos_val.pkl',
            metainfo=dict(classes=['Pedestrian', 'Cyclist', 'Car']),
            pipeline=AUG_PIPELINE))
    facts = {
        s['sample_idx']: s
        for s in json.loads((root /
                             'synthetic_kitti.json').read_text())['samples']
    }
    infos = mmengine.load(str(root / 'kitti_infos_val.pkl'))['data_list']
    metric = DfMFusionWeightMetric(
        ann_file=str(root / 'kitti_infos_val.pkl'),
        moving_flags_file=str(root / 'synthetic_kitti.json'))
    fg_sum = num_cells = 0
    num_static = num_objects = num_moving = dont_care_first = 0
    for i in range(len(dataset)):
        sample = dataset[i]['data_samples']
        fg = sample.gt_fg_mask.numpy()[::4, ::4]
        sample.pred_fusion_weight = torch.from_numpy(
            (0.25 + 0.5 * fg).astype(np.float32))
        metric.process({}, [sample.to_dict()])
        # image content: the resized width and the 120 kept rows
        width = int(sample.ori_shape[1] * 1.25 + 0.5)
        rows, cols = -(-120 // 4), -(-width // 4)
        fg_sum += fg[:rows, :cols].sum()
        num_cells += rows * cols
        frame = infos[i]['sample_idx']
        assert frame == i + 2 and sample.sample_idx == i
        fact = facts[frame]
        assert not sample.static_camera  # every sample has prev frames
        if fact['static_camera']:  # zero motion: the baseline rule
            num_static += 1
            continue
        label_file = root / 'training' / 'label_2' / \
            f'{frame:06d}.txt'
        types = [
            line.split()[0] for line in label_file.read_text().split('\n')
            if line.strip()
        ]
        cared = np.array([t != 'DontCare' for t in types])
        flags = np.array(fact['label_moving'], dtype=bool)[cared]
        has_cell = _cells_of(sample.gt_instances.bboxes.numpy(), rows, cols)
        assert len(has_cell) == cared.sum()
        num_objects += has_cell.sum()
        num_moving += (has_cell & flags).sum()
        dont_care_first += (~cared[:-1] & cared[1:]).any()
    out = metric.compute_metrics(metric.results)
    assert num_static == 1 and dont_care_first > 0
    assert out['all_num_samples'] == 4
    assert out['static_cam_num_samples'] == num_static
    assert out['all_num_pixels'] == num_cells
    assert out['all_mean'] == pytest.approx(
        0.25 + 0.5 * fg_sum / num_cells, abs=1e-9)
    assert out['objects_num'] == num_objects > 0
    assert out['moving_obj_num'] == num_moving > 0
    assert out['static_obj_num'] == num_objects - num_moving > 0
    for key in ('objects_mean', 'moving_obj_mean', 'static_obj_mean'):
        assert out[key] == pytest.approx(0.75, abs=1e-9), key
