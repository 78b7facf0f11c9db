"""Pictures of DfM predictions: ``DfMLocalVisualizer`` (registered in
mmdet3d's ``VISUALIZERS``) and its geometry and colour helpers."""
from .drawing import (BOX_EDGES, FOOTPRINT, FRONT_DIAGONALS, NO_DATA_RGB,
                      NO_WEIGHT_RGB, add_depth_legend, class_palette,
                      clip_segments, depth_to_rgb, map_to_original_image,
                      project_box_edges, weight_to_rgb)
from .local_visualizer import (DEFAULT_BEV_RANGE, GT_RGB, DfMLocalVisualizer,
                               is_multi_frame_sample,
                               original_image_projection)

__all__ = [
    'BOX_EDGES', 'DEFAULT_BEV_RANGE', 'FOOTPRINT', 'FRONT_DIAGONALS', 'GT_RGB',
    'NO_DATA_RGB', 'NO_WEIGHT_RGB', 'DfMLocalVisualizer', 'add_depth_legend',
    'class_palette', 'clip_segments', 'depth_to_rgb', 'is_multi_frame_sample',
    'map_to_original_image', 'original_image_projection', 'project_box_edges',
    'weight_to_rgb'
]
