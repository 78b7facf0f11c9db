"""The DfM visualizer: 3D boxes on the image (with the ground truth and
each prediction's matched IoU / centre error), a bird's-eye view (with the
ground truth and the LiDAR points), the depth map (inverse-depth colours
and a colour bar in metres), its error against the LiDAR depth, the fusion
weight map (the paper's Fig. 5) and the per-frame panel of them all.

It is mmdet3d's ``Det3DLocalVisualizer`` (its matplotlib canvas and drawing
primitives, its vis backends) with box drawing that follows the pixel
convention of ``projects/DfM/docs/conventions.md``. mmdet3d's
``draw_proj_bboxes_3d`` is not used: it shifts the projected corners by one
pixel (``uv - 1``) and projects corners behind the camera, which mirrors
boxes that cross the image plane; here every edge is clipped to the near
plane before projection and to the image after it.

The canvas draws pixel ``(u, v)`` (centre at integer coordinates) over the
square ``[u, u + 1] x [v, v + 1]`` of the matplotlib axes, so points are
drawn at ``(u + 0.5, v + 0.5)``.

``add_datasample`` (what mmdet3d's ``Det3DVisualizationHook`` calls, e.g.
for ``tools/test.py --show-dir``) accepts DfM's multi-frame data samples,
whose ``cam2img`` is the per-frame list of augmented projections: the boxes
are drawn on the original current image that the hook loads from
``img_path``.
"""
from typing import Dict, List, Optional, Sequence, Tuple

import cv2
import mmcv
import numpy as np
import torch
from mmdet3d.registry import VISUALIZERS
from mmdet3d.structures import CameraInstance3DBoxes, Det3DDataSample
from mmdet3d.visualization import Det3DLocalVisualizer
from mmengine.dist import master_only
from mmengine.structures import InstanceData

from ..geometry import lift_pixel_matrix, points_to_depth_map, unproject_pixels
from .drawing import (BOX_EDGES, FOOTPRINT, FRONT_DIAGONALS,
                      add_depth_colorbar, add_error_colorbar, class_palette,
                      clip_segments, depth_to_rgb, dilate_sparse, error_to_rgb,
                      map_to_original_image, project_box_edges, put_text,
                      text_scale, weight_to_rgb)
from .matching import depth_abs_error, match_boxes
from .panel import compose_panel

#: Default bird's-eye-view extent ``(x_min, x_max, z_min, z_max)`` in metres
#: of the camera frame (x right, z forward): the KITTI detection range.
DEFAULT_BEV_RANGE = (-30.4, 30.4, 0.0, 59.6)
#: Default depth range of the depth colours (metres): the paper's KITTI
#: depth bins.
DEFAULT_DEPTH_RANGE = (2.0, 59.6)
#: Colour (RGB) of the ground-truth boxes (all classes).
GT_RGB = (60, 220, 60)
#: Colour (RGB) of the LiDAR points in the bird's-eye view.
LIDAR_RGB = (90, 90, 110)
#: Absolute depth errors are clipped here in the error picture (metres).
DEFAULT_MAX_DEPTH_ERROR = 5.0


def _as_points(points: Optional[np.ndarray],
               name: str) -> Optional[np.ndarray]:
    if points is None:
        return None
    array = np.asarray(points, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] < 3:
        raise ValueError(f'{name}: expected (P, 3+) points in the camera '
                         f'frame, got shape {array.shape}')
    return array[:, :3]


def match_tags(matches: Dict[str, np.ndarray]) -> List[str]:
    """``IoU 0.42 | 0.8 m`` (3D IoU and centre error) per matched
    prediction of :func:`match_boxes`, ``no GT`` for the others."""
    return [
        f'IoU {iou:.2f} | {error:.1f} m' if index >= 0 else 'no GT'
        for index, iou, error in zip(matches['gt_index'], matches['iou_3d'],
                                     matches['centre_error_m'])
    ]


