"""DfMInferencer on the tiny config: registry names, outputs written and
readable, the same prediction as the training-style pipeline, batch
invariance, the test-pipeline geometry, pose handling (required, static
camera, mono-only) and the errors of bad inputs and checkpoints."""
import copy
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from mmdet3d.registry import INFERENCERS, TRANSFORMS, VISUALIZERS
from mmengine.config import Config
from mmengine.dataset import Compose, pseudo_collate

from dfm.apis import DfMInferencer, DfMInferencerLoader, pipeline_geometry
from dfm.datasets.converters.kitti_io import read_label
from dfm.geometry import check_rigid
from dfm.visualization import DfMLocalVisualizer

REPO = Path(__file__).resolve().parents[2]
CLASSES = ['Pedestrian', 'Cyclist', 'Car']
CROP_ROWS = 64
FRAME_HW = (75, 248)


@pytest.fixture(scope='module')
def inferencer(tiny_cfg, tiny_checkpoint) -> DfMInferencer:
    return DfMInferencer(tiny_cfg, str(tiny_checkpoint), device='cpu')


def cropped_cfg(cfg: Config) -> Config:
    """The tiny config with a KITTI-style test pipeline (bottom crop)."""
    cfg = copy.deepcopy(cfg)
    cfg.test_dataloader = dict(
        dataset=dict(
            type='MultiFrameKittiDataset',
            pipeline=[
                dict(type='LoadPointsFromFile', coord_type='LIDAR'),
                dict(type='LoadMultiFrameImages'),
                dict(type='MultiFrameBottomCrop', crop_height=CROP_ROWS),
                dict(type='MultiFramePad', size_divisor=32),
                dict(type='PointsToDepthMap'),
                dict(type='PackDfMInputs', keys=['img', 'depth_map'])
            ]))
    return cfg


def test_registered():
    # mmdet3d 1.4's INFERENCERS.get/build first import its registry
    # location 'mmdet3d.api.inferencers', which does not exist (a typo of
    # mmdet3d.apis); the registered names are checked in the module dict
    assert INFERENCERS.module_dict['DfMInferencer'] is DfMInferencer
    assert INFERENCERS.module_dict['det3d-dfm'] is DfMInferencer
    assert TRANSFORMS.get('DfMInferencerLoader') is DfMInferencerLoader
    assert VISUALIZERS.get('DfMLocalVisualizer') is DfMLocalVisualizer


def bilinear_mean(values: np.ndarray, img_aug_mat: np.ndarray, ori_hw: tuple,
                  stride: int, valid_hw: tuple) -> float:
    """Mean over the original pixels inside the augmented image content
    of a stride-``stride`` map read bilinearly (edge values replicated) at
    ``img_aug_mat @ p / stride`` (axis-aligned augmentations)."""
    aug = np.asarray(img_aug_mat, dtype=np.float64)
    assert aug[0, 1] == aug[1, 0] == 0
    v, u = np.mgrid[:ori_hw[0], :ori_hw[1]].astype(np.float64)
    aug_u, aug_v = aug[0, 0] * u + aug[0, 2], aug[1, 1] * v + aug[1, 2]
    inside = ((aug_u >= -0.5) & (aug_u <= valid_hw[1] - 0.5) & (aug_v >= -0.5)
              & (aug_v <= valid_hw[0] - 0.5))
    x, y = aug_u[inside] / stride, aug_v[inside] / stride
    height, width = values.shape
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0

    def at(row, col):
        return values[np.clip(row, 0, height - 1), np.clip(col, 0, width - 1)]

    read = ((1 - fy) * ((1 - fx) * at(y0, x0) + fx * at(y0, x0 + 1)) + fy *
            ((1 - fx) * at(y0 + 1, x0) + fx * at(y0 + 1, x0 + 1)))
    return float(read.mean())


