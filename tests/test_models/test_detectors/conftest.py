"""Fixtures of the detector tests: the tiny config and real pipeline samples
of a one-sample synthetic KITTI tree (generated and converted in tmp)."""
import copy
from pathlib import Path
from typing import Callable, List

import pytest
from mmengine.config import Config
from mmengine.dataset import pseudo_collate
from mmengine.registry import init_default_scope

import dfm  # noqa: F401  (registers the DfM modules)

REPO = Path(__file__).resolve().parents[3]
TINY_CONFIG = REPO / 'configs' / '_base_' / 'models' / 'dfm_tiny_synthetic.py'
CROP_HEIGHT = 64  # images: 75x248 at scale 0.2, bottom-cropped and padded
SYNTHETIC_SCALE = 0.2


@pytest.fixture(autouse=True)
def mmdet3d_scope():
    """mmdet3d's registry scope, as configs set it."""
    init_default_scope('mmdet3d')


@pytest.fixture(scope='session')
def tiny_cfg() -> Config:
    return Config.fromfile(str(TINY_CONFIG))


def pipeline(flip: bool,
             crop_height: int = CROP_HEIGHT,
             size_divisor: int = 32) -> List[dict]:
    """The DfM loading pipeline with a deterministic flip (or none), a
    bottom crop and padding."""
    return [
        dict(
            type='LoadPointsFromFile',
            coord_type='LIDAR',
            load_dim=4,
            use_dim=4),
        dict(
            type='LoadAnnotations3D',
            with_bbox=True,
            with_label=True,
            with_bbox_3d=True,
            with_label_3d=True),
        dict(type='LoadMultiFrameImages'),
        dict(type='MultiFrameRandomFlip', prob=1.0 if flip else 0.0),
        dict(type='MultiFrameBottomCrop', crop_height=crop_height),
        dict(type='MultiFramePad', size_divisor=size_divisor),
        dict(type='PointsToDepthMap'),
        dict(
            type='PackDfMInputs',
            keys=[
                'img', 'gt_bboxes', 'gt_bboxes_labels', 'gt_bboxes_3d',
                'gt_labels_3d', 'depth_map', 'fg_mask'
            ])
    ]


@pytest.fixture(scope='session')
def dfm_pipeline() -> Callable:
    """:func:`pipeline`, for the tests of this folder."""
    return pipeline


@pytest.fixture(scope='session')
def synthetic_root(make_synthetic_tree) -> Path:
    """A converted one-sample synthetic tree with a moving camera; only the
    3rd preceding frame is kept, so the frame selection is deterministic."""
    return make_synthetic_tree(
        'synthetic',
        num_train=1,
        num_val=0,
        seed=3,
        keep_prev_offset=3,
        image_scale=SYNTHETIC_SCALE,
        static_camera_fraction=0.0,
        late_start_fraction=0.0)


@pytest.fixture(scope='session')
def packed_samples(synthetic_root) -> dict:
    """``{'plain': packed, 'flipped': packed}``: the sample through the
    pipeline without and with the horizontal flip."""
    from mmdet3d.registry import DATASETS

    init_default_scope('mmdet3d')
    out = {}
    for name, flip in (('plain', False), ('flipped', True)):
        dataset = DATASETS.build(
            dict(
                type='MultiFrameKittiDataset',
                data_root=str(synthetic_root),
                ann_file='kitti_infos_train.pkl',
                pipeline=pipeline(flip),
                serialize_data=False))
        out[name] = dataset[0]
    return out


@pytest.fixture
def make_batch() -> Callable:
    """``make_batch(model, [packed, ...], training)``: collated and
    preprocessed as mmengine's loop does it (fresh copies each call)."""

    def build(model, samples, training: bool = False) -> dict:
        data = pseudo_collate([copy.deepcopy(s) for s in samples])
        return model.data_preprocessor(data, training)

    return build
