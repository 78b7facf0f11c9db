"""The paper's learning-rate schedule (``CosineWarmupLR`` + ``MultiStepLR``
of configs/_base_/schedules/adamw-step-60e.py) against the authors' formula:
iteration ``t < 464`` runs at ``1e-3 * (0.1 + 0.9 (1 - cos(pi t / 464)) /
2)`` times the step factor, later iterations at 1e-3 until epoch 50 and 1e-4
after."""
import copy
import math
from pathlib import Path
from typing import List

import pytest
import torch
from mmdet3d.registry import PARAM_SCHEDULERS
from mmengine.config import Config
from mmengine.hooks import Hook
from mmengine.model import BaseModel
from mmengine.registry import init_default_scope
from mmengine.runner import Runner
from torch.utils.data import Dataset

import dfm  # noqa: F401  (registers CosineWarmupLR)

REPO = Path(__file__).resolve().parents[2]
PAPER_CONFIG = REPO / 'configs' / 'dfm' / 'dfm_r34_8xb1-60e_kitti-3class.py'
BASE_LR = 1e-3
WARMUP = 464
#: 464 multiplications of float64 ratios: each rounds by <= 1 ulp (1.1e-16)
CHAIN_RTOL = 1e-12


def authors_lr(iteration: int, epoch: int, milestone: int = 50) -> float:
    """The authors' LIGA hook: the step lr, times the cosine factor during
    the first 464 iterations."""
    lr = BASE_LR * (0.1 if epoch >= milestone else 1.0)
    if iteration < WARMUP:
        lr *= 0.1 + 0.9 * (1 - math.cos(math.pi * iteration / WARMUP)) / 2
    return lr


@pytest.fixture(scope='module')
def paper_schedulers() -> List[dict]:
    """The paper config's scheduler list, loaded as tools/train.py does."""
    cfg = Config.fromfile(str(PAPER_CONFIG))
    assert cfg.optim_wrapper.optimizer.lr == BASE_LR
    assert [s['type']
            for s in cfg.param_scheduler] == ['MultiStepLR', 'CosineWarmupLR']
    return cfg.param_scheduler


def build(schedulers: List[dict], optimizer) -> list:
    init_default_scope('mmdet3d')
    return [
        PARAM_SCHEDULERS.build(dict(copy.deepcopy(s), optimizer=optimizer))
        for s in schedulers
    ]


def test_paper_schedule_over_60_epochs(paper_schedulers):
    """The schedulers on a real AdamW, stepped as mmengine's
    ParamSchedulerHook does (iteration-based ones after each iteration,
    epoch-based ones after each epoch), 464 iterations per epoch (3712
    frames, total batch 8)."""
    optimizer = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))],
                                  lr=BASE_LR)
    schedulers = build(paper_schedulers, optimizer)
    lrs = []
    for epoch in range(60):
        for _ in range(WARMUP):
            lrs.append(optimizer.param_groups[0]['lr'])
            optimizer.step()
            for scheduler in schedulers:
                if not scheduler.by_epoch:
                    scheduler.step()
        for scheduler in schedulers:
            if scheduler.by_epoch:
                scheduler.step()
    expected = [
        authors_lr(t, epoch) for epoch in range(60)
        for t in range(epoch * WARMUP, (epoch + 1) * WARMUP)
    ]
    assert lrs == pytest.approx(expected, rel=CHAIN_RTOL, abs=0)
    # the iterations the brief names, by value
    assert lrs[0] == pytest.approx(1e-4, rel=1e-15)
    assert lrs[1] == pytest.approx(
        1e-3 * (0.1 + 0.45 * (1 - math.cos(math.pi / 464))), rel=CHAIN_RTOL)
    assert lrs[232] == pytest.approx(0.55e-3, rel=CHAIN_RTOL)
    assert 1e-3 * (1 - 1.1e-5) < lrs[463] < 1e-3 * (1 - 1e-5)
    assert lrs[464] == pytest.approx(1e-3, rel=CHAIN_RTOL)
    drop = 50 * WARMUP
    assert lrs[drop - 1] == pytest.approx(1e-3, rel=CHAIN_RTOL)
    assert lrs[drop] == pytest.approx(1e-4, rel=CHAIN_RTOL)
    assert lrs[-1] == pytest.approx(1e-4, rel=CHAIN_RTOL)


