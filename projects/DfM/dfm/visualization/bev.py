"""The bird's-eye view of a DfM prediction: LiDAR points, range rings,
the camera's field of view, the ground-truth and predicted footprints
with heading ticks, and a legend, drawn on the visualizer's canvas.

The view looks down on the camera frame's ``x``-``z`` plane (x to the
right, z forward, up the picture) over ``bev_range``.
"""
from typing import Optional, Sequence, Tuple

import numpy as np
from mmdet3d.structures import CameraInstance3DBoxes

from .colors import GT_RGB, class_colors
from .image_geometry import FOOTPRINT, clip_to_image
from .inputs import as_camera_boxes, as_points, check_tags

#: Default bird's-eye-view extent ``(x_min, x_max, z_min, z_max)`` in metres
#: of the camera frame (x right, z forward): the KITTI detection range.
DEFAULT_BEV_RANGE = (-30.4, 30.4, 0.0, 59.6)
#: Colour (RGB) of the LiDAR points in the bird's-eye view.
LIDAR_RGB = (90, 90, 110)


def footprints_xz(corners: np.ndarray) -> np.ndarray:
    """``(M, 4, 2)`` camera ``(x, z)`` of the footprint corners
    (:data:`FOOTPRINT` order) of boxes with ``(M, 8, 3)`` ``corners``."""
    return corners[:, FOOTPRINT][..., [0, 2]]


def _inside(cols: np.ndarray, rows: np.ndarray, width: int,
            height: int) -> np.ndarray:
    """Whether pixel coordinates ``(cols, rows)`` fall on a ``height x
    width`` canvas."""
    return (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)


