"""``DfMLoggerHook``: mmengine's ``LoggerHook`` whose metrics JSON keeps
numpy scalars as plain numbers.

mmengine keeps each scalar metric in a ``HistoryBuffer``: an integer metric
(e.g. ``depth/all_num_pixels``) comes back as ``numpy.int64``, which
``LoggerHook._process_tags`` (it keeps only ``str``, ``int``, ``float``,
``bool``, arrays and tensors) silently drops, so the JSON that
``tools/test.py`` writes had ``null`` for it.
"""
from typing import Any

import numpy as np
from mmdet3d.registry import HOOKS
from mmengine.hooks import LoggerHook


def plain_numbers(value: Any) -> Any:
    """``value`` with every numpy scalar (in nested dicts, lists and
    tuples) replaced by the Python number (or bool) it holds.

    Args:
        value (Any): A metric value or a structure of them.

    Returns:
        Any: The same structure with ``numpy.generic`` leaves converted.
    """
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {key: plain_numbers(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(plain_numbers(item) for item in value)
    return value


@HOOKS.register_module()
class DfMLoggerHook(LoggerHook):
    """``LoggerHook`` (same arguments) writing numpy metric values as plain
    JSON numbers instead of dropping them."""

    @staticmethod
    def _process_tags(tags: dict) -> dict:
        """mmengine's JSON conversion after :func:`plain_numbers`."""
        return LoggerHook._process_tags(plain_numbers(tags))
