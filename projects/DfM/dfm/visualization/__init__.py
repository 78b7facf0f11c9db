"""Pictures of DfM predictions: ``DfMLocalVisualizer`` (registered in
mmdet3d's ``VISUALIZERS``), the per-frame panel and its video, and their
geometry, colour and matching helpers.

Modules: ``local_visualizer`` (the visualizer: boxes on the image,
evaluation, the pictures of a prediction), ``bev`` (the bird's-eye view),
``depth_pictures`` (depth, depth error, fusion weight), ``show_dir``
(``add_datasample`` for the test hook), ``panel`` (the per-frame panel and
video), ``image_geometry`` (box edges, clipping, resampling to the
original image), ``colors`` and ``legends`` (colour maps, colour bars,
text), ``matching`` (boxes to ground truth, depth error) and ``inputs``
(validation of the inputs and the sample's metainfo).
"""
from ..geometry import lift_pixel_matrix
from .bev import DEFAULT_BEV_RANGE, LIDAR_RGB
from .colors import (GT_RGB, NO_DATA_RGB, NO_WEIGHT_RGB, class_palette,
                     depth_to_rgb, dilate_sparse, error_to_rgb, weight_to_rgb)
from .depth_pictures import DEFAULT_DEPTH_RANGE, DEFAULT_MAX_DEPTH_ERROR
from .image_geometry import (BOX_EDGES, FOOTPRINT, FRONT_DIAGONALS,
                             clip_segments, map_to_original_image,
                             project_box_edges)
from .inputs import is_multi_frame_sample, original_image_projection
from .legends import (DEPTH_TICKS, add_colorbar, add_depth_colorbar,
                      add_depth_legend, add_error_colorbar, colorbar_depths)
from .local_visualizer import DfMLocalVisualizer
from .matching import MATCH_RADIUS_M, depth_abs_error, match_boxes, match_tags
from .panel import PanelVideoWriter, compose_panel

__all__ = [
    'BOX_EDGES', 'DEFAULT_BEV_RANGE', 'DEFAULT_DEPTH_RANGE',
    'DEFAULT_MAX_DEPTH_ERROR', 'DEPTH_TICKS', 'FOOTPRINT', 'FRONT_DIAGONALS',
    'GT_RGB', 'LIDAR_RGB', 'MATCH_RADIUS_M', 'NO_DATA_RGB', 'NO_WEIGHT_RGB',
    'DfMLocalVisualizer', 'PanelVideoWriter', 'add_colorbar',
    'add_depth_colorbar', 'add_depth_legend', 'add_error_colorbar',
    'class_palette', 'clip_segments', 'colorbar_depths', 'compose_panel',
    'depth_abs_error', 'depth_to_rgb', 'dilate_sparse', 'error_to_rgb',
    'is_multi_frame_sample', 'lift_pixel_matrix', 'map_to_original_image',
    'match_boxes', 'match_tags', 'original_image_projection',
    'project_box_edges', 'weight_to_rgb'
]
