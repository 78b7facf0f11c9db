"""Distributed runs on machines without CUDA (gloo backend).

mmengine 0.10.7 cannot start a ``launcher='pytorch'`` run on a CPU-only
machine: its ``init_dist`` calls ``torch.cuda.set_device`` before creating
the process group, and its default DDP wrapper passes
``device_ids=[LOCAL_RANK]``, which CPU modules refuse. The Runner skips
``init_dist`` when a process group already exists, so
:func:`setup_cpu_distributed` creates the gloo group itself, before the
Runner is built, and makes sure the model wrapper uses no device ids.
"""
import datetime
import os

import torch
import torch.distributed as torch_dist
from mmengine.config import Config
from mmengine.logging import print_log
from mmengine.registry import MODEL_WRAPPERS
from torch.nn.parallel import DistributedDataParallel

TORCHRUN_ENV = ('RANK', 'LOCAL_RANK', 'WORLD_SIZE', 'MASTER_ADDR',
                'MASTER_PORT')
CPU_WRAPPER = 'MMDistributedDataParallel'


def _check_wrapper_cfg(cfg: Config) -> None:
    """Set a DDP wrapper without device ids, or check the configured one."""
    wrapper = cfg.get('model_wrapper_cfg')
    if wrapper is None:
        cfg.model_wrapper_cfg = dict(
            type=CPU_WRAPPER,
            device_ids=None,
            find_unused_parameters=cfg.get('find_unused_parameters', False))
        return
    wrapper_type = MODEL_WRAPPERS.get(wrapper.get('type', CPU_WRAPPER))
    if not (isinstance(wrapper_type, type)
            and issubclass(wrapper_type, DistributedDataParallel)):
        return
    # mmengine adds device_ids=[LOCAL_RANK] unless the config sets them
    device_ids = wrapper.get('device_ids', '[LOCAL_RANK] (unset)')
    if device_ids is not None:
        raise ValueError(
            'model_wrapper_cfg: DDP of a CPU model needs device_ids=None, '
            f'got device_ids={device_ids}')


def setup_cpu_distributed(cfg: Config) -> bool:
    """Start the gloo process group of a CPU-only distributed run.

    Call it after the config is final (``--cfg-options`` merged) and before
    building the Runner. It does nothing for ``cfg.launcher == 'none'`` or
    when CUDA is available (mmengine's own ``init_dist`` then applies).
    Otherwise it checks that the run can work on CPU, initializes
    ``torch.distributed`` with the gloo backend from torchrun's environment
    (``RANK``, ``WORLD_SIZE``, ``MASTER_ADDR``, ``MASTER_PORT``; the timeout
    of ``cfg.env_cfg.dist_cfg`` if set) and, when the config has no
    ``model_wrapper_cfg``, sets ``MMDistributedDataParallel`` with
    ``device_ids=None``.

    Args:
        cfg: the run's config; ``cfg.launcher`` says how it was launched.

    Returns:
        True if the process group is a CPU (gloo) group set up for this run,
        False if nothing was done.

    Raises:
        ValueError: the launcher is not ``'pytorch'``, the config asks for
            SyncBatchNorm (CUDA only), its ``model_wrapper_cfg`` sets device
            ids, torchrun's environment variables are missing, or a process
            group with another backend already exists.
    """
    launcher = cfg.get('launcher', 'none')
    if launcher == 'none' or torch.cuda.is_available():
        return False
    if launcher != 'pytorch':
        raise ValueError(
            f'launcher {launcher!r}: without CUDA, distributed runs support '
            "the 'pytorch' launcher (torchrun, e.g. tools/dist_train.sh) "
            'only')
    if cfg.get('sync_bn') is not None:
        raise ValueError(
            f'sync_bn={cfg.sync_bn!r}: SyncBatchNorm needs CUDA; on CPU use '
            'GroupNorm or BatchNorm in the model (unset sync_bn / drop '
            '--sync_bn)')
    _check_wrapper_cfg(cfg)
    if torch_dist.is_available() and torch_dist.is_initialized():
        backend = torch_dist.get_backend()
        if backend != 'gloo':
            raise ValueError(f'a {backend!r} process group exists; CPU '
                             'distributed runs need gloo')
        return True
    missing = [key for key in TORCHRUN_ENV if key not in os.environ]
    if missing:
        raise ValueError(
            f'--launcher pytorch: environment variables {missing} are not '
            'set; start the processes with torchrun (tools/dist_train.sh, '
            'tools/dist_test.sh)')
    kwargs = {}
    timeout = cfg.get('env_cfg', {}).get('dist_cfg', {}).get('timeout')
    if timeout is not None:
        kwargs['timeout'] = datetime.timedelta(seconds=timeout)
    torch_dist.init_process_group(
        backend='gloo',
        init_method='env://',
        rank=int(os.environ['RANK']),
        world_size=int(os.environ['WORLD_SIZE']),
        **kwargs)
    print_log(
        f'CPU distributed run: gloo process group, rank '
        f'{torch_dist.get_rank()} of {torch_dist.get_world_size()}',
        logger='current')
    return True
