"""Fixtures of the imitation tests: the synthetic teacher config, a
two-sample synthetic KITTI tree (with LiDAR scans) through the teacher's
real pipeline, and a teacher trained on it for a few steps."""
import copy
from pathlib import Path
from typing import Callable

import pytest
import torch
from mmengine.config import Config
from mmengine.dataset import pseudo_collate
from mmengine.registry import init_default_scope
from mmengine.runner import save_checkpoint

import dfm  # noqa: F401  (registers the DfM modules)

REPO = Path(__file__).resolve().parents[3]
TEACHER_DIR = REPO / 'configs' / 'dfm-teacher'
SYNTHETIC_TEACHER = TEACHER_DIR / 'second-teacher-tiny_1xb2-24e_synthetic.py'
KITTI_TEACHER = TEACHER_DIR / 'second-teacher_8xb6-80e_kitti-3class.py'
#: AdamW steps of the :func:`trained_teacher` fixture
TRAIN_STEPS = 8


@pytest.fixture(autouse=True)
def mmdet3d_scope():
    """mmdet3d's registry scope, as configs set it."""
    init_default_scope('mmdet3d')


@pytest.fixture(scope='session')
def teacher_cfg() -> Config:
    return Config.fromfile(str(SYNTHETIC_TEACHER))


@pytest.fixture(scope='session')
def teacher_root(make_synthetic_tree) -> Path:
    """A converted two-sample synthetic tree rendered at 0.2 scale."""
    return make_synthetic_tree(
        'imitation', num_train=2, num_val=0, seed=11, image_scale=0.2)


def _samples(root: Path, cfg: Config, flip: bool) -> list:
    from mmdet3d.registry import DATASETS

    init_default_scope('mmdet3d')
    dataset_cfg = copy.deepcopy(cfg.train_dataloader.dataset)
    for transform in dataset_cfg.pipeline:
        if transform['type'] == 'MultiFrameRandomFlip':
            transform['prob'] = 1.0 if flip else 0.0
    dataset_cfg.update(data_root=str(root), serialize_data=False)
    dataset = DATASETS.build(dataset_cfg)
    return [dataset[i] for i in range(len(dataset))]


@pytest.fixture(scope='session')
def teacher_samples(teacher_root, teacher_cfg) -> list:
    """Both samples through the teacher config's train pipeline, without
    the random flip."""
    return _samples(teacher_root, teacher_cfg, flip=False)


@pytest.fixture(scope='session')
def flipped_teacher_samples(teacher_root, teacher_cfg) -> list:
    """:func:`teacher_samples`, flipped."""
    return _samples(teacher_root, teacher_cfg, flip=True)


@pytest.fixture
def make_batch() -> Callable:
    """``make_batch(model, samples, training)``: collated and preprocessed
    as mmengine's loop does it (fresh copies each call)."""

    def build(model, samples, training: bool = False) -> dict:
        data = pseudo_collate([copy.deepcopy(s) for s in samples])
        return model.data_preprocessor(data, training)

    return build


def build_teacher(model_cfg: dict, seed: int = 0):
    """The teacher of ``model_cfg``, initialized as the runner does."""
    from mmdet3d.registry import MODELS

    torch.manual_seed(seed)
    model = MODELS.build(copy.deepcopy(model_cfg))
    model.init_weights()
    return model


@pytest.fixture(scope='session')
def teacher_builder() -> Callable:
    """:func:`build_teacher`."""
    return build_teacher


@pytest.fixture(scope='session')
def kitti_teacher_cfg() -> Config:
    return Config.fromfile(str(KITTI_TEACHER))


def total_loss(losses: dict) -> torch.Tensor:
    return sum(
        sum(v) if isinstance(v, (list, tuple)) else v for v in losses.values())


@pytest.fixture(scope='session')
def trained_teacher(teacher_cfg, teacher_samples):
    """``(teacher, losses)``: the synthetic teacher after
    :data:`TRAIN_STEPS` AdamW steps on the two-sample batch, and the total
    loss before each step."""
    init_default_scope('mmdet3d')
    model = build_teacher(teacher_cfg.model)
    model.train()
    data = model.data_preprocessor(
        pseudo_collate(copy.deepcopy(teacher_samples)), True)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    history = []
    for _ in range(TRAIN_STEPS):
        loss = total_loss(model.loss(data['inputs'], data['data_samples']))
        history.append(loss.item())
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()
    return model, history


@pytest.fixture(scope='session')
def teacher_checkpoint(trained_teacher, tmp_path_factory) -> Path:
    """The trained teacher's checkpoint (mmengine's format)."""
    teacher, _ = trained_teacher
    path = tmp_path_factory.mktemp('teacher') / 'teacher.pth'
    save_checkpoint(
        dict(meta=dict(epoch=1), state_dict=teacher.state_dict()), str(path))
    return path