def test_outputs_written_and_readable(inferencer, frame_files, tmp_path,
                                      forward_motion, small_p2):
    """The written predictions, labels and pictures, and the mean fusion
    weight: the mean over the original image of the model's stride-4
    weight map (``return_datasamples``) read bilinearly, computed here.

    Catches (verified) the weight map resampled with stride 1 instead of
    the feature stride (the mean of its top-left quarter only)."""
    inputs = dict(
        img=str(frame_files['cur']),
        prev_imgs=[str(frame_files['prev'])],
        cam2img=small_p2[:3],
        cur2prev=forward_motion,
        gt_bboxes_3d=[[1.0, 1.6, 12.0, 4.0, 1.5, 1.6, 0.0]])
    # the initialized fusion weight is 0.5 everywhere: random phi weights
    # (restored afterwards) make it vary over the image
    phi = inferencer.model.fusion.phi
    saved = copy.deepcopy(phi.state_dict())
    try:
        torch.nn.init.normal_(
            phi.weight, std=0.2, generator=torch.Generator().manual_seed(0))
        result = inferencer(
            inputs, out_dir=str(tmp_path), pred_score_thr=0.0, return_vis=True)
        sample = inferencer(inputs, return_datasamples=True)['predictions'][0]
    finally:
        phi.load_state_dict(saved)
    pred = result['predictions'][0]
    assert pred['name'] == 'cur' and len(pred['scores_3d']) > 0
    np.testing.assert_allclose(pred['cur2prev'][0], forward_motion)
    np.testing.assert_allclose(pred['cam2img'], small_p2)
    weight = sample.pred_fusion_weight.numpy()
    assert weight.std() > 1e-3  # not constant: the resampling matters
    expected = bilinear_mean(weight, sample.metainfo['img_aug_mat'][0],
                             FRAME_HW, 4, tuple(sample.pred_depth_map.shape))
    # float32 map, averaged over 18,600 pixels in float32 and float64
    assert pred['mean_fusion_weight'] == pytest.approx(expected, rel=1e-5)
    assert set(pred['label_names']) <= set(CLASSES)
    saved = json.loads((tmp_path / 'preds' / 'cur.json').read_text())
    assert saved['scores_3d'] == pytest.approx(pred['scores_3d'])
    label = read_label(tmp_path / 'kitti' / 'cur.txt')
    written = [b is not None for b in pred['bboxes_2d']]
    assert len(label['name']) == sum(written)
    np.testing.assert_allclose(
        label['score'],
        np.round(np.array(pred['scores_3d'])[written], 4),
        atol=1e-4)
    shapes = {
        kind: cv2.imread(str(tmp_path / 'vis' / f'cur_{kind}.png')).shape
        for kind in ('boxes', 'bev', 'depth', 'fusion')
    }
    height, width = FRAME_HW
    assert shapes['boxes'] == shapes['depth'] == (height, width, 3)
    assert shapes['fusion'] == (2 * height, width, 3)
    assert shapes['bev'] == (596, 608, 3)
    assert {
        k: v.shape
        for k, v in result['visualization'][0].items()
    } == shapes


def test_same_prediction_as_the_training_pipeline(tiny_cfg, tiny_checkpoint,
                                                  frame_files, forward_motion,
                                                  small_p2):
    cfg = cropped_cfg(tiny_cfg)
    assert [t['type'] for t in pipeline_geometry(cfg)
            ] == ['MultiFrameBottomCrop', 'MultiFramePad']
    inferencer = DfMInferencer(cfg, str(tiny_checkpoint), device='cpu')
    result = inferencer(
        dict(
            img=str(frame_files['cur']),
            prev_imgs=[str(frame_files['prev'])],
            cam2img=small_p2,
            cur2prev=forward_motion),
        return_datasamples=True)
    got = result['predictions'][0]
    assert tuple(got.pred_depth_map.shape) == (CROP_ROWS, 256)
    pipeline = Compose([
        dict(type='LoadMultiFrameImages'),
        dict(type='MultiFrameBottomCrop', crop_height=CROP_ROWS),
        dict(type='MultiFramePad', size_divisor=32),
        dict(type='PackDfMInputs', keys=['img'])
    ])
    packed = pipeline(
        dict(
            img_path=str(frame_files['cur']),
            prev_img_paths=[str(frame_files['prev'])],
            frame_offsets=[1],
            cam2img=[small_p2, small_p2],
            cur2prev=forward_motion[None],
            pose_valid=np.ones(1, bool),
            static_camera=False))
    with torch.no_grad():
        expected = inferencer.model.test_step(pseudo_collate([packed]))[0]
    np.testing.assert_allclose(got.metainfo['cam2img'],
                               expected.metainfo['cam2img'])
    torch.testing.assert_close(got.pred_depth_map, expected.pred_depth_map)
    torch.testing.assert_close(got.pred_fusion_weight,
                               expected.pred_fusion_weight)
    torch.testing.assert_close(got.pred_instances_3d.bboxes_3d.tensor,
                               expected.pred_instances_3d.bboxes_3d.tensor)