class _Points(Dataset):

    def __len__(self):
        return WARMUP // 2

    def __getitem__(self, idx):
        return dict(inputs=torch.tensor([idx / len(self)]))


class _Linear(BaseModel):

    def __init__(self):
        super().__init__()
        self.linear = torch.nn.Linear(1, 1)

    def forward(self, inputs, mode='tensor'):
        pred = self.linear(torch.stack(inputs))
        return dict(loss=(pred**2).mean()) if mode == 'loss' else pred


class _RecordLr(Hook):
    """The learning rate each training iteration runs with."""

    def __init__(self):
        self.lrs = {}

    def before_train_iter(self, runner, batch_idx, data_batch=None):
        self.lrs[runner.iter] = runner.optim_wrapper.param_groups[0]['lr']


def _runner(work_dir, schedulers, max_epochs, recorder, resume=False):
    return Runner(
        model=_Linear(),
        work_dir=str(work_dir),
        experiment_name=f'{work_dir.name}_{max_epochs}_{resume}',
        train_dataloader=dict(
            dataset=_Points(),
            sampler=dict(type='DefaultSampler', shuffle=False),
            batch_size=1,
            num_workers=0),
        optim_wrapper=dict(
            optimizer=dict(type='AdamW', lr=BASE_LR, weight_decay=1e-4)),
        param_scheduler=copy.deepcopy(schedulers),
        train_cfg=dict(by_epoch=True, max_epochs=max_epochs),
        default_hooks=dict(
            checkpoint=dict(type='CheckpointHook', interval=1),
            logger=dict(type='LoggerHook', interval=1000)),
        custom_hooks=[recorder],
        resume=resume,
        default_scope='mmdet3d')


def test_runner_warmup_across_a_step_and_a_resume(paper_schedulers, tmp_path):
    """mmengine's Runner with the paper's schedulers, 232 iterations per
    epoch and the lr step moved to epoch 1, so the step falls inside the
    warm-up: every iteration runs at ``step lr x cosine factor`` (the
    authors' hook multiplies the two the same way), also after resuming
    from the epoch-1 checkpoint in the middle of the warm-up."""
    schedulers = copy.deepcopy(paper_schedulers)
    schedulers[0]['milestones'] = [1]
    epoch_len = WARMUP // 2
    expected = {
        t: authors_lr(t, t // epoch_len, milestone=1)
        for t in range(3 * epoch_len)
    }
    full = _RecordLr()
    _runner(tmp_path / 'full', schedulers, 3, full).train()
    assert sorted(full.lrs) == sorted(expected)
    for t, lr in expected.items():
        assert full.lrs[t] == pytest.approx(lr, rel=CHAIN_RTOL), t

    first = _RecordLr()
    _runner(tmp_path / 'resumed', schedulers, 1, first).train()
    resumed = _RecordLr()
    _runner(tmp_path / 'resumed', schedulers, 3, resumed, True).train()
    assert sorted(resumed.lrs) == list(range(epoch_len, 3 * epoch_len))
    for t in resumed.lrs:
        assert resumed.lrs[t] == pytest.approx(full.lrs[t], rel=1e-15), t


@pytest.mark.parametrize('kwargs, match',
                         [(dict(start_factor=0.0, end=5), 'start_factor'),
                          (dict(start_factor=1.5, end=5), 'start_factor'),
                          (dict(begin=3, end=4), 'begin \\+ 2'),
                          (dict(end=float('inf')), 'finite int')])
def test_bad_arguments(kwargs, match):
    optimizer = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.)
    init_default_scope('mmdet3d')
    with pytest.raises(ValueError, match=match):
        PARAM_SCHEDULERS.build(
            dict(type='CosineWarmupLR', optimizer=optimizer, **kwargs))
