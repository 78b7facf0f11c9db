"""Make mmengine 0.10.7 checkpoints loadable with ``torch.load(...,
weights_only=True)``, the default since torch 2.6.

mmengine stores its ``MessageHub`` state in ``meta``: ``HistoryBuffer`` objects
holding numpy arrays, plus numpy scalars in the runtime info. Resuming
(``runner.resume``) unpickles them through torch's restricted unpickler, which
refuses every class not allow-listed. Instead of turning ``weights_only`` off
(which would execute arbitrary pickled code from a checkpoint), this module
allow-lists exactly the classes mmengine's checkpoints contain.
"""
import numpy as np
import torch


def _numpy_safe_globals() -> list:
    """The numpy callables and classes that pickled arrays/scalars use."""
    multiarray = np.core.multiarray  # numpy < 2 is pinned by mmdet3d
    dtype_classes = [
        type(np.dtype(name)) for name in ('float64', 'float32', 'float16',
                                          'int64', 'int32', 'int16', 'int8',
                                          'uint8', 'bool')
    ]
    return [multiarray._reconstruct, multiarray.scalar, np.ndarray, np.dtype
            ] + dtype_classes


def register_checkpoint_safe_globals() -> None:
    """Allow-list mmengine's checkpoint content for ``weights_only`` loading.

    Safe to call several times; a no-op on torch versions without
    ``torch.serialization.add_safe_globals``.
    """
    add_safe_globals = getattr(torch.serialization, 'add_safe_globals', None)
    if add_safe_globals is None:
        return
    from mmengine.logging.history_buffer import HistoryBuffer
    add_safe_globals([HistoryBuffer] + _numpy_safe_globals())
