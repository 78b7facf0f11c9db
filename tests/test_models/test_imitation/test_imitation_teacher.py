import copy
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from mmcv.transforms import Compose
from mmdet3d.registry import METRICS, MODELS
from mmdet3d.structures import CameraInstance3DBoxes
from mmengine.config import Config
from mmengine.runner import save_checkpoint

from dfm.geometry.box_frames import cam_boxes_to_bev
from dfm.models.imitation import (DfMDenseVoxelEncoder, DfMSparseVoxelEncoder,
                                  FrozenLiDARTeacher, lidar_points_to_bev)

CONFIGS = Path(__file__).resolve().parents[3] / 'configs'


def test_points_to_bev_frame():
    """BEV x = cam z, y = -cam x, z = -cam y; a flipped sample's lidar2cam
    carries the mirror (cam x -> -x), so its points land mirrored in y."""
    lidar2cam = torch.tensor([[0., -1., 0., 0.1], [0., 0., -1., 0.2],
                              [1., 0., 0., 0.3], [0., 0., 0., 1.]],
                             dtype=torch.float64)
    points = torch.tensor([[10.0, 2.0, -1.0, 0.7]])
    # cam = (-2 + 0.1, 1 + 0.2, 10 + 0.3)
    bev = lidar_points_to_bev(points, lidar2cam)
    torch.testing.assert_close(
        bev, torch.tensor([[10.3, 1.9, -1.2, 0.7]]), rtol=0, atol=1e-6)
    mirror = torch.diag(
        torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=torch.float64))
    flipped = lidar_points_to_bev(points, mirror @ lidar2cam)
    torch.testing.assert_close(
        flipped, torch.tensor([[10.3, -1.9, -1.2, 0.7]]), rtol=0, atol=1e-6)


def test_teacher_trains_on_a_synthetic_batch(trained_teacher):
    _, history = trained_teacher
    assert len(history) >= 5
    assert all(math.isfinite(v) for v in history)
    # a small overfit: the loss falls by a fifth over the steps
    assert history[-1] < 0.8 * history[0], history


