"""DfM: monocular 3D object detection with Depth from Motion, for mmdet3d 1.x.

Importing this package (``custom_imports = dict(imports=['dfm'])`` in a
config):

- registers its datasets, transforms, models and metrics in mmdet3d's
  registries;
- allow-lists mmengine's checkpoint content for torch's ``weights_only``
  loading, so ``--resume`` works on torch >= 2.6;
- on machines where mmdet3d's numba CUDA KITTI overlaps cannot run, installs
  an exact CPU implementation so mmdet3d's unchanged ``KittiMetric`` works.
"""
from . import (apis, datasets, engine, evaluation, geometry, models,
               visualization)
from .evaluation import install_cpu_rotate_iou
from .utils.checkpoint import register_checkpoint_safe_globals

register_checkpoint_safe_globals()
install_cpu_rotate_iou()

__version__ = '0.1.0'
__all__ = [
    'apis', 'datasets', 'engine', 'evaluation', 'geometry', 'models',
    'visualization'
]