class BirdsEyeViewMixin:
    """The bird's-eye view of :class:`DfMLocalVisualizer`.

    Mixed into a ``Det3DLocalVisualizer`` with ``bev_range``,
    ``bev_pixels_per_metre``, ``line_width`` and ``_draw_segments``; it
    draws on that visualizer's canvas (``set_image``, ``draw_texts``,
    ``get_image``).
    """

    def bev_canvas_shape(self) -> Tuple[int, int]:
        """``(height, width)`` of the bird's-eye-view image."""
        x_min, x_max, z_min, z_max = self.bev_range
        scale = self.bev_pixels_per_metre
        return (int(round(
            (z_max - z_min) * scale)), int(round((x_max - x_min) * scale)))

    def bev_pixels(self, xz: np.ndarray) -> np.ndarray:
        """Camera ``(x, z)`` metres -> bird's-eye-view pixels ``(col,
        row)`` (x to the right, z up)."""
        x_min, _, _, z_max = self.bev_range
        scale = self.bev_pixels_per_metre
        xz = np.asarray(xz, dtype=np.float64)
        return np.stack([(xz[..., 0] - x_min) * scale - 0.5,
                         (z_max - xz[..., 1]) * scale - 0.5], -1)

    def _bev_segments(self,
                      corners: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Footprint edges and heading ticks of boxes, in BEV pixels,
        clipped to the canvas."""
        foot = footprints_xz(corners)  # (M, 4, 2) x, z
        centre = foot.mean(axis=1)
        front = corners[:, [4, 5]][..., [0, 2]].mean(axis=1)
        ring = np.stack([foot, np.roll(foot, -1, axis=1)], 2)  # (M, 4, 2, 2)
        heading = np.stack([centre, front], 1)[:, None]  # (M, 1, 2, 2)
        segments = np.concatenate([ring, heading], 1)
        owner = np.repeat(np.arange(len(corners)), segments.shape[1])
        pixels = self.bev_pixels(segments.reshape(-1, 2, 2))
        clipped, keep = clip_to_image(pixels, self.bev_canvas_shape())
        return clipped, owner[keep]

    def draw_bev(self,
                 bboxes_3d: CameraInstance3DBoxes,
                 labels: np.ndarray,
                 cam2img: Optional[np.ndarray] = None,
                 img_width: Optional[int] = None,
                 gt_bboxes_3d: Optional[CameraInstance3DBoxes] = None,
                 class_names: Sequence[str] = (),
                 lidar_points_cam: Optional[np.ndarray] = None,
                 tags: Optional[Sequence[str]] = None) -> np.ndarray:
        """Bird's-eye view: LiDAR points (one pixel each), 10 m range
        rings, the camera's horizontal field of view (from ``cam2img`` and
        ``img_width``), ground-truth footprints (green) and predicted
        footprints with heading ticks (class colours), and a legend.

        Args:
            bboxes_3d: ``(M, 7)`` predicted camera boxes.
            labels: ``(M,)`` their class indices.
            cam2img: ``(4, 4)`` projection of the image, for the field of
                view.
            img_width: width of that image.
            gt_bboxes_3d: ``(G, 7)`` ground-truth camera boxes.
            class_names: names of the class indices.
            lidar_points_cam: ``(P, 3)`` LiDAR points in the camera frame.
            tags: ``(M,)`` texts written beside the predicted boxes (e.g.
                their matched IoU and centre error).

        Returns:
            ``(H_bev, W_bev, 3)`` uint8 RGB (see :meth:`bev_canvas_shape`).
        """
        height, width = self.bev_canvas_shape()
        canvas = np.full((height, width, 3), 255, dtype=np.uint8)
        points = as_points(lidar_points_cam, 'lidar_points_cam')
        if points is not None and len(points):
            cols, rows = np.floor(self.bev_pixels(points[:, [0, 2]]) +
                                  0.5).astype(np.int64).T
            inside = _inside(cols, rows, width, height)
            canvas[rows[inside], cols[inside]] = LIDAR_RGB
        self.set_image(canvas)
        x_min, x_max, z_min, z_max = self.bev_range
        angles = np.linspace(0, np.pi, 91)
        rings = []
        for radius in np.arange(
                10.0,
                np.hypot(max(abs(x_min), abs(x_max)), z_max) + 1e-6, 10.0):
            arc = np.stack([radius * np.cos(angles), radius * np.sin(angles)],
                           -1)
            rings.append(np.stack([arc[:-1], arc[1:]], 1))
        segments, _ = clip_to_image(
            self.bev_pixels(np.concatenate(rings)), (height, width))
        self._draw_segments(segments, [(200, 200, 200)] * len(segments), 1)
        if cam2img is not None and img_width is not None:
            mat = np.asarray(cam2img, dtype=np.float64)
            reach = np.hypot(x_max - x_min, z_max - z_min)
            rays = []
            for u in (-0.5, img_width - 0.5):
                # x / z of the viewing ray through column u
                slope = (u - mat[0, 2]) / mat[0, 0]
                scale = reach / np.hypot(slope, 1.0)
                rays.append([[0.0, 0.0], [slope * scale, scale]])
            segments, _ = clip_to_image(
                self.bev_pixels(np.array(rays)), (height, width))
            self._draw_segments(segments, [(120, 120, 120)] * len(segments), 1)
        if gt_bboxes_3d is not None:
            gt = as_camera_boxes(gt_bboxes_3d, 'gt_bboxes_3d')
            if len(gt):
                segments, _ = self._bev_segments(gt.corners.numpy())
                self._draw_segments(segments, [GT_RGB] * len(segments),
                                    self.line_width + 1)
        legend = ['range rings every 10 m', 'prediction (class colours)']
        legend_colors = [(90, 90, 90), (40, 40, 40)]
        if gt_bboxes_3d is not None:
            legend.append('ground truth')
            legend_colors.append(GT_RGB)
        if points is not None:
            legend.append('LiDAR points')
            legend_colors.append(LIDAR_RGB)
        self.draw_texts(
            legend,
            np.array([[8.0, 8.0 + 18.0 * i] for i in range(len(legend))]),
            colors=legend_colors,
            font_sizes=11)
        bboxes_3d = as_camera_boxes(bboxes_3d, 'bboxes_3d')
        if len(bboxes_3d):
            labels = np.asarray(labels, dtype=np.int64).reshape(-1)
            colors = class_colors(labels, len(class_names))
            corners = bboxes_3d.corners.numpy()
            segments, owner = self._bev_segments(corners)
            self._draw_segments(segments, [colors[i] for i in owner],
                                self.line_width)
            if tags is not None:
                check_tags(tags, len(bboxes_3d))
                centres = self.bev_pixels(footprints_xz(corners).mean(axis=1))
                shown = _inside(centres[:, 0], centres[:, 1], width, height)
                if shown.any():
                    self.draw_texts(
                        [t for t, ok in zip(tags, shown) if ok],
                        np.minimum(centres[shown] + [8.0, 0.5],
                                   [width - 1.0, height - 1.0]),
                        colors=[c for c, ok in zip(colors, shown) if ok],
                        font_sizes=9,
                        vertical_alignments='center')
        return self.get_image()
