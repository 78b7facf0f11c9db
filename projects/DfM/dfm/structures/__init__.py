"""Typed records that travel through the model (above ``geometry``, below
``models``)."""
from .batch_geometry import BatchGeometry
from .ground_truth import camera_gt_instances, stack_pixel_maps

__all__ = ['BatchGeometry', 'camera_gt_instances', 'stack_pixel_maps']
