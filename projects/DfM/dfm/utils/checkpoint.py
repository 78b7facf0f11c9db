"""Make mmengine 0.10.7 checkpoints loadable with ``torch.load(...,
weights_only=True)``, the default since torch 2.6.

mmengine stores its ``MessageHub`` state in ``meta``: ``HistoryBuffer`` objects
holding numpy arrays, numpy scalars, a ``collections.Counter``, and the
buffer's statistics methods pickled as ``getattr(HistoryBuffer, 'min')``.
Resuming (``runner.resume``) unpickles them through torch's restricted
unpickler, which refuses every global not allow-listed. Instead of turning
``weights_only`` off (which would execute arbitrary pickled code from a
checkpoint), this module allow-lists exactly the classes mmengine's
checkpoints contain, and maps the pickled ``getattr`` to a function that only
resolves ``HistoryBuffer``'s own statistics methods.
"""
import collections

import numpy as np
import torch


def _numpy_safe_globals() -> list:
    """The numpy callables and classes that pickled arrays/scalars use."""
    multiarray = np.core.multiarray  # numpy < 2 is pinned by mmdet3d
    dtype_classes = [
        type(np.dtype(name))
        for name in ('float64', 'float32', 'float16', 'int64', 'int32',
                     'int16', 'int8', 'uint8', 'bool')
    ]
    return [multiarray._reconstruct, multiarray.scalar, np.ndarray, np.dtype
            ] + dtype_classes


def history_buffer_getattr(owner: type, name: str):
    """Restricted stand-in for ``getattr`` during ``weights_only`` loading.

    Only ``getattr(HistoryBuffer, <public method>)`` (how mmengine pickles the
    buffer's statistics methods) is resolved; anything else raises.
    """
    from mmengine.logging.history_buffer import HistoryBuffer
    if owner is not HistoryBuffer or name.startswith('_') or not callable(
            getattr(HistoryBuffer, name, None)):
        raise RuntimeError(
            f'checkpoint asks for getattr({owner!r}, {name!r}); only '
            'HistoryBuffer statistics methods are allowed when loading with '
            'weights_only=True')
    return getattr(HistoryBuffer, name)


def register_checkpoint_safe_globals() -> None:
    """Allow-list mmengine's checkpoint content for ``weights_only`` loading.

    Safe to call several times; a no-op on torch versions without
    ``torch.serialization.add_safe_globals``.
    """
    add_safe_globals = getattr(torch.serialization, 'add_safe_globals', None)
    if add_safe_globals is None:
        return
    from mmengine.logging.history_buffer import HistoryBuffer
    add_safe_globals([HistoryBuffer, collections.Counter] +
                     _numpy_safe_globals() +
                     [(history_buffer_getattr, '__builtin__.getattr'),
                      (history_buffer_getattr, 'builtins.getattr')])
