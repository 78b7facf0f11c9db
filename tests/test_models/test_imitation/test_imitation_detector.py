"""DfMDetector(imitation=...): the tiny student with the synthetic LiDAR
teacher (trained a few steps by the folder's fixtures) trains with the two
imitation losses; the teacher stays frozen; inference needs neither the
teacher nor LiDAR, and the student's checkpoint loads into a model built
without imitation."""
import copy
from pathlib import Path

import pytest
import torch
from mmdet3d.registry import DATASETS, MODELS
from mmengine.config import Config
from mmengine.runner import save_checkpoint

from dfm.apis.checkpoint import load_fitting_checkpoint

REPO = Path(__file__).resolve().parents[3]
STUDENT = REPO / 'configs' / 'dfm' / 'dfm_tiny_1xb2-24e_synthetic.py'


def total_loss(losses: dict) -> torch.Tensor:
    return sum(
        sum(v) if isinstance(v, (list, tuple)) else v for v in losses.values())


def imitation_cfg(teacher_checkpoint) -> dict:
    return dict(
        teacher=str(REPO / 'configs' / 'dfm-teacher' /
                    'second-teacher-tiny_1xb2-24e_synthetic.py'),
        teacher_checkpoint=str(teacher_checkpoint),
        pairs=[
            dict(name='bev', channels=16, adapter='conv2d'),
            dict(name='volume', channels=8, adapter='conv3d')
        ])


@pytest.fixture(scope='module')
def student_cfg() -> Config:
    return Config.fromfile(str(STUDENT))


@pytest.fixture(scope='module')
def student_samples(student_cfg, teacher_root) -> list:
    """The two synthetic samples through the student's train pipeline
    (no flip), with the LiDAR points packed."""
    dataset_cfg = copy.deepcopy(student_cfg.train_dataloader.dataset)
    for transform in dataset_cfg.pipeline:
        if transform['type'] == 'MultiFrameRandomFlip':
            transform['prob'] = 0.0
        if transform['type'] == 'PackDfMInputs':
            transform['keys'] = list(transform['keys']) + ['points']
    dataset_cfg.update(data_root=str(teacher_root), serialize_data=False)
    dataset = DATASETS.build(dataset_cfg)
    return [dataset[i] for i in range(len(dataset))]


def build_student(cfg: Config, imitation=None):
    model_cfg = copy.deepcopy(cfg.model)
    if imitation is not None:
        model_cfg.imitation = imitation
    torch.manual_seed(0)
    model = MODELS.build(model_cfg)
    model.init_weights()
    return model


def test_student_trains_with_imitation(student_cfg, student_samples,
                                       teacher_checkpoint, make_batch,
                                       tmp_path):
    model = build_student(student_cfg, imitation_cfg(teacher_checkpoint))
    model.train()
    assert not model.teacher.training
    teacher_before = copy.deepcopy(model.teacher.state_dict())
    adapter_before = {
        k: v.clone()
        for k, v in model.imitation.state_dict().items()
    }
    data = make_batch(model, student_samples, training=True)
    assert len(data['inputs']['points']) == 2
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    losses = model.loss(data['inputs'], data['data_samples'])
    for name in ('loss_imitation_bev', 'loss_imitation_volume'):
        assert torch.isfinite(losses[name]) and losses[name] > 0, name
    optimizer.zero_grad()
    total_loss(losses).backward()
    assert all(p.grad is None for p in model.teacher.parameters())
    optimizer.step()
    after = model.teacher.state_dict()
    assert all(torch.equal(after[k], v) for k, v in teacher_before.items())
    moved = [
        k for k, v in model.imitation.state_dict().items()
        if k.endswith('weight') and not torch.equal(v, adapter_before[k])
    ]
    assert moved, 'the adapters did not move'
    # inference: no LiDAR, no teacher call
    model.eval()
    calls = []
    model.teacher.register_forward_hook(lambda *args: calls.append(1))
    test_data = make_batch(model, student_samples)
    test_data['inputs'].pop('points')
    with torch.no_grad():
        results = model.predict(test_data['inputs'], test_data['data_samples'])
    assert len(results) == 2 and not calls
    # the student's checkpoint runs in a model built without imitation
    path = tmp_path / 'student.pth'
    save_checkpoint(dict(state_dict=model.state_dict()), str(path))
    plain = build_student(student_cfg)
    load_fitting_checkpoint(plain, str(path))
    own = plain.state_dict()
    trained = model.state_dict()
    assert all(torch.equal(own[k], trained[k]) for k in own)
    # the training batch without points: a clear error
    data['inputs'].pop('points')
    model.train()
    with pytest.raises(ValueError, match="inputs\\['points'\\]"):
        model.loss(data['inputs'], data['data_samples'])


def test_imitation_config_errors(student_cfg, teacher_checkpoint):
    cfg = imitation_cfg(teacher_checkpoint)
    with pytest.raises(ValueError, match='teacher_checkpoint'):
        build_student(student_cfg, dict(cfg, teacher_checkpoint=None))
    with pytest.raises(FileNotFoundError, match='nowhere.pth'):
        build_student(student_cfg, dict(cfg, teacher_checkpoint='nowhere.pth'))
    other = copy.deepcopy(student_cfg)
    other.model.voxel_lifting.voxel_size = [0.4, 0.4, 0.4]
    with pytest.raises(ValueError, match="teacher's grid"):
        build_student(other, cfg)
