"""setup_cpu_distributed: checks and the gloo process group it starts (a
one-process group here; 2-process training is in tests/test_tools)."""
import pytest
import torch
import torch.distributed as torch_dist
from mmengine.config import Config

from dfm.utils.dist import setup_cpu_distributed

pytestmark = pytest.mark.skipif(
    torch.cuda.is_available(),
    reason='CPU-only behaviour (with CUDA mmengine initializes the group)')

TORCHRUN_ENV = ('RANK', 'LOCAL_RANK', 'WORLD_SIZE', 'MASTER_ADDR',
                'MASTER_PORT')


def make_cfg(**kwargs) -> Config:
    return Config(dict(launcher='pytorch', **kwargs))


@pytest.fixture
def torchrun_env(monkeypatch):
    """torchrun's variables for a one-process group. ``MASTER_PORT=0``: the
    rank-0 store binds a free port itself (a one-process group needs no
    known port), so no port is chosen here and then lost to another
    process before the store binds it."""
    for key, value in zip(TORCHRUN_ENV, ('0', '0', '1', '127.0.0.1', '0')):
        monkeypatch.setenv(key, value)
    yield
    if torch_dist.is_initialized():
        torch_dist.destroy_process_group()


def test_no_launcher_does_nothing():
    cfg = Config(dict(launcher='none'))
    assert setup_cpu_distributed(cfg) is False
    assert 'model_wrapper_cfg' not in cfg
    assert not torch_dist.is_initialized()


def test_starts_a_gloo_group_and_sets_the_wrapper(torchrun_env):
    cfg = make_cfg(env_cfg=dict(dist_cfg=dict(backend='nccl', timeout=60)))
    assert setup_cpu_distributed(cfg) is True
    assert torch_dist.is_initialized()
    assert torch_dist.get_backend() == 'gloo'
    assert (torch_dist.get_rank(), torch_dist.get_world_size()) == (0, 1)
    assert cfg.model_wrapper_cfg.type == 'MMDistributedDataParallel'
    assert cfg.model_wrapper_cfg.device_ids is None
    # an existing gloo group is reused
    assert setup_cpu_distributed(make_cfg()) is True
    tensor = torch.ones(3)
    torch_dist.all_reduce(tensor)
    assert tensor.tolist() == [1.0, 1.0, 1.0]


def test_keeps_a_configured_cpu_wrapper(torchrun_env):
    wrapper = dict(
        type='MMDistributedDataParallel',
        device_ids=None,
        find_unused_parameters=True)
    cfg = make_cfg(model_wrapper_cfg=wrapper)
    assert setup_cpu_distributed(cfg) is True
    assert cfg.model_wrapper_cfg.find_unused_parameters is True


@pytest.mark.parametrize(
    'cfg, match',
    [(Config(dict(launcher='slurm')), "'pytorch' launcher"),
     (make_cfg(sync_bn='torch'), 'SyncBatchNorm needs CUDA'),
     (make_cfg(
         model_wrapper_cfg=dict(
             type='MMDistributedDataParallel', device_ids=[0])),
      r'device_ids=None, got device_ids=\[0\]'),
     (make_cfg(model_wrapper_cfg=dict(type='MMDistributedDataParallel')),
      r'got device_ids=\[LOCAL_RANK\] \(unset\)')])
def test_rejects_what_cannot_run_on_cpu(cfg, match):
    with pytest.raises(ValueError, match=match):
        setup_cpu_distributed(cfg)
    assert not torch_dist.is_initialized()


def test_needs_torchrun_environment(monkeypatch):
    for key in TORCHRUN_ENV:
        monkeypatch.delenv(key, raising=False)
    with pytest.raises(ValueError, match='RANK.*torchrun'):
        setup_cpu_distributed(make_cfg())
    assert not torch_dist.is_initialized()
