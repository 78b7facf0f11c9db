"""The KITTI training recipe of configs/_base_/datasets: its filters and
photometric distortion on the real sample, and their range equal to the
model's in every config."""
from pathlib import Path

import numpy as np
import pytest
from mmdet3d.registry import DATASETS
from mmengine.config import Config

REPO = Path(__file__).resolve().parents[2]
DATASET_CFGS = REPO / 'configs' / '_base_' / 'datasets'
KITTI_CFG = DATASET_CFGS / 'kitti-temporal-3class.py'
RANGE_FILTERS = ('PointsBEVRangeFilter', 'ObjectCornerRangeFilter')


def _types(pipeline) -> list:
    return [t['type'] for t in pipeline]


@pytest.mark.parametrize(
    'path',
    sorted((REPO / 'configs' / 'dfm').glob('*.py')),
    ids=lambda p: p.stem)
def test_filter_range_is_the_models(path):
    """The dataset base repeats the model's range (a base cannot read the
    other): every config's training filters use its model's range."""
    cfg = Config.fromfile(str(path))
    if 'train_dataloader' not in cfg:
        return
    pipeline = cfg.train_dataloader.dataset.pipeline
    filters = [t for t in pipeline if t['type'] in RANGE_FILTERS]
    assert len(filters) == 2
    for t in filters:
        assert t['point_cloud_range'] == \
            cfg.model.voxel_lifting.point_cloud_range
    assert cfg.train_dataloader.dataset.similar_classes == dict(
        Van='Car', Person_sitting='Pedestrian')
    for split in ('val', 'test'):
        assert 'similar_classes' not in cfg[f'{split}_dataloader'].dataset


def test_recipe_order():
    """The release's order: truncation before the annotations are loaded,
    the photometric distortion after the crop and before the zero padding,
    the point filter before the depth map."""
    cfg = Config.fromfile(str(KITTI_CFG))
    types = _types(cfg.train_pipeline)
    assert types.index('ObjectTruncationFilter') < types.index(
        'LoadAnnotations3D')
    photometric = types.index('MultiFramePhotoMetricDistortion')
    assert types.index('MultiFrameBottomCrop') + 1 == photometric
    assert photometric + 1 == types.index('MultiFramePad')
    assert types.index('PointsBEVRangeFilter') + 1 == types.index(
        'PointsToDepthMap')
    assert types.index('ObjectCornerRangeFilter') + 1 == types.index(
        'PackDfMInputs')
    distortion = cfg.train_pipeline[photometric]
    assert distortion['channel_swap_prob'] == 0.5
    assert distortion['share_across_frames'] is False
    synthetic = Config.fromfile(
        str(DATASET_CFGS / 'synthetic-kitti-3class.py'))
    assert _types(synthetic.train_pipeline) == [
        t for t in types if t != 'MultiFramePhotoMetricDistortion'
    ]


def _train_dataset(root: Path, pipeline=None):
    cfg = Config.fromfile(str(KITTI_CFG))
    dataset = cfg.train_dataloader.dataset
    dataset.update(data_root=str(root) + '/', serialize_data=False)
    if pipeline is not None:
        dataset.pipeline = pipeline
    return DATASETS.build(dataset)


def test_recipe_on_the_real_sample(converted_sample):
    """The six cars of sample 000008 pass the filters (truncation <= 0.88,
    all inside the range); the frames are distorted, with
    the padding still 0; the depth map holds only points inside the range.
    """
    np.random.seed(0)
    dataset = _train_dataset(converted_sample)
    samples = [dataset[0] for _ in range(4)]
    plain = _train_dataset(
        converted_sample,
        pipeline=[
            t for t in dataset.pipeline.transforms
            if type(t).__name__ != 'MultiFramePhotoMetricDistortion'
        ])
    for sample in samples:
        img = sample['inputs']['img'].numpy()
        meta = sample['data_samples']
        assert img.shape[:2] == (2, 3) and img.shape[2] == 320
        assert img.dtype == np.float32
        assert len(meta.gt_instances_3d.labels_3d) == 6
        width = int(round(1242 * meta.scale_factor[0]))
        assert img.shape[3] == -(-width // 32) * 32
        assert not img[..., width:].any()
        depth = meta.gt_depth_map.numpy()
        valid = depth > 0
        assert valid.sum() > 10000
        assert depth[valid].min() > 2.0 and depth[valid].max() < 59.6
    # per-frame draws: the two frames are not distorted alike (the current
    # and preceding images differ, so compare each with its undistorted
    # self under the same geometry)
    np.random.seed(1)
    undistorted = plain[0]['inputs']['img'].numpy().astype(np.float64)
    np.random.seed(1)
    distorted = _train_dataset(converted_sample)[0]['inputs']['img'].numpy()
    assert distorted.shape == undistorted.shape
    assert not np.allclose(distorted, undistorted, atol=1.)
