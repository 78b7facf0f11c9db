"""Activation checkpointing for the memory-heavy stages of DfM (mmdet's
``with_cp`` convention)."""
from typing import Callable

import torch
from torch.utils.checkpoint import checkpoint


def maybe_checkpoint(function: Callable, *args, enabled: bool):
    """``function(*args)``, with its activations recomputed in the backward
    pass instead of kept when ``enabled`` and gradients are being recorded.

    Non-reentrant checkpointing (``use_reentrant=False``): the inputs need
    not require gradients, nested structures of tensors are fine, and the
    gradients equal those of the plain call up to the determinism of the
    recomputed kernels.

    Args:
        function (Callable): The stage to run.
        *args: Its inputs.
        enabled (bool): Whether to checkpoint.

    Returns:
        The stage's output.
    """
    if enabled and torch.is_grad_enabled():
        return checkpoint(function, *args, use_reentrant=False)
    return function(*args)
