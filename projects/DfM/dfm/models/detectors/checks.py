"""Checks of ``DfMDetector``'s configuration and inputs."""
from typing import Sequence

import numpy as np
from torch import Tensor


def check_multi_frame_inputs(imgs: Tensor, num_samples: int, needs_prev: bool,
                             mode: str) -> None:
    """Raise ``ValueError`` unless ``imgs`` is ``(B, N+1, 3, H, W)`` with
    one data sample per batch element and, where the stereo path runs, at
    least one preceding frame."""
    if not isinstance(imgs, Tensor) or imgs.dim() != 5:
        raise ValueError(
            'DfMDetector: inputs["imgs"] must be (B, N+1, 3, H, W) (the '
            'current frame first), got '
            f'{getattr(imgs, "shape", type(imgs).__name__)}')
    if needs_prev and imgs.shape[1] < 2:
        raise ValueError(
            f'DfMDetector: mode {mode!r} needs the current and at least one '
            f'preceding frame, got {imgs.shape[1]} frame(s)')
    if num_samples != imgs.shape[0]:
        raise ValueError(f'DfMDetector: {imgs.shape[0]} images but '
                         f'{num_samples} data samples')


def check_anchor_ranges(anchor_ranges: Sequence[Sequence[float]],
                        point_cloud_range: Sequence[float]) -> None:
    """Raise ``ValueError`` unless every anchor range spans the voxel grid
    in x and y (anchors on the BEV cell centres)."""
    for anchor_range in anchor_ranges:
        if not np.allclose([anchor_range[i] for i in (0, 1, 3, 4)],
                           [point_cloud_range[i] for i in (0, 1, 3, 4)]):
            raise ValueError(
                f'DfMDetector: anchor range {anchor_range} must span the '
                f'voxel grid {point_cloud_range} in x and y (anchors on the '
                'BEV cell centres)')
