"""Float32 islands under mixed precision."""
from contextlib import contextmanager

import torch


@contextmanager
def autocast_disabled(device: torch.device):
    """Run the block without autocast on ``device``'s type (a no-op outside
    an autocast region): sampling grids, softmax distributions, losses and
    box overlaps must see float32 (bfloat16 keeps 8 mantissa bits: a
    normalized grid coordinate would move by up to half a pixel per 128
    pixels).

    Args:
        device (torch.device): The device of the tensors of the block.
    """
    with torch.autocast(device_type=device.type, enabled=False):
        yield


def at_least_float32(tensor: torch.Tensor) -> torch.Tensor:
    """``tensor`` in float32 when it is in a lower precision (float16,
    bfloat16), else unchanged (float32 stays, float64 is kept for exact
    checks)."""
    if tensor.dtype in (torch.float16, torch.bfloat16):
        return tensor.float()
    return tensor


@contextmanager
def conv3d_precision(device: torch.device):
    """The block's 3D convolutions in float32 on the CPU (autocast off
    there), in the autocast dtype elsewhere: oneDNN's bfloat16 backward of
    ``Conv3d`` on DfM's large volumes corrupts the heap with torch 2.13 on
    CPU (``free(): invalid next size`` / ``double free`` in
    ``mkldnn_convolution_backward_weights``; the voxel convs of the lean and
    paper configs). Feed the block's inputs through
    :func:`at_least_float32`.

    Args:
        device (torch.device): The device of the block's tensors.
    """
    if device.type == 'cpu':
        with torch.autocast(device_type='cpu', enabled=False):
            yield
    else:
        yield