def test_teacher_features_on_the_student_grid(trained_teacher, teacher_samples,
                                              make_batch):
    """``volume`` is the encoder output on the tiny student's grid, zero
    away from the points: with the input voxels ``v`` (teacher's own
    voxelization) and one stride-2 k3 p1 layer, an output voxel can be
    active only if some ``v`` has ``2 o - 1 <= v <= 2 o + 1`` per axis."""
    teacher, _ = trained_teacher
    data = make_batch(teacher, teacher_samples)
    feats = teacher.extract_feat(data['inputs'], data['data_samples'])
    assert feats['encoder_volume'].shape == (2, 8, 10, 76, 72)
    # heights averaged in pairs, as the tiny student's reduced volume
    torch.testing.assert_close(
        feats['volume'],
        F.avg_pool3d(feats['encoder_volume'], (2, 1, 1)),
        atol=0,
        rtol=0)
    assert feats['bev'].shape == (2, 16, 76, 72)
    _, _, coors = teacher.voxelize(data['inputs']['points'],
                                   data['data_samples'])
    reachable = np.zeros((2, 10, 76, 72), dtype=bool)
    for b, *zyx in coors.tolist():
        # o in [v // 2, (v + 1) // 2]
        ranges = [slice(v // 2, (v + 1) // 2 + 1) for v in zyx]
        reachable[(b, *ranges)] = True
    active = feats['encoder_volume'].ne(0).any(1).numpy()
    assert active.any() and not (active & ~reachable).any()
    # almost every reachable voxel is active (one may be all-zero after
    # the ReLUs by chance)
    assert active.sum() >= 0.99 * reachable.sum()


def test_flip_mirrors_the_teacher_voxels(trained_teacher, teacher_samples,
                                         flipped_teacher_samples, make_batch):
    """The image flip mirrors lidar2cam, so the teacher's voxels of a
    flipped sample are those of the plain one mirrored in y (the grid is
    symmetric: index j -> ny - 1 - j), with the mean y negated."""
    teacher, _ = trained_teacher
    ny = teacher.middle_encoder.grid_shape[1]
    voxelized = []
    for samples in (teacher_samples, flipped_teacher_samples):
        data = make_batch(teacher, samples)
        voxels, num, coors = teacher.voxelize(data['inputs']['points'],
                                              data['data_samples'])
        means = teacher.voxel_encoder(voxels, num, coors)
        voxelized.append({
            tuple(c): m
            for c, m in zip(coors.tolist(), means.tolist())
        })
    plain, flipped = voxelized
    mirrored = {
        (b, z, ny - 1 - y, x): (mx, -my, mz)
        for (b, z, y, x), (mx, my, mz) in plain.items()
    }
    assert set(mirrored) == set(flipped)
    for key, mean in mirrored.items():
        # float32 means of the same points through two transforms
        assert np.allclose(mean, flipped[key], rtol=0, atol=1e-4), key


def test_teacher_predicts_camera_boxes(trained_teacher, teacher_samples,
                                       make_batch):
    teacher, _ = trained_teacher
    data = make_batch(teacher, teacher_samples[:1])
    with torch.no_grad():
        samples = teacher.predict(data['inputs'], data['data_samples'])
    pred = samples[0].pred_instances_3d
    assert isinstance(pred.bboxes_3d, CameraInstance3DBoxes)
    assert len(pred.scores_3d) == len(pred.labels_3d) == len(pred.bboxes_3d)


def _frozen(cfg, path) -> FrozenLiDARTeacher:
    torch.manual_seed(123)  # other random weights than the trained ones
    return MODELS.build(
        dict(
            type='FrozenLiDARTeacher',
            teacher=copy.deepcopy(cfg.model),
            checkpoint=str(path)))


def test_frozen_teacher_gives_the_trained_features(trained_teacher,
                                                   teacher_cfg,
                                                   teacher_checkpoint,
                                                   teacher_samples,
                                                   make_batch):
    teacher, _ = trained_teacher
    frozen = _frozen(teacher_cfg, teacher_checkpoint)
    frozen.train()
    assert not any(m.training for m in frozen.modules())
    assert not any(p.requires_grad for p in frozen.parameters())
    data = make_batch(teacher, teacher_samples)
    with torch.no_grad():
        expected = teacher.extract_feat(data['inputs'], data['data_samples'])
    feats = frozen(data['inputs']['points'], data['data_samples'])
    for name in ('volume', 'bev'):
        assert not feats[name].requires_grad
        # same weights, inputs and kernels: bit-identical
        assert torch.equal(feats[name], expected[name]), name
    # in float32 inside an autocast region too
    with torch.autocast('cpu', dtype=torch.bfloat16):
        autocast = frozen(data['inputs']['points'], data['data_samples'])
    assert torch.equal(autocast['bev'], expected['bev'])
    # the teacher's config file instead of its model config
    from_file = MODELS.build(
        dict(
            type='FrozenLiDARTeacher',
            teacher=str(CONFIGS / 'dfm-teacher' /
                        'second-teacher-tiny_1xb2-24e_synthetic.py'),
            checkpoint=str(teacher_checkpoint)))
    assert torch.equal(
        from_file(data['inputs']['points'], data['data_samples'])['volume'],
        expected['volume'])
    # the initialization of a model holding it reloads the checkpoint
    with torch.no_grad():
        for param in frozen.parameters():
            param.zero_()
    frozen.init_weights()
    assert torch.equal(
        frozen(data['inputs']['points'], data['data_samples'])['bev'],
        expected['bev'])


def test_teacher_and_imitation_step(trained_teacher, teacher_cfg,
                                    teacher_checkpoint, teacher_samples,
                                    make_batch):
    """One optimizer step over everything (the teacher's parameters
    included): the student features and the adapters move, the teacher's
    parameters and statistics do not."""
    teacher, _ = trained_teacher
    frozen = _frozen(teacher_cfg, teacher_checkpoint)
    student_cfg = teacher_cfg.model
    imitation = MODELS.build(
        dict(
            type='FeatureImitation',
            pairs=[
                dict(name='bev', channels=16, adapter='conv2d'),
                dict(name='volume', channels=8, adapter='conv3d')
            ],
            point_cloud_range=student_cfg.point_cloud_range,
            voxel_size=student_cfg.voxel_size)).train()
    data = make_batch(teacher, teacher_samples)
    samples = data['data_samples']
    gt_bev = [cam_boxes_to_bev(s.gt_instances_3d.bboxes_3d) for s in samples]
    assert sum(len(b) for b in gt_bev) > 0
    torch.manual_seed(0)
    student = torch.nn.ParameterDict(
        dict(
            bev=torch.nn.Parameter(torch.randn(2, 16, 76, 72)),
            volume=torch.nn.Parameter(torch.randn(2, 8, 5, 76, 72))))
    modules = torch.nn.ModuleList([frozen, imitation, student])
    modules.train()
    optimizer = torch.optim.SGD(modules.parameters(), lr=0.1)
    before = copy.deepcopy(frozen.state_dict())
    student_before = {k: v.detach().clone() for k, v in student.items()}
    adapters_before = copy.deepcopy(imitation.state_dict())
    teacher_feats = frozen(data['inputs']['points'], samples)
    losses = imitation(dict(student), teacher_feats, gt_bev)
    assert all(v.item() > 0 for v in losses.values())
    optimizer.zero_grad()
    sum(losses.values()).backward()
    optimizer.step()
    for key, value in frozen.state_dict().items():
        assert torch.equal(value, before[key]), key
    for name, value in student.items():
        assert not torch.equal(value, student_before[name]), name
    after = imitation.state_dict()
    for key in after:
        if key.endswith('.scale'):
            continue
        assert not torch.equal(after[key], adapters_before[key]), key
    # the channel scales moved by their update rule (training mode)
    assert not torch.equal(after['pairs.bev.norm.scale'],
                           adapters_before['pairs.bev.norm.scale'])


def test_missing_checkpoint_or_config(teacher_cfg, tmp_path):
    path = tmp_path / 'nowhere.pth'
    with pytest.raises(FileNotFoundError, match=f'FrozenLiDARTeacher.*{path}'):
        _frozen(teacher_cfg, path)
    config = tmp_path / 'teacher.py'
    with pytest.raises(FileNotFoundError, match=f'teacher config.*{config}'):
        MODELS.build(
            dict(
                type='FrozenLiDARTeacher',
                teacher=str(config),
                checkpoint=str(path)))


def test_mismatching_checkpoints(trained_teacher, teacher_cfg, tmp_path):
    teacher, _ = trained_teacher
    state = teacher.state_dict()
    first = next(iter(state))
    cases = {
        'missing': ({
            k: v
            for k, v in state.items() if k != first
        }, first),
        'shape': (dict(state, **{first: state[first][:1]}), first),
        'unexpected': (dict(state, extra=torch.zeros(1)), 'extra'),
    }
    for name, (bad, key) in cases.items():
        path = tmp_path / f'{name}.pth'
        save_checkpoint(dict(state_dict=bad), str(path))
        with pytest.raises(ValueError) as info:
            _frozen(teacher_cfg, path)
        message = str(info.value)
        assert 'FrozenLiDARTeacher' in message and str(path) in message
        assert key in message, (name, message)


def _pipeline(cfg: Config, split: str) -> list:
    dataset = cfg[f'{split}_dataloader'].dataset
    return dataset.get('dataset', dataset).pipeline  # inside RepeatDataset


def test_configs_build_and_fit_their_students(teacher_cfg, kitti_teacher_cfg):
    """Both teacher configs build (model, pipelines, metric) and their
    features fit the student configs' (grid, channels)."""
    for cfg, student_file in (
        (kitti_teacher_cfg, 'dfm_r34_8xb1-60e_kitti-3class.py'),
        (teacher_cfg, 'dfm_tiny_1xb2-24e_synthetic.py'),
    ):
        model = MODELS.build(copy.deepcopy(cfg.model))
        for split in ('train', 'val', 'test'):
            Compose(_pipeline(cfg, split))
        for metric in cfg.test_evaluator:
            METRICS.build(metric)
        student = Config.fromfile(str(CONFIGS / 'dfm' / student_file)).model
        assert list(model.point_cloud_range) == list(
            student.voxel_lifting.point_cloud_range)
        assert list(cfg.model.voxel_size) == list(
            student.voxel_lifting.voxel_size)
        assert model.middle_encoder.out_channels == \
            student.voxel_to_bev.mid_channels
        assert model.bev_backbone.out_channels == \
            student.bev_backbone.channels
        if cfg is kitti_teacher_cfg:
            # the release's teacher: 0.05 x 0.05 x 0.1 m voxels, 160 BEV
            # input channels (32 x 5 heights)
            assert isinstance(model.middle_encoder, DfMSparseVoxelEncoder)
            assert model.middle_encoder.grid_shape == (40, 1216, 1152)
            assert model.bev_backbone.stem.conv.in_channels == 160
        else:
            assert isinstance(model.middle_encoder, DfMDenseVoxelEncoder)


def test_grid_mismatch_is_an_error(teacher_cfg, teacher_builder):
    cfg = copy.deepcopy(teacher_cfg.model)
    cfg.middle_encoder.encoder_strides = (1, (1, 2, 2))
    with pytest.raises(ValueError, match='not the student grid'):
        teacher_builder(cfg)
    cfg = copy.deepcopy(teacher_cfg.model)
    cfg.height_pool = 3
    with pytest.raises(ValueError, match='height_pool'):
        teacher_builder(cfg)
