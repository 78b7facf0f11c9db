"""Channel-wise scale normalization of the teacher's features (the DfM
release's ``'cw_scale'``): each channel divided by a running mean of its
absolute value over the imitated positions."""
import torch
from mmengine import dist
from torch import Tensor, nn


class ChannelScaleNorm(nn.Module):
    """``x / scale`` per channel; in training mode, after normalizing with
    the current scale, ``scale <- momentum * scale + (1 - momentum) *
    mean(|x|)``, the mean over the batch's rows on every rank (summed with
    ``mmengine.dist.all_reduce``, a no-op in a single process); a batch of
    at most ``min_count`` rows on all ranks together leaves it unchanged.

    Args:
        channels: ``C``.
        momentum: weight of the previous scale.
        min_count: rows needed for an update.
    """

    def __init__(self,
                 channels: int,
                 momentum: float = 0.99,
                 min_count: int = 10) -> None:
        super().__init__()
        if not 0.0 <= momentum < 1.0:
            raise ValueError(f'momentum must be in [0, 1), got {momentum}')
        self.momentum = momentum
        self.min_count = min_count
        self.register_buffer('scale', torch.ones(channels))

    def forward(self, x: Tensor) -> Tensor:
        """
        Args:
            x: ``(N, C)`` features.

        Returns:
            ``(N, C)`` normalized with the scale before this call's update.
        """
        if x.dim() != 2 or x.shape[1] != self.scale.numel():
            raise ValueError(f'ChannelScaleNorm: expected (N, '
                             f'{self.scale.numel()}) features, got '
                             f'{tuple(x.shape)}')
        out = x / self.scale.to(x.dtype)
        if self.training:
            self._update(x)
        return out

    @torch.no_grad()
    def _update(self, x: Tensor) -> None:
        count = torch.tensor(float(x.shape[0]), device=x.device)
        total = x.abs().sum(dim=0).float()
        dist.all_reduce(count, op='sum')
        dist.all_reduce(total, op='sum')
        if count.item() <= self.min_count:
            return
        self.scale.mul_(self.momentum).add_(
            (total / count).to(self.scale.dtype), alpha=1 - self.momentum)
