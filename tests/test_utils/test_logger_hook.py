"""DfMLoggerHook: the metrics JSON of a test run (mmengine's Runner, as
``tools/test.py`` builds it) has plain numbers, not null."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from mmengine.evaluator import BaseMetric
from mmengine.model import BaseModel
from mmengine.runner import Runner
from torch.utils.data import Dataset

from dfm.utils import DfMLoggerHook, plain_numbers


class _Model(BaseModel):

    def __init__(self) -> None:
        super().__init__()
        self.scale = torch.nn.Parameter(torch.ones(1))

    def forward(self, inputs, data_samples=None, mode='tensor'):
        return [dict(value=float(x) * float(self.scale)) for x in inputs]


class _Data(Dataset):

    def __len__(self) -> int:
        return 3

    def __getitem__(self, index: int) -> dict:
        return dict(inputs=torch.tensor(float(index)))


class _CountMetric(BaseMetric):
    """An integer count, a numpy integer and a float, as DfMDepthMetric's
    ``*_num_pixels`` and error metrics."""

    def process(self, data_batch, data_samples) -> None:
        self.results.extend(s['value'] for s in data_samples)

    def compute_metrics(self, results) -> dict:
        return dict(
            num_pixels=len(results),
            num_np=np.int64(7),
            mean=float(np.mean(results)))


def _test_metrics_json(tmp_path, logger_type) -> dict:
    runner = Runner(
        model=_Model(),
        work_dir=str(tmp_path / logger_type.__name__),
        test_dataloader=dict(
            dataset=_Data(),
            sampler=dict(type='DefaultSampler', shuffle=False),
            batch_size=2),
        test_cfg=dict(),
        test_evaluator=_CountMetric(),
        default_hooks=dict(logger=dict(type=logger_type)),
        default_scope='mmengine')
    runner.test()
    files = list((tmp_path / logger_type.__name__).glob('*/*.json'))
    assert len(files) == 1
    return json.loads(files[0].read_text())


def test_test_metrics_json_has_plain_numbers(tmp_path):
    """mmengine's LoggerHook wrote ``null`` for integer metrics (numpy
    integers out of its HistoryBuffer); DfMLoggerHook must write them as
    JSON integers, equal to what the metric computed."""
    from mmengine.hooks import LoggerHook
    stock = _test_metrics_json(tmp_path, LoggerHook)
    assert stock['num_pixels'] is None  # the bug this hook fixes
    ours = _test_metrics_json(tmp_path, DfMLoggerHook)
    assert ours['num_pixels'] == 3 and isinstance(ours['num_pixels'], int)
    assert ours['num_np'] == 7 and isinstance(ours['num_np'], int)
    assert ours['mean'] == pytest.approx(1.0)
    assert None not in ours.values()


def test_plain_numbers_nested():
    """Nested numpy scalars become Python numbers (a tuple stays a
    tuple); other values are untouched."""
    value = dict(
        a=np.float32(0.5), b=[np.int32(2), (np.bool_(True), 'x')], c=None)
    out = plain_numbers(value)
    assert out == dict(a=0.5, b=[2, (True, 'x')], c=None)
    assert type(out['a']) is float and type(out['b'][0]) is int
    assert type(out['b'][1]) is tuple and type(out['b'][1][0]) is bool


def test_configs_use_the_hook():
    """The DfM runtime's logger hook (what tools/test.py's Runner builds
    from the config, in mmdet3d's scope) is DfMLoggerHook."""
    from mmengine.config import Config
    from mmengine.registry import HOOKS, DefaultScope
    config = (
        Path(__file__).resolve().parents[2] / 'configs' / 'dfm' /
        'dfm_tiny_1xb1-2iter_synthetic-quick.py')
    cfg = Config.fromfile(str(config))
    with DefaultScope.overwrite_default_scope(cfg.default_scope):
        hook = HOOKS.build(cfg.default_hooks.logger)
    assert type(hook) is DfMLoggerHook
