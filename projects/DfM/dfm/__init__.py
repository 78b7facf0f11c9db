"""DfM: monocular 3D object detection with Depth from Motion, for mmdet3d 1.x.

Importing this package (``custom_imports = dict(imports=['dfm'])`` in a
config):

- registers its datasets, transforms, models and metrics in mmdet3d's
  registries;
- allow-lists mmengine's checkpoint content for torch's ``weights_only``
  loading, so ``--resume`` works on torch >= 2.6;
- on machines where mmdet3d's numba CUDA KITTI overlaps cannot run, installs
  an exact CPU implementation so mmdet3d's unchanged ``KittiMetric`` works;
- selects numba's ``workqueue`` threading layer (unless
  ``NUMBA_THREADING_LAYER`` is set), so that the KITTI evaluation's parallel
  kernel does not raise torch's thread count (:mod:`dfm.utils.numba_threads`).
"""
from . import (apis, datasets, engine, evaluation, geometry, models,
               visualization)
from .evaluation import install_cpu_rotate_iou
from .utils.checkpoint import register_checkpoint_safe_globals
from .utils.numba_threads import use_workqueue_threading_layer

register_checkpoint_safe_globals()
install_cpu_rotate_iou()
use_workqueue_threading_layer()

__version__ = '0.1.0'
__all__ = [
    'apis', 'datasets', 'engine', 'evaluation', 'geometry', 'models',
    'visualization'
]
