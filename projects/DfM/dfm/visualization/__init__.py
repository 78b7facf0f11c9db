"""Pictures of DfM predictions: ``DfMLocalVisualizer`` (registered in
mmdet3d's ``VISUALIZERS``), the per-frame panel and its video, and their
geometry, colour and matching helpers."""
from .drawing import (BOX_EDGES, DEPTH_TICKS, FOOTPRINT, FRONT_DIAGONALS,
                      NO_DATA_RGB, NO_WEIGHT_RGB, add_colorbar,
                      add_depth_colorbar, add_depth_legend, add_error_colorbar,
                      class_palette, clip_segments, colorbar_depths,
                      depth_to_rgb, dilate_sparse, error_to_rgb,
                      map_to_original_image, project_box_edges, weight_to_rgb)
from .local_visualizer import (DEFAULT_BEV_RANGE, DEFAULT_DEPTH_RANGE,
                               DEFAULT_MAX_DEPTH_ERROR, GT_RGB, LIDAR_RGB,
                               DfMLocalVisualizer, is_multi_frame_sample,
                               lift_pixel_matrix, match_tags,
                               original_image_projection)
from .matching import MATCH_RADIUS_M, depth_abs_error, match_boxes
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
