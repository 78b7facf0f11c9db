"""Depth loss of DfM (appendix "Training Loss"): soft-target cross-entropy
over the fine depth bins, focal and foreground/background balanced."""
from typing import Optional, Sequence

import torch
from mmdet3d.registry import MODELS
from torch import Tensor, nn

from dfm.geometry.depth_bins import depth_bin_centers


def soft_depth_target(depth: Tensor, bin_centers: Tensor) -> Tensor:
    """Soft one-hot target ``max(1 - |d* - d_j| / delta, 0)`` over the bins.

    For ``d*`` inside the range it has exactly two non-zero entries (or one,
    on a centre), summing to 1, and its expectation is ``d*``.

    Args:
        depth: ``(N,)`` depths ``d*``.
        bin_centers: ``(D,)`` uniform centres ``d_j`` (spacing ``delta``).

    Returns:
        ``(N, D)``.
    """
    delta = bin_centers[1] - bin_centers[0]
    return (1 -
            (depth[:, None] - bin_centers[None, :]).abs() / delta).clamp(min=0)


@MODELS.register_module()
class DfMDepthLoss(nn.Module):
    """Balanced focal soft cross-entropy on the depth distribution.

    Per valid pixel ``p`` with LiDAR depth ``d*``, target ``t`` =
    :func:`soft_depth_target` and predicted distribution ``q``::

        l_p = - sum_j t_j (1 - q_j) ** gamma * log q_j

    (``gamma = 0``: the paper's soft cross-entropy; ``gamma = 2``: its focal
    version) and the loss is ``loss_weight * sum_p a_p l_p / N`` with
    ``a_p = fg_weight`` inside GT 2D boxes, ``bg_weight`` elsewhere, and
    ``N`` the number of valid pixels of the whole batch (the paper's
    ``1 / N_gt``; pixels of all samples count equally).

    Valid pixels: ``d* > 0`` (0 = no LiDAR) and ``d_min <= d* <= d_max``.
    Depths outside the bin range are ignored (they have no representable
    target); negative or non-finite depths raise ``ValueError``. No valid
    pixel gives a zero loss that still backpropagates (zero gradients).

    Args:
        depth_range: ``(d_min, d_max)``, as the depth head's.
        num_bins: ``D``, fine bins (the prediction's channel count).
        gamma: focal exponent (paper 2.0).
        fg_weight: weight of foreground pixels (paper 5.0).
        bg_weight: weight of background pixels (paper 1.0).
        loss_weight: overall factor.
        pred_type: ``'logits'`` (softmax over ``D`` taken here, log-softmax
            for stability) or ``'probs'`` (a distribution; its log is
            clamped at ``log(eps)``).
        eps: floor of the probabilities for ``pred_type='probs'``.
    """

    def __init__(self,
                 depth_range: Sequence[float] = (2.0, 59.6),
                 num_bins: int = 288,
                 gamma: float = 2.0,
                 fg_weight: float = 5.0,
                 bg_weight: float = 1.0,
                 loss_weight: float = 1.0,
                 pred_type: str = 'logits',
                 eps: float = 1e-6) -> None:
        super().__init__()
        if pred_type not in ('logits', 'probs'):
            raise ValueError("pred_type must be 'logits' or 'probs', got "
                             f'{pred_type!r}')
        if gamma < 0:
            raise ValueError(f'gamma must be >= 0, got {gamma}')
        if fg_weight < 0 or bg_weight < 0:
            raise ValueError(f'fg_weight ({fg_weight}) and bg_weight '
                             f'({bg_weight}) must be >= 0')
        self.depth_range = (float(depth_range[0]), float(depth_range[1]))
        self.num_bins = num_bins
        self.gamma = float(gamma)
        self.fg_weight = float(fg_weight)
        self.bg_weight = float(bg_weight)
        self.loss_weight = float(loss_weight)
        self.pred_type = pred_type
        self.eps = float(eps)
        self.register_buffer(
            'bin_centers',
            depth_bin_centers(*self.depth_range, num_bins),
            persistent=False)

    def forward(self,
                pred: Tensor,
                depth_map: Tensor,
                fg_mask: Optional[Tensor] = None) -> Tensor:
        """Args:
            pred: ``(B, D, h, w)`` logits or probabilities.
            depth_map: ``(B, h, w)`` LiDAR depth at the same resolution
                (see ``downsample_depth_map``), metres, 0 = none.
            fg_mask: ``(B, h, w)`` bool, or ``None`` (all background).

        Returns:
            Scalar loss.
        """
        if pred.dim() != 4 or pred.shape[1] != self.num_bins:
            raise ValueError(f'pred: expected (B, {self.num_bins}, h, w), '
                             f'got {tuple(pred.shape)}')
        expected = (pred.shape[0], ) + pred.shape[2:]
        if tuple(depth_map.shape) != expected:
            raise ValueError(f'depth_map: expected {expected} (the '
                             "prediction's batch and size), got "
                             f'{tuple(depth_map.shape)}')
        if fg_mask is not None and tuple(fg_mask.shape) != expected:
            raise ValueError(f'fg_mask: expected {expected}, got '
                             f'{tuple(fg_mask.shape)}')
        if not torch.isfinite(depth_map).all() or (depth_map < 0).any():
            raise ValueError('depth_map must be finite and >= 0 '
                             '(0 = no LiDAR)')
        valid = self.valid_pixels(depth_map)
        if not valid.any():
            return pred.sum() * 0.0
        return self.pixel_loss(
            pred.permute(0, 2, 3, 1)[valid], depth_map[valid],
            None if fg_mask is None else fg_mask[valid])

    def valid_pixels(self, depth_map: Tensor) -> Tensor:
        """Pixels with a target: ``d* > 0`` inside the bin range."""
        d_min, d_max = self.depth_range
        return (depth_map > 0) & (depth_map >= d_min) & (depth_map <= d_max)

    def pixel_loss(self, pred: Tensor, depth: Tensor,
                   fg: Optional[Tensor]) -> Tensor:
        """The loss of the valid pixels alone.

        Args:
            pred: ``(P, D)`` logits or probabilities of the valid pixels.
            depth: ``(P,)`` their LiDAR depths (inside the range).
            fg: ``(P,)`` bool foreground flags, or ``None``.

        Returns:
            Scalar loss (the mean over the ``P`` pixels, weighted).
        """
        if self.pred_type == 'logits':
            log_q = pred.log_softmax(dim=-1)
        else:
            log_q = pred.clamp(min=self.eps).log()
        target = soft_depth_target(
            depth.to(log_q.dtype), self.bin_centers.to(log_q.dtype))
        per_bin = -target * log_q
        if self.gamma > 0:
            per_bin = per_bin * (1 - log_q.exp()).clamp(min=0)**self.gamma
        per_pixel = per_bin.sum(dim=-1)
        if fg is None:
            weight = torch.full_like(per_pixel, self.bg_weight)
        else:
            weight = torch.where(fg, self.fg_weight,
                                 self.bg_weight).to(per_pixel.dtype)
        return self.loss_weight * (weight * per_pixel).sum() / pred.shape[0]
