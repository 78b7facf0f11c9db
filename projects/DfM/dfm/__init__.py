"""DfM: monocular 3D object detection with Depth from Motion, for mmdet3d 1.x.

Importing this package registers its modules in mmdet3d's registries
(``custom_imports = dict(imports=['dfm'])`` in a config).
"""
from . import datasets, evaluation, geometry, models  # noqa: F401,E402
from .utils.checkpoint import register_checkpoint_safe_globals

register_checkpoint_safe_globals()

__version__ = '0.1.0'
