"""Training-loop parts registered in mmengine's registries (through
mmdet3d's)."""
from .autocast_optim_wrapper import AutocastOptimWrapper

__all__ = ['AutocastOptimWrapper']
