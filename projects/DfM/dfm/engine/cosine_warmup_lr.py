"""Half-cosine learning-rate warm-up (the schedule of LIGA-Stereo and DfM).

Over the steps ``s = 0 .. T`` of ``[begin, end)``, ``T = end - begin - 1``,
the learning rate is its scheduled value times

    f(s) = r + (1 - r) * (1 - cos(pi * s / T)) / 2,

rising from ``r = start_factor`` at ``s = 0`` to 1 at ``s = T``; from
``end`` on the factor is 1. mmengine has no cosine warm-up: its
``CosineAnnealingLR`` falls from the base value instead. Like mmengine's
``LinearLR`` (whose ``end_factor`` is reached at step ``end - 1``), the
scheduler is chainable: each step multiplies the current value by
``f(s) / f(s - 1)``, so it composes multiplicatively with the schedulers
listed with it (e.g. a ``MultiStepLR`` by epoch).

For a warm-up of ``W`` iterations whose learning rate reaches the base value
at iteration ``W`` (as mmcv's ``LrUpdaterHook`` warm-up of the authors'
release: iteration ``t < W`` gets ``f(t)`` with ``T = W``), use
``begin=0, end=W + 1, by_epoch=False``.
"""
import math
from typing import List, Union

from mmdet3d.registry import PARAM_SCHEDULERS
from mmengine.optim import BaseOptimWrapper, _ParamScheduler
from mmengine.optim.scheduler.lr_scheduler import LRSchedulerMixin
from torch.optim import Optimizer


def cosine_warmup_factor(step: int, num_steps: int,
                         start_factor: float) -> float:
    """The factor ``f(step)`` of the module docstring, ``T = num_steps``."""
    rise = (1 - math.cos(math.pi * step / num_steps)) / 2
    return start_factor + (1 - start_factor) * rise


@PARAM_SCHEDULERS.register_module()
class CosineWarmupLR(LRSchedulerMixin, _ParamScheduler):
    """Learning rate scaled from ``start_factor`` up to 1 on a half cosine.

    Args:
        optimizer (Optimizer | BaseOptimWrapper): The (wrapped) optimizer.
        end (int): Step after the warm-up's last one (exclusive, finite,
            at least ``begin + 2``); the factor is 1 at ``end - 1``.
        start_factor (float): Factor of the first step, in (0, 1].
            Defaults to 0.1.
        begin (int): First step of the warm-up. Defaults to 0.
        last_step (int): Index of the last step, for resuming without a
            state dict. Defaults to -1.
        by_epoch (bool): Whether the steps are epochs. Defaults to False
            (iterations).
        verbose (bool): Log each update. Defaults to False.
    """

    def __init__(self,
                 optimizer: Union[Optimizer, BaseOptimWrapper],
                 end: int,
                 start_factor: float = 0.1,
                 begin: int = 0,
                 last_step: int = -1,
                 by_epoch: bool = False,
                 verbose: bool = False) -> None:
        if not 0 < start_factor <= 1:
            raise ValueError(
                f'start_factor must be in (0, 1], got {start_factor}')
        if not (isinstance(end, int) and end >= begin + 2):
            raise ValueError(
                'end must be a finite int >= begin + 2 (the warm-up needs a '
                f'first and a last step), got begin={begin}, end={end}')
        self.start_factor = start_factor
        self.num_steps = end - begin - 1
        super().__init__(
            optimizer,
            begin=begin,
            end=end,
            last_step=last_step,
            by_epoch=by_epoch,
            verbose=verbose)

    def _factor(self, step: int) -> float:
        return cosine_warmup_factor(step, self.num_steps, self.start_factor)

    def _get_value(self) -> List[float]:
        """Values of this step in chainable form (see the module
        docstring)."""
        ratio = self._factor(self.last_step)
        if self.last_step > 0:
            ratio /= self._factor(self.last_step - 1)
        return [
            group[self.param_name] * ratio
            for group in self.optimizer.param_groups
        ]