def _as_camera_boxes(boxes, name: str) -> CameraInstance3DBoxes:
    if isinstance(boxes, CameraInstance3DBoxes):
        return boxes
    array = np.asarray(boxes, dtype=np.float32)
    if array.ndim != 2 or array.shape[1] != 7:
        raise ValueError(f'{name}: expected CameraInstance3DBoxes or an '
                         '(M, 7) array (x, y, z bottom centre, l, h, w, yaw '
                         f'in the camera frame), got shape {array.shape}')
    return CameraInstance3DBoxes(array.reshape(-1, 7))


def is_multi_frame_sample(metainfo: dict) -> bool:
    """Whether ``metainfo`` is a DfM multi-frame sample's: ``cam2img`` is
    the per-frame ``(N+1, 4, 4)`` list rather than one matrix."""
    cam2img = metainfo.get('cam2img')
    return cam2img is not None and np.asarray(cam2img).ndim == 3


def original_image_projection(metainfo: dict) -> np.ndarray:
    """Projection of the sample's camera frame onto the current frame's
    original image (before the pipeline's flip / resize / crop / pad).

    The pipeline's ``cam2img[0] = A @ cam2img_ori (@ M with a flip)``, with
    ``A`` the lift of ``img_aug_mat[0]`` (conventions, "Augmentation");
    boxes are in the sample's (mirrored when flipped) camera frame, so
    ``inv(A) @ cam2img[0]`` maps them to the original image's pixels.

    Args:
        metainfo: metainfo of a DfM data sample with ``cam2img`` (N+1 of
            ``(4, 4)``) and ``img_aug_mat`` (N+1 of ``(3, 3)``).

    Returns:
        ``(4, 4)`` float64 matrix.
    """
    for key, shape in (('cam2img', (4, 4)), ('img_aug_mat', (3, 3))):
        value = metainfo.get(key)
        array = None if value is None else np.asarray(value, np.float64)
        if array is None or array.ndim != 3 or array.shape[1:] != shape:
            raise ValueError(
                f'metainfo {key}: expected the per-frame list of {shape} '
                'matrices (current frame first) of the DfM pipeline, got '
                f'{None if array is None else array.shape}')
    cam2img = np.asarray(metainfo['cam2img'][0], dtype=np.float64)
    aug = np.asarray(metainfo['img_aug_mat'][0], dtype=np.float64)
    return np.linalg.solve(lift_pixel_matrix(aug), cam2img)


