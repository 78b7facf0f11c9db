"""Candidate depths shared by the cost volume, the depth head and the depth
targets. One definition, so that bin centres can never disagree."""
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
