"""Mixed precision without a gradient scaler, on any device.

mmengine's ``AmpOptimWrapper`` needs CUDA (or NPU/MLU): it asserts a device
and a ``GradScaler``, which float16 needs. bfloat16 has float32's exponent
range, so it needs no loss scaling, and PyTorch autocasts it on the CPU as
well. :class:`AutocastOptimWrapper` is mmengine's ``OptimWrapper`` whose
forward runs under ``torch.autocast`` of the model's device:

- CPU: ``optim_wrapper=dict(type='AutocastOptimWrapper',
  dtype='bfloat16', optimizer=...)``;
- CUDA, float16: mmengine's ``AmpOptimWrapper`` (``tools/train.py --amp``),
  which adds the scaler; bfloat16 on CUDA works with either.

The ops that must stay float32 (the plane-sweep grid, the voxel grid, the
depth softmax and losses, the rotated IoU and the anchor losses, the
photometric loss) disable autocast themselves.
"""
from contextlib import contextmanager
from typing import Union

import torch
from mmdet3d.registry import OPTIM_WRAPPERS
from mmengine.optim import OptimWrapper
from torch import nn


@OPTIM_WRAPPERS.register_module()
class AutocastOptimWrapper(OptimWrapper):
    """``OptimWrapper`` with the forward under ``torch.autocast``.

    Args:
        dtype (str | torch.dtype): The autocast dtype, ``'bfloat16'``
            (default) or ``'float16'`` (CUDA only, and then prefer
            ``AmpOptimWrapper``, whose scaler float16 gradients need).
        **kwargs: ``OptimWrapper``'s arguments (``optimizer``, ``clip_grad``,
            ``accumulative_counts``).
    """

    def __init__(self,
                 dtype: Union[str, torch.dtype] = 'bfloat16',
                 **kwargs) -> None:
        super().__init__(**kwargs)
        if isinstance(dtype, str):
            if dtype not in ('bfloat16', 'float16'):
                raise ValueError('AutocastOptimWrapper: dtype must be '
                                 f"'bfloat16' or 'float16', got {dtype!r}")
            dtype = getattr(torch, dtype)
        self.cast_dtype = dtype

    @contextmanager
    def optim_context(self, model: nn.Module):
        """mmengine's context (gradient accumulation) and autocast on the
        device of the model's parameters."""
        device_type = next(model.parameters()).device.type
        if device_type == 'cpu' and self.cast_dtype != torch.bfloat16:
            raise ValueError('AutocastOptimWrapper: CPU autocast supports '
                             'bfloat16 only')
        with super().optim_context(model), torch.autocast(
                device_type=device_type, dtype=self.cast_dtype):
            yield