@VISUALIZERS.register_module()
class DfMLocalVisualizer(Det3DLocalVisualizer):
    """Visualizer of DfM predictions.

    Args:
        name (str): Instance name (mmengine's visualizers are named
            singletons).
        bev_range (tuple): ``(x_min, x_max, z_min, z_max)`` of the
            bird's-eye view, metres in the camera frame.
        bev_pixels_per_metre (float): Scale of the bird's-eye view.
        line_width (float): Box line width (pixels).
        depth_range (tuple): ``(min, max)`` metres of the depth colours of
            the panels that :meth:`add_datasample` writes.
        fusion_stride (int): Stride of ``pred_fusion_weight`` on the input
            image (the depth head's feature stride).
        save_panels (bool): :meth:`add_datasample` also writes the
            per-frame panel (:meth:`render_panel`) beside ``out_file`` as
            ``<stem>_panel.jpg`` (DfM samples with a depth map).
        panel_tile_width (int): Width of the image tiles of the panels.
        **kwargs: Passed to ``Det3DLocalVisualizer`` (``vis_backends``,
            ``save_dir``, ...).
    """

    def __init__(self,
                 name: str = 'dfm_visualizer',
                 bev_range: Sequence[float] = DEFAULT_BEV_RANGE,
                 bev_pixels_per_metre: float = 10.0,
                 line_width: float = 2.0,
                 depth_range: Sequence[float] = DEFAULT_DEPTH_RANGE,
                 fusion_stride: int = 4,
                 save_panels: bool = True,
                 panel_tile_width: int = 640,
                 **kwargs) -> None:
        super().__init__(name=name, line_width=line_width, **kwargs)
        if len(bev_range) != 4 or not (bev_range[0] < bev_range[1]
                                       and bev_range[2] < bev_range[3]):
            raise ValueError('bev_range: expected (x_min, x_max, z_min, '
                             f'z_max) with min < max, got {bev_range}')
        if not bev_pixels_per_metre > 0:
            raise ValueError('bev_pixels_per_metre must be positive, got '
                             f'{bev_pixels_per_metre}')
        self.bev_range = tuple(float(v) for v in bev_range)
        self.bev_pixels_per_metre = float(bev_pixels_per_metre)
        if len(depth_range) != 2 or not 0 < depth_range[0] < depth_range[1]:
            raise ValueError('depth_range: expected (min, max) with 0 < min '
                             f'< max, got {depth_range}')
        self.depth_range = (float(depth_range[0]), float(depth_range[1]))
        self.fusion_stride = int(fusion_stride)
        self.save_panels = bool(save_panels)
        self.panel_tile_width = int(panel_tile_width)

    def _colors(self, labels: np.ndarray,
                num_classes: int) -> List[Tuple[int, int, int]]:
        palette = class_palette(
            max(num_classes,
                int(labels.max(initial=0)) + 1))
        return [palette[int(label)] for label in labels]

    def _draw_segments(self, segments: np.ndarray, colors: list,
                       line_width: float) -> None:
        if len(segments) == 0:
            return
        # segments are clipped to the pixel area; the clip here only absorbs
        # rounding at the far borders (the canvas refuses x == width)
        self.draw_lines(
            np.clip(segments[..., 0] + 0.5, 0, self.width - 1e-3),
            np.clip(segments[..., 1] + 0.5, 0, self.height - 1e-3),
            colors=colors,
            line_widths=line_width)

    def draw_camera_boxes_3d(self,
                             bboxes_3d: CameraInstance3DBoxes,
                             cam2img: np.ndarray,
                             labels: np.ndarray,
                             scores: Optional[np.ndarray] = None,
                             class_names: Sequence[str] = (),
                             tags: Optional[Sequence[str]] = None,
                             color: Optional[Tuple[int, int, int]] = None,
                             with_text: bool = True) -> None:
        """Draw 3D boxes (edges and front-face diagonals) projected on the
        image set with ``set_image``, with a ``class score`` tag.

        Args:
            bboxes_3d: ``(M, 7)`` camera boxes.
            cam2img: ``(4, 4)`` projection of the image.
            labels: ``(M,)`` class indices.
            scores: ``(M,)`` or None.
            class_names: names of the class indices.
            tags: ``(M,)`` texts appended to the tags (e.g. the matched
                IoU), or None.
            color: one RGB colour for all boxes (e.g. :data:`GT_RGB`);
                default: the class colours.
            with_text: draw the tags.
        """
        bboxes_3d = _as_camera_boxes(bboxes_3d, 'bboxes_3d')
        labels = np.asarray(labels, dtype=np.int64).reshape(-1)
        if len(labels) != len(bboxes_3d):
            raise ValueError(f'labels: {len(labels)} for {len(bboxes_3d)} '
                             'boxes')
        if len(bboxes_3d) == 0:
            return
        img_hw = (self.height, self.width)
        corners = bboxes_3d.corners.numpy()
        colors = self._colors(
            labels,
            len(class_names)) if color is None else [color] * len(labels)
        if tags is not None and len(tags) != len(labels):
            raise ValueError(f'tags: {len(tags)} for {len(labels)} boxes')
        diagonals, diagonal_owner = project_box_edges(corners, cam2img, img_hw,
                                                      FRONT_DIAGONALS)
        self._draw_segments(diagonals, [colors[i] for i in diagonal_owner],
                            max(self.line_width / 2, 1))
        segments, owner = project_box_edges(corners, cam2img, img_hw,
                                            BOX_EDGES)
        self._draw_segments(segments, [colors[i] for i in owner],
                            self.line_width)
        texts, positions, text_colors = [], [], []
        for box in (np.unique(owner) if with_text else []):
            points = segments[owner == box].reshape(-1, 2)
            name = (
                class_names[labels[box]]
                if labels[box] < len(class_names) else str(labels[box]))
            text = name if scores is None else (
                f'{name} {float(scores[box]):.2f}')
            texts.append(text if tags is None else f'{text} | {tags[box]}')
            positions.append(points.min(axis=0) + 0.5)
            text_colors.append(colors[box])
        if texts:
            self.draw_texts(
                texts,
                np.array(positions),
                colors=(255, 255, 255),
                font_sizes=max(int(self._default_font_size * 0.8), 8),
                vertical_alignments='bottom',
                bboxes=[
                    dict(
                        facecolor=np.array(c) / 255,
                        alpha=0.7,
                        pad=0.5,
                        edgecolor='none') for c in text_colors
                ])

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
        foot = corners[:, FOOTPRINT][..., [0, 2]]  # (M, 4, 2) x, z
        centre = foot.mean(axis=1)
        front = corners[:, [4, 5]][..., [0, 2]].mean(axis=1)
        ring = np.stack([foot, np.roll(foot, -1, axis=1)], 2)  # (M, 4, 2, 2)
        heading = np.stack([centre, front], 1)[:, None]  # (M, 1, 2, 2)
        segments = np.concatenate([ring, heading], 1)
        owner = np.repeat(np.arange(len(corners)), segments.shape[1])
        pixels = self.bev_pixels(segments.reshape(-1, 2, 2))
        height, width = self.bev_canvas_shape()
        clipped, keep = clip_segments(pixels, (-0.5, width - 0.5),
                                      (-0.5, height - 0.5))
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
        points = _as_points(lidar_points_cam, 'lidar_points_cam')
        if points is not None and len(points):
            cols, rows = np.floor(self.bev_pixels(points[:, [0, 2]]) +
                                  0.5).astype(np.int64).T
            inside = (cols >= 0) & (cols < width) & (rows >= 0) & (
                rows < height)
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
        segments, _ = clip_segments(
            self.bev_pixels(np.concatenate(rings)), (-0.5, width - 0.5),
            (-0.5, height - 0.5))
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
            segments, _ = clip_segments(
                self.bev_pixels(np.array(rays)), (-0.5, width - 0.5),
                (-0.5, height - 0.5))
            self._draw_segments(segments, [(120, 120, 120)] * len(segments), 1)
        if gt_bboxes_3d is not None:
            gt = _as_camera_boxes(gt_bboxes_3d, 'gt_bboxes_3d')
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
        bboxes_3d = _as_camera_boxes(bboxes_3d, 'bboxes_3d')
        if len(bboxes_3d):
            labels = np.asarray(labels, dtype=np.int64).reshape(-1)
            colors = self._colors(labels, len(class_names))
            corners = bboxes_3d.corners.numpy()
            segments, owner = self._bev_segments(corners)
            self._draw_segments(segments, [colors[i] for i in owner],
                                self.line_width)
            if tags is not None:
                if len(tags) != len(bboxes_3d):
                    raise ValueError(f'tags: {len(tags)} for '
                                     f'{len(bboxes_3d)} boxes')
                centres = self.bev_pixels(
                    corners[:, FOOTPRINT][..., [0, 2]].mean(axis=1))
                shown = (centres[:, 0] >= 0) & (centres[:, 0] < width) & (
                    centres[:, 1] >= 0) & (
                        centres[:, 1] < height)
                if shown.any():
                    self.draw_texts(
                        [t for t, ok in zip(tags, shown) if ok],
                        np.minimum(centres[shown] + [8.0, 0.5],
                                   [width - 1.0, height - 1.0]),
                        colors=[c for c, ok in zip(colors, shown) if ok],
                        font_sizes=9,
                        vertical_alignments='center')
        return self.get_image()

    def _current_image(self, data_input: dict, metainfo: dict) -> np.ndarray:
        """The original current image of ``data_input['img']`` (the hook's
        image loaded from ``img_path``; a list of frames: the first)."""
        image = data_input.get('img')
        if isinstance(image, (list, tuple)) and len(image):
            image = image[0]
        ori_shape = tuple(metainfo.get('ori_shape', ()))[:2]
        if not (isinstance(image, np.ndarray) and image.ndim == 3
                and image.shape[2] == 3 and image.shape[:2] == ori_shape):
            got = getattr(image, 'shape', type(image).__name__)
            raise ValueError(
                "data_input['img']: expected the original current image, "
                f'an (H, W, 3) RGB array of ori_shape {ori_shape} (the '
                f'file at img_path), got {got}')
        return image

    def _draw_boxes_panel(self, image: np.ndarray, instances: InstanceData,
                          cam2img: np.ndarray, class_names: Sequence[str],
                          with_scores: bool) -> np.ndarray:
        """``image`` with the camera boxes of ``instances`` drawn."""
        self.set_image(image)
        if len(instances):
            boxes = CameraInstance3DBoxes(
                instances.bboxes_3d.tensor.detach().cpu())
            scores = instances.scores_3d.detach().cpu().numpy(
            ) if with_scores else None
            self.draw_camera_boxes_3d(
                boxes, cam2img,
                instances.labels_3d.detach().cpu().numpy(), scores,
                class_names)
        return self.get_image()

    @master_only
    def add_datasample(self,
                       name: str,
                       data_input: dict,
                       data_sample: Optional[Det3DDataSample] = None,
                       draw_gt: bool = True,
                       draw_pred: bool = True,
                       show: bool = False,
                       wait_time: float = 0,
                       out_file: Optional[str] = None,
                       o3d_save_path: Optional[str] = None,
                       vis_task: str = 'mono_det',
                       pred_score_thr: float = 0.3,
                       step: int = 0,
                       show_pcd_rgb: bool = False) -> None:
        """Draw a data sample and save it to ``out_file`` or the backends
        (``Det3DLocalVisualizer.add_datasample``'s interface and behaviour).

        DfM multi-frame samples (see :func:`is_multi_frame_sample`) with
        ``vis_task='mono_det'`` are drawn on the original current image
        ``data_input['img']`` with :func:`original_image_projection`: the
        predicted boxes with a score above ``pred_score_thr`` and, with
        ``draw_gt``, the ground-truth boxes in a panel on the left. The
        picture is written even when no box passes the threshold. Other
        samples, and DfM samples with ``vis_task='lidar_det'``, go to
        mmdet3d's implementation.

        Raises:
            ValueError: for a DfM sample with another ``vis_task`` (its
                drawing reads one ``cam2img``), or without the original
                current image in ``data_input['img']``.
        """
        metainfo = {} if data_sample is None else data_sample.metainfo
        if not is_multi_frame_sample(metainfo) or vis_task in ('lidar_det',
                                                               'lidar_seg'):
            super().add_datasample(
                name,
                data_input,
                data_sample=data_sample,
                draw_gt=draw_gt,
                draw_pred=draw_pred,
                show=show,
                wait_time=wait_time,
                out_file=out_file,
                o3d_save_path=o3d_save_path,
                vis_task=vis_task,
                pred_score_thr=pred_score_thr,
                step=step,
                show_pcd_rgb=show_pcd_rgb)
            return
        if vis_task != 'mono_det':
            raise ValueError(
                f'DfMLocalVisualizer: vis_task {vis_task!r} is not '
                'supported for DfM multi-frame samples; use \'mono_det\' '
                '(boxes on the current image) or \'lidar_det\'')
        image = self._current_image(data_input, metainfo)
        cam2img = original_image_projection(metainfo)
        class_names = list((self.dataset_meta or {}).get('classes') or ())
        panels = []
        gt = data_sample.get('gt_instances_3d')
        if draw_gt and gt is not None and 'bboxes_3d' in gt:
            panels.append(
                self._draw_boxes_panel(image, gt, cam2img, class_names, False))
        pred = data_sample.get('pred_instances_3d')
        if draw_pred and pred is not None and 'bboxes_3d' in pred:
            pred = pred[pred.scores_3d > pred_score_thr]
            panels.append(
                self._draw_boxes_panel(image, pred, cam2img, class_names,
                                       True))
        drawn = np.concatenate(panels, axis=1) if panels else image
        if show:
            self.show(
                drawn_img_3d=drawn,
                win_name=name,
                wait_time=wait_time,
                vis_task=vis_task)
        if out_file is not None:
            if not out_file.endswith(('.png', '.jpg')):
                out_file = f'{out_file}.png'
            mmcv.imwrite(drawn[..., ::-1], out_file)
            if self.save_panels and 'pred_depth_map' in data_sample and \
                    not metainfo.get('flip', False):
                panel = self._sample_panel(image, data_sample, cam2img,
                                           class_names, pred_score_thr)
                stem = out_file.rsplit('.', 1)[0]
                mmcv.imwrite(panel[..., ::-1], f'{stem}_panel.jpg')
        else:
            self.add_image(name, drawn, step)

    def _sample_panel(self, image: np.ndarray, data_sample: Det3DDataSample,
                      cam2img: np.ndarray, class_names: Sequence[str],
                      pred_score_thr: float) -> np.ndarray:
        """The panel of a DfM test sample: its ground truth (the
        ``eval_ann_info`` boxes of a test pipeline, else
        ``gt_instances_3d``) and the LiDAR points of its ``gt_depth_map``
        (back-projected with the sample's ``cam2img``), when present."""
        gt = None
        eval_ann = data_sample.get('eval_ann_info') or {}
        if eval_ann.get('gt_bboxes_3d') is not None:
            gt = eval_ann['gt_bboxes_3d']
        elif 'gt_instances_3d' in data_sample and \
                'bboxes_3d' in data_sample.gt_instances_3d:
            gt = data_sample.gt_instances_3d.bboxes_3d
        if gt is not None and not isinstance(gt, CameraInstance3DBoxes):
            gt = None  # LiDAR-frame boxes: not drawn on the camera pictures
        points = None
        if 'gt_depth_map' in data_sample:
            depth_map = data_sample.gt_depth_map.detach().cpu()
            rows, cols = torch.nonzero(depth_map > 0, as_tuple=True)
            uv = torch.stack([cols, rows], -1).double()
            sample_cam2img = torch.as_tensor(
                np.asarray(data_sample.metainfo['cam2img'][0], np.float64))
            points = unproject_pixels(uv, depth_map[rows, cols].double(),
                                      sample_cam2img).numpy()
        pictures = self.render(
            image,
            data_sample,
            class_names,
            cam2img,
            self.depth_range,
            pred_score_thr=pred_score_thr,
            gt_bboxes_3d=gt,
            fusion_stride=self.fusion_stride,
            lidar_points_cam=points)
        return self.render_panel(pictures, self.panel_tile_width)

    def evaluate(self,
                 data_sample,
                 cam2img: np.ndarray,
                 ori_hw: Tuple[int, int],
                 gt_bboxes_3d: Optional[CameraInstance3DBoxes] = None,
                 lidar_points_cam: Optional[np.ndarray] = None,
                 pred_score_thr: Optional[float] = None) -> Dict:
        """How far the prediction is from the ground truth and the LiDAR.

        Args:
            data_sample (Det3DDataSample): prediction of ``DfMDetector``
                (``pred_instances_3d``, ``pred_depth_map``) with the
                pipeline's ``img_aug_mat``.
            cam2img: ``(4, 4)`` projection of the original image.
            ori_hw: ``(H, W)`` of the original image.
            gt_bboxes_3d: ``(G, 7)`` ground-truth camera boxes, or None.
            lidar_points_cam: ``(P, 3)`` LiDAR points in the camera frame,
                or None.
            pred_score_thr: only the predictions with at least this score
                (None: all).

        Returns:
            dict: ``keep`` ``(M,)`` bool (the predictions evaluated),
            ``matches`` (:func:`match_boxes` of the kept predictions, or
            None without ground truth) and ``depth_error``
            (:func:`depth_abs_error` on the original image, or None without
            LiDAR).
        """
        pred = data_sample.pred_instances_3d
        scores = pred.scores_3d.detach().cpu().numpy()
        keep = np.ones(len(scores), dtype=bool) if pred_score_thr is None \
            else scores >= pred_score_thr
        matches = None
        if gt_bboxes_3d is not None:
            boxes = CameraInstance3DBoxes(
                pred.bboxes_3d.tensor.detach().cpu()[torch.from_numpy(keep)])
            matches = match_boxes(
                boxes, scores[keep],
                _as_camera_boxes(gt_bboxes_3d, 'gt_bboxes_3d'))
        depth_error = None
        points = _as_points(lidar_points_cam, 'lidar_points_cam')
        if points is not None and 'pred_depth_map' in data_sample:
            aug = np.asarray(
                data_sample.metainfo['img_aug_mat'][0], dtype=np.float64)
            depth, valid = map_to_original_image(
                data_sample.pred_depth_map.cpu().numpy(), aug, ori_hw)
            lidar_depth = points_to_depth_map(points, cam2img, ori_hw)
            depth_error = depth_abs_error(depth, valid, lidar_depth)
        return dict(keep=keep, matches=matches, depth_error=depth_error)

    def render(
        self,
        image: np.ndarray,
        data_sample,
        class_names: Sequence[str],
        cam2img: np.ndarray,
        depth_range: Tuple[float, float],
        pred_score_thr: float = 0.3,
        gt_bboxes_3d: Optional[CameraInstance3DBoxes] = None,
        fusion_stride: int = 4,
        lidar_points_cam: Optional[np.ndarray] = None,
        max_depth_error: float = DEFAULT_MAX_DEPTH_ERROR
    ) -> Dict[str, np.ndarray]:
        """All the pictures of one DfM prediction, in the original image
        geometry.

        Args:
            image: ``(H, W, 3)`` uint8 RGB original current image.
            data_sample (Det3DDataSample): prediction of ``DfMDetector``
                (``pred_instances_3d``, ``pred_depth_map``, optionally
                ``pred_fusion_weight``) with the pipeline's metainfo
                (``img_aug_mat``, ``flip``).
            class_names: names of the label indices.
            cam2img: ``(4, 4)`` projection of the original image.
            depth_range: ``(min, max)`` depth of the colour map (metres).
            pred_score_thr: boxes with lower scores are not drawn.
            gt_bboxes_3d: ``(G, 7)`` ground-truth camera boxes: drawn in
                green on the image and in the bird's-eye view, and each
                drawn prediction tagged with its matched IoU and centre
                error (:func:`match_boxes`).
            fusion_stride: stride of ``pred_fusion_weight`` on the input
                image (the depth head's feature stride).
            lidar_points_cam: ``(P, 3)`` LiDAR points in the camera frame:
                drawn in the bird's-eye view, and the depth error picture.
            max_depth_error: clip of the error colours (metres).

        Returns:
            dict: ``boxes`` ``(H, W, 3)`` (3D boxes on the image), ``bev``
            (see :meth:`draw_bev`), ``depth`` ``(H, W, 3)`` (inverse depth,
            near = bright, grey where nothing was predicted, with a
            labelled colour bar in metres), with LiDAR ``error`` ``(H, W,
            3)`` (``|depth - LiDAR depth|`` on the LiDAR pixels, clipped,
            over the dimmed image, with the frame's median printed) and, for
            fused models, ``fusion`` ``(2H, W, 3)``: the stereo weight
            (white = 1, matching; black = 0, monocular; dark red = not
            predicted) above the image, as in the paper's Fig. 5. All uint8
            RGB.
        """
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f'image: expected (H, W, 3) RGB, got '
                             f'{image.shape}')
        meta = data_sample.metainfo
        if meta.get('flip', False):
            raise ValueError('render: the prediction is of a flipped input; '
                             'the pictures are drawn in the original image')
        ori_hw = image.shape[:2]
        aug = np.asarray(meta['img_aug_mat'][0], dtype=np.float64)
        points = _as_points(lidar_points_cam, 'lidar_points_cam')
        gt = None if gt_bboxes_3d is None else _as_camera_boxes(
            gt_bboxes_3d, 'gt_bboxes_3d')
        stats = self.evaluate(data_sample, cam2img, ori_hw, gt, points,
                              pred_score_thr)
        keep = stats['keep']
        pred: InstanceData = data_sample.pred_instances_3d
        boxes = CameraInstance3DBoxes(
            pred.bboxes_3d.tensor.detach().cpu()[torch.from_numpy(keep)])
        labels = pred.labels_3d.cpu().numpy()[keep]
        scores = pred.scores_3d.cpu().numpy()[keep]
        tags = None if stats['matches'] is None else match_tags(
            stats['matches'])

        self.set_image(image)
        if gt is not None:
            self.draw_camera_boxes_3d(
                gt,
                cam2img,
                np.zeros(len(gt), np.int64),
                color=GT_RGB,
                with_text=False)
        self.draw_camera_boxes_3d(boxes, cam2img, labels, scores, class_names,
                                  tags)
        if gt is not None:
            font_size = int(np.clip(ori_hw[0] // 30, 5, 12))
            self.draw_texts(['prediction (class colours)', 'ground truth'],
                            np.array([[6.0, 6.0], [6.0,
                                                   6.0 + 1.8 * font_size]]),
                            colors=[(255, 255, 255), GT_RGB],
                            font_sizes=font_size,
                            bboxes=dict(
                                facecolor='black',
                                alpha=0.6,
                                pad=1.0,
                                edgecolor='none'))
        out = dict(boxes=self.get_image())
        out['bev'] = self.draw_bev(boxes, labels, cam2img, ori_hw[1], gt,
                                   class_names, points, tags)
        depth = data_sample.pred_depth_map.cpu().numpy()
        depth, valid = map_to_original_image(depth, aug, ori_hw)
        out['depth'] = add_depth_colorbar(
            depth_to_rgb(depth, valid, depth_range), depth_range)[0]
        if stats['depth_error'] is not None:
            out['error'] = self.draw_depth_error(image, stats['depth_error'],
                                                 max_depth_error)
        if 'pred_fusion_weight' in data_sample:
            weight, valid = map_to_original_image(
                data_sample.pred_fusion_weight.cpu().numpy(),
                aug,
                ori_hw,
                stride=fusion_stride,
                valid_hw=tuple(data_sample.pred_depth_map.shape))
            out['fusion'] = np.concatenate(
                [weight_to_rgb(weight, valid), image], axis=0)
        return out

    @staticmethod
    def draw_depth_error(image: np.ndarray, depth_error: Dict,
                         max_depth_error: float) -> np.ndarray:
        """The depth-error picture: ``|depth - LiDAR depth|`` of
        :func:`depth_abs_error` on its LiDAR pixels (each spread to its 3x3
        or larger neighbourhood, the largest error winning, so they stay
        visible when shrunk), clipped at ``max_depth_error``, over the
        dimmed grey image, with a colour bar and the frame's median error.

        Returns:
            ``(H, W, 3)`` uint8 RGB.
        """
        height, width = image.shape[:2]
        gray = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
        background = np.repeat(
            np.round(gray * 0.35).astype(np.uint8)[..., None], 3, axis=2)
        error, valid = dilate_sparse(depth_error['error'],
                                     depth_error['valid'],
                                     max(1, int(round(width / 800))))
        picture = error_to_rgb(error, valid, max_depth_error, background)
        picture = add_error_colorbar(picture, max_depth_error)[0]
        scale = text_scale(height) * 1.2
        if depth_error['num_pixels']:
            text = (f'median {depth_error["median_m"]:.2f} m '
                    f'({depth_error["num_pixels"]} LiDAR px)')
        else:
            text = 'no LiDAR point on a predicted pixel'
        (text_w, text_h), baseline = cv2.getTextSize(text,
                                                     cv2.FONT_HERSHEY_SIMPLEX,
                                                     scale, 1)
        picture[:text_h + baseline + 12, :text_w + 16] = (24, 24, 24)
        put_text(picture, text, (8, text_h + 6), scale, (255, 255, 255))
        return picture

    def render_panel(self,
                     pictures: Dict[str, np.ndarray],
                     tile_width: int = 640) -> np.ndarray:
        """The per-frame panel (:func:`compose_panel`) of the pictures of
        :meth:`render`.

        Returns:
            ``(H_p, W_p, 3)`` uint8 RGB.
        """
        fusion = pictures.get('fusion')
        height = pictures['boxes'].shape[0]
        return compose_panel(
            pictures['boxes'],
            pictures['bev'],
            pictures['depth'],
            pictures.get('error'),
            None if fusion is None else fusion[:height],
            tile_width=tile_width)
