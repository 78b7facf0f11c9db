from .checkpoint import register_checkpoint_safe_globals
from .logger_hook import DfMLoggerHook, plain_numbers

__all__ = [
    'DfMLoggerHook', 'plain_numbers', 'register_checkpoint_safe_globals'
]
