"""Candidate depths shared by the cost volume, the depth head and the depth
targets. One definition, so that bin centres can never disagree."""
from dataclasses import dataclass
from typing import Dict, Tuple

import torch


def depth_bin_centers(depth_min: float,
                      depth_max: float,
                      num_bins: int,
                      dtype: torch.dtype = torch.float32,
                      device=None) -> torch.Tensor:
    """Uniformly spaced candidate depths, including both ends.

    The paper's setting ``(2.0, 59.6, 288)`` gives a 0.2 m spacing; its
    quarter-resolution cost volume uses ``(2.0, 59.6, 72)`` of the same range.
    Depth is the third coordinate of ``cam2img @ X`` (see
    ``docs/conventions.md``).

    Args:
        depth_min: first centre in metres, > 0.
        depth_max: last centre in metres, > depth_min.
        num_bins: number of centres, >= 2.

    Returns:
        ``(num_bins,)`` tensor of centres.
    """
    if not depth_min > 0:
        raise ValueError(f'depth_min must be > 0, got {depth_min}')
    if not depth_max > depth_min:
        raise ValueError(f'depth_max ({depth_max}) must exceed depth_min '
                         f'({depth_min})')
    if num_bins < 2:
        raise ValueError(f'num_bins must be >= 2, got {num_bins}')
    return torch.linspace(
        depth_min, depth_max, num_bins, dtype=dtype, device=device)


@dataclass(frozen=True)
class DepthBins:
    """The one depth discretization of a DfM model.

    The cost volume, the aggregation paths, the fusion and the depth head
    use the ``num_coarse_bins`` centres (one per plane of the volume, at
    ``stride`` image pixels per feature pixel), the depth loss the
    ``num_fine_bins`` centres of the same range, and the voxel lifting maps
    a depth to its continuous coarse-bin coordinate. ``DfMDetector`` builds
    one from its ``depth_bins`` config and hands the values to its children
    (:meth:`child_overrides`), so they can never disagree.

    Args:
        min (float): First bin centre in metres (paper 2.0).
        max (float): Last bin centre in metres (paper 59.6).
        num_coarse_bins (int): Planes of the cost volume (paper 72).
        num_fine_bins (int): Bins of the depth loss (paper 288).
        stride (int): Image pixels per cost-volume pixel (paper 4).
        volume_centers (str): Depths of the cost volume's planes.
            ``'ends'``: the coarse centres (both ends of ``[min, max]``
            included). ``'cells'``: the centres of ``num_coarse_bins`` equal
            cells of ``[min, max]``, ``min + (i + 0.5) (max - min) /
            num_coarse_bins`` (the DfM release's planes, 2.4 + 0.8 i for the
            paper's values), while every other part (depth head, loss,
            lifting) keeps the coarse centres: the release builds its volume
            at the cell centres and reads it back as if at the coarse
            centres, and its weights are trained with that.
    """

    min: float = 2.0
    max: float = 59.6
    num_coarse_bins: int = 72
    num_fine_bins: int = 288
    stride: int = 4
    volume_centers: str = 'ends'

    def __post_init__(self) -> None:
        depth_bin_centers(self.min, self.max, self.num_coarse_bins)
        if self.volume_centers not in ('ends', 'cells'):
            raise ValueError('DepthBins: volume_centers must be \'ends\' or '
                             f'\'cells\', got {self.volume_centers!r}')
        if self.num_fine_bins < self.num_coarse_bins:
            raise ValueError(f'DepthBins: num_fine_bins ({self.num_fine_bins})'
                             f' must be >= num_coarse_bins '
                             f'({self.num_coarse_bins})')
        if int(self.stride) != self.stride or self.stride < 1:
            raise ValueError(f'DepthBins: stride must be a positive integer, '
                             f'got {self.stride}')

    @property
    def depth_range(self) -> Tuple[float, float]:
        """``(min, max)`` in metres."""
        return (float(self.min), float(self.max))

    def coarse_centers(self, **kwargs) -> torch.Tensor:
        """``(num_coarse_bins,)`` centres (``dtype`` / ``device`` kwargs as
        :func:`depth_bin_centers`)."""
        return depth_bin_centers(self.min, self.max, self.num_coarse_bins,
                                 **kwargs)

    def fine_centers(self, **kwargs) -> torch.Tensor:
        """``(num_fine_bins,)`` centres."""
        return depth_bin_centers(self.min, self.max, self.num_fine_bins,
                                 **kwargs)

    def volume_depth_cfg(self) -> Dict[str, float]:
        """``dict(min, max, num_bins)`` of the cost volume's planes (uniform,
        both ends included, see ``volume_centers``)."""
        if self.volume_centers == 'ends':
            low, high = float(self.min), float(self.max)
        else:
            cell = (self.max - self.min) / self.num_coarse_bins
            low = self.min + 0.5 * cell
            high = self.min + (self.num_coarse_bins - 0.5) * cell
        return dict(min=low, max=high, num_bins=self.num_coarse_bins)

    def volume_planes(self, **kwargs) -> torch.Tensor:
        """``(num_coarse_bins,)`` depths of the cost volume's planes
        (``dtype`` / ``device`` kwargs as :func:`depth_bin_centers`)."""
        cfg = self.volume_depth_cfg()
        return depth_bin_centers(cfg['min'], cfg['max'], cfg['num_bins'],
                                 **kwargs)

    def child_overrides(self) -> Dict[str, Dict[str, object]]:
        """The config fields each child module of ``DfMDetector`` takes from
        this object, by the detector's attribute name (``'aggregation'``
        entries apply to each path)."""
        return dict(
            cost_volume=dict(
                depth_cfg=self.volume_depth_cfg(), stride=self.stride),
            aggregation=dict(num_bins=self.num_coarse_bins),
            fusion=dict(num_bins=self.num_coarse_bins),
            depth_head=dict(
                depth_range=self.depth_range,
                num_coarse_bins=self.num_coarse_bins,
                num_bins=self.num_fine_bins,
                feat_stride=self.stride),
            loss_depth=dict(
                depth_range=self.depth_range, num_bins=self.num_fine_bins),
            voxel_lifting=dict(
                depth_range=self.depth_range, stride=self.stride))
