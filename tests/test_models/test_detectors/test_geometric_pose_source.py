"""DfMDetector's ``pose_source``: the choices checked at build time, the
geometric source's pass 1 being the static fallback, its un-padded image
region, and its prediction stored on the samples (random weights: a failed
estimate is the identity with a warning, no NaN)."""
import copy

import numpy as np
import pytest
import torch
from mmdet3d.registry import MODELS

from dfm.models.detectors.geometric_pose_source import (image_region,
                                                        static_fallback)

POSE_HEAD = dict(
    type='PoseFreeHead',
    in_channels=32,
    squeeze_channels=16,
    mid_channels=16,
    mode='pose_free',
    loss_pose=None)


def build(cfg, **model):
    cfg = copy.deepcopy(cfg)
    cfg.model.update(model)
    torch.manual_seed(0)
    detector = MODELS.build(cfg.model)
    detector.init_weights()
    return detector.eval()


def test_default_pose_source_is_the_models_own(tiny_cfg):
    assert build(tiny_cfg).pose_source == 'given'
    with_head = build(tiny_cfg, pose_head=POSE_HEAD)
    assert with_head.pose_source == with_head.train_pose_source == 'learned'


@pytest.mark.parametrize('model, match', [
    (dict(pose_source='lidar'), 'pose_source must be one of'),
    (dict(pose_source='learned'), "'learned' needs a pose_head"),
    (dict(pose_source='geometric',
          fusion=dict(mode='mono_only')), "'mono_only' uses no ego-motion"),
    (dict(geometric_pose=dict(refine_given=True)),
     "geometric_pose is read only with pose_source='geometric'"),
    (dict(pose_source='geometric', geometric_pose=dict(features='orb')),
     'geometric_pose.features must be one of'),
    (dict(pose_source='geometric', geometric_pose=dict(max_depth_rel_std=0)),
     'geometric_pose.max_depth_rel_std must be > 0'),
])
def test_bad_pose_source_is_a_one_line_error(tiny_cfg, model, match):
    if 'fusion' in model:
        model['fusion'] = dict(tiny_cfg.model.fusion, **model['fusion'])
    with pytest.raises(ValueError, match=match) as err:
        build(tiny_cfg, **model)
    assert '\n' not in str(err.value)


def test_pass_one_is_the_static_fallback(tiny_cfg, packed_samples, make_batch):
    """The depth of pass 1 is the model's depth on the sample whose
    preceding image is the current one, with the identity motion."""
    model = build(tiny_cfg)
    batch = make_batch(model, [packed_samples['plain']])
    static = make_batch(model, [packed_samples['plain']])
    imgs = static['inputs']['imgs']
    static['inputs']['imgs'] = imgs[:, :1].expand_as(imgs).clone()
    meta = static['data_samples'][0].metainfo
    static['data_samples'][0].set_metainfo(
        dict(
            cur2prev=np.tile(np.eye(4), (len(meta['cur2prev']), 1, 1)),
            cam2img=[meta['cam2img'][0]] * len(meta['cam2img'])))
    with torch.no_grad():
        frames, _, geometry = model._frames_and_pose(batch['inputs'],
                                                     batch['data_samples'],
                                                     'given')
        img_hw = tuple(imgs.shape[-2:])
        depth, spread = model._depth_and_spread(
            *static_fallback(frames, model.match_key, geometry), img_hw)
        feats = model.extract_feat(static['inputs'], static['data_samples'])
        expected = model.depth_head.predict_depth_map(feats.depth_logits,
                                                      img_hw)
    torch.testing.assert_close(depth, expected, rtol=1e-4, atol=1e-4)
    assert spread.shape == depth.shape and (spread >= 0).all()


def test_image_region_is_the_unpadded_image():
    # a 188-row image bottom-cropped to 160 rows, padded to 160 x 640
    meta = dict(
        ori_shape=(188, 621),
        img_aug_mat=[np.array([[1., 0, 0], [0, 1, -28], [0, 0, 1]])])
    assert image_region(meta, (160, 640)) == (0, 0, 160, 621)
    assert image_region({}, (160, 640)) == (0, 0, 160, 640)


def test_geometric_prediction_is_stored_and_finite(tiny_cfg, packed_samples,
                                                   make_batch,
                                                   warnings_logged):
    """No pose in the metainfo; an untrained depth (unsure everywhere, so
    no pixel is trusted) gives the epipolar estimate no depth-backed match:
    the identity with the estimator's warning."""
    model = build(tiny_cfg, pose_source='geometric')
    sample = copy.deepcopy(packed_samples['plain'])
    del sample['data_samples'].cur2prev
    batch = make_batch(model, [sample])
    with torch.no_grad():
        out = model(**batch, mode='predict')[0]
    pose = out.pred_cur2prev.cpu().numpy()
    assert pose.shape == (1, 4, 4) and np.isfinite(pose).all()
    assert out.pred_pose_source in (['epipolar'], ['fallback'])
    if out.pred_pose_source == ['fallback']:
        np.testing.assert_array_equal(pose[0], np.eye(4))
        assert any('epipolar estimate failed' in m for m in warnings_logged())
    assert torch.isfinite(out.pred_depth_map).all()