@pytest.mark.numerics
def test_batch_of_two_equals_two_single_runs(inferencer, forward_motion,
                                             small_p2, make_frame):
    inputs = [
        dict(
            img=make_frame(seed, 2),
            prev_imgs=[make_frame(seed)],
            cam2img=small_p2,
            cur2prev=forward_motion) for seed in (3, 4)
    ]
    batched = inferencer(
        inputs, batch_size=2, return_datasamples=True)['predictions']
    # each input beside a copy of itself: the same batch shape and slot, so
    # the same kernels and summation order (batch-of-1 kernels differ by
    # float32 rounding, ~2e-5 m of depth on AVX2 CPUs): exact equality
    single = [
        inferencer([item, item], batch_size=2,
                   return_datasamples=True)['predictions'][slot]
        for slot, item in enumerate(inputs)
    ]
    for got, expected in zip(batched, single):
        assert torch.equal(got.pred_depth_map, expected.pred_depth_map)
        assert torch.equal(got.pred_instances_3d.scores_3d,
                           expected.pred_instances_3d.scores_3d)


def test_static_camera_fallback(inferencer, small_p2, make_frame):
    result = inferencer(dict(img=make_frame(5), cam2img=small_p2))
    pred = result['predictions'][0]
    assert pred['static_camera'] is True
    np.testing.assert_allclose(pred['cur2prev'], np.eye(4)[None])
    assert pred['name'].isdigit()


def test_pose_required_unless_the_model_does_not_read_it(
        inferencer, tiny_cfg, small_p2, make_frame):
    frames = dict(
        img=make_frame(6, 1), prev_imgs=[make_frame(6)], cam2img=small_p2)
    assert inferencer.pose_required
    with pytest.raises(ValueError, match='cur2prev .* is required'):
        inferencer(frames)
    bad = np.eye(4)
    bad[:3, 3] = np.nan
    with pytest.raises(ValueError, match='cur2prev.*non-finite'):
        inferencer(dict(frames, cur2prev=bad))
    with pytest.raises(ValueError, match='2 4x4 rigid'):
        inferencer(
            dict(
                frames,
                prev_imgs=[make_frame(6), make_frame(6)],
                cur2prev=np.eye(4)))
    mono_cfg = copy.deepcopy(tiny_cfg)
    mono_cfg.model.fusion.mode = 'mono_only'
    mono = DfMInferencer(mono_cfg, None, device='cpu')
    assert not mono.pose_required
    pred = mono(frames)['predictions'][0]
    # the mono-only model's stereo weight is 0 everywhere
    assert pred['pose_valid'] == [False] and pred['mean_fusion_weight'] == 0
    assert pred['pred_cur2prev'] is None


def test_pose_free_model_needs_no_pose(tiny_cfg, small_p2, make_frame):
    cfg = copy.deepcopy(tiny_cfg)
    cfg.model.pose_head = dict(
        type='PoseFreeHead',
        in_channels=32,
        squeeze_channels=16,
        mid_channels=16,
        mode='pose_free',
        loss_pose=None)
    free = DfMInferencer(cfg, None, device='cpu')
    assert not free.pose_required
    pred = free(
        dict(
            img=make_frame(6, 1), prev_imgs=[make_frame(6)],
            cam2img=small_p2))['predictions'][0]
    # the placeholder is marked unknown; the model's own pose is reported
    assert pred['pose_valid'] == [False]
    assert pred['cur2prev'] == np.eye(4)[None].tolist()
    predicted = np.asarray(pred['pred_cur2prev'])
    assert predicted.shape == (1, 4, 4)
    check_rigid(predicted, 'pred_cur2prev')
    refine_cfg = copy.deepcopy(cfg)
    refine_cfg.model.pose_head.mode = 'refine'
    assert DfMInferencer(refine_cfg, None, device='cpu').pose_required


def test_bad_frames_and_calibration(inferencer, frame_files, forward_motion,
                                    small_p2):
    item = dict(
        img=str(frame_files['cur']),
        prev_imgs=[str(frame_files['other_size'])],
        cam2img=small_p2,
        cur2prev=forward_motion)
    with pytest.raises(
            ValueError,
            match=r'other_size.png\) has size '
            r'\(75, 200\).*has \(75, 248\)'):
        inferencer(item)
    zero_focal = small_p2.copy()
    zero_focal[0, 0] = 0
    with pytest.raises(ValueError, match='focal lengths must be positive'):
        inferencer(
            dict(
                item, prev_imgs=[str(frame_files['prev'])],
                cam2img=zero_focal))
    with pytest.raises(ValueError, match='one camera matrix or 2'):
        inferencer(dict(item, cam2img=np.stack([small_p2] * 3)))
    with pytest.raises(FileNotFoundError, match='preceding frame 0 image'):
        inferencer(dict(item, prev_imgs=['missing.png']))
    with pytest.raises(ValueError, match='unknown field'):
        inferencer(dict(item, pose=np.eye(4)))


def test_checkpoint_that_does_not_fit(tiny_cfg, tiny_checkpoint, tmp_path):
    other = copy.deepcopy(tiny_cfg)
    other.model.bev_backbone.channels = 24
    other.model.bbox_head.in_channels = 24
    with pytest.raises(
            ValueError,
            match=r'does not fit .* mismatched shapes, e\.g\. '
            r'bev_backbone\.'):
        DfMInferencer(other, str(tiny_checkpoint), device='cpu')
    state = torch.load(tiny_checkpoint, weights_only=True)['state_dict']
    state['extra.weight'] = torch.zeros(1)
    del state['fusion.phi.bias']
    edited = tmp_path / 'edited.pth'
    torch.save(state, edited)
    with pytest.raises(
            ValueError,
            match=r'1 key\(s\) missing from the '
            r'checkpoint, e\.g\. fusion\.phi\.bias; 1 key'
            r'\(s\) unexpected in the checkpoint, e\.g\. '
            r'extra\.weight'):
        DfMInferencer(tiny_cfg, str(edited), device='cpu')
    garbage = tmp_path / 'garbage.pth'
    garbage.write_bytes(b'not a checkpoint')
    with pytest.raises(ValueError, match='could not be read'):
        DfMInferencer(tiny_cfg, str(garbage), device='cpu')
    with pytest.raises(FileNotFoundError, match='checkpoint not found'):
        DfMInferencer(tiny_cfg, str(tmp_path / 'none.pth'), device='cpu')


def test_class_names_must_match_the_head(tiny_cfg):
    cfg = copy.deepcopy(tiny_cfg)
    cfg.class_names = ['Car']
    with pytest.raises(ValueError, match='predicts 3 classes'):
        DfMInferencer(cfg, None, device='cpu')


def test_pipeline_geometry_of_the_configs(tiny_cfg):
    paper = Config.fromfile(
        str(REPO / 'configs' / 'dfm' / 'dfm_r34_8xb1-60e_kitti-3class.py'))
    assert pipeline_geometry(paper) == [
        dict(type='MultiFrameBottomCrop', crop_height=320),
        dict(type='MultiFramePad', size_divisor=32)
    ]
    assert pipeline_geometry(tiny_cfg) == [
        dict(type='MultiFramePad', size_divisor=32)
    ]
    random = cropped_cfg(tiny_cfg)
    random.test_dataloader.dataset.pipeline.insert(
        2, dict(type='MultiFrameRandomResize', scale_range=(0.9, 1.1)))
    with pytest.raises(ValueError, match='is random'):
        pipeline_geometry(random)
    unknown = cropped_cfg(tiny_cfg)
    unknown.test_dataloader.dataset.pipeline.insert(
        2, dict(type='MultiFramePhotoMetricDistortion'))
    with pytest.raises(ValueError, match='PhotoMetricDistortion cannot run'):
        pipeline_geometry(unknown)
