"""The DfM visualizer: 3D boxes on the image (with the ground truth and
each prediction's matched IoU / centre error), a bird's-eye view (with the
ground truth and the LiDAR points, :mod:`.bev`), the depth map
(inverse-depth colours and a colour bar in metres), its error against the
LiDAR depth, the fusion weight map (the paper's Fig. 5; these three in
:mod:`.depth_pictures`) and the per-frame panel of them all
(:mod:`.panel`).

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
for ``tools/test.py --show-dir``) accepts DfM's multi-frame data samples
(:mod:`.show_dir`).
"""
from typing import Dict, Optional, Sequence, Tuple

import numpy as np
from mmdet3d.registry import VISUALIZERS
from mmdet3d.structures import CameraInstance3DBoxes
from mmdet3d.visualization import Det3DLocalVisualizer
from mmengine.structures import InstanceData

from ..geometry import points_to_depth_map
from .bev import DEFAULT_BEV_RANGE, BirdsEyeViewMixin
from .colors import GT_RGB, class_colors
from .depth_pictures import (DEFAULT_DEPTH_RANGE, DEFAULT_MAX_DEPTH_ERROR,
                             depth_error_picture, depth_picture,
                             fusion_picture, original_depth)
from .image_geometry import BOX_EDGES, FRONT_DIAGONALS, project_box_edges
from .inputs import as_camera_boxes, as_points, camera_boxes_of, check_tags
from .matching import depth_abs_error, match_boxes, match_tags
from .panel import compose_panel
from .show_dir import ShowDirMixin


@VISUALIZERS.register_module()
class DfMLocalVisualizer(ShowDirMixin, BirdsEyeViewMixin,
                         Det3DLocalVisualizer):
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

    def _draw_segments(self, segments: np.ndarray, colors: list,
                       line_width: float) -> None:
        """Draw ``(K, 2, 2)`` pixel segments (already clipped to the
        canvas) on the canvas, one colour each."""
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
        bboxes_3d = as_camera_boxes(bboxes_3d, 'bboxes_3d')
        labels = np.asarray(labels, dtype=np.int64).reshape(-1)
        if len(labels) != len(bboxes_3d):
            raise ValueError(f'labels: {len(labels)} for {len(bboxes_3d)} '
                             'boxes')
        if len(bboxes_3d) == 0:
            return
        img_hw = (self.height, self.width)
        corners = bboxes_3d.corners.numpy()
        colors = class_colors(
            labels,
            len(class_names)) if color is None else [color] * len(labels)
        check_tags(tags, len(labels))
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
            matches = match_boxes(
                camera_boxes_of(pred, keep), scores[keep],
                as_camera_boxes(gt_bboxes_3d, 'gt_bboxes_3d'))
        depth_error = None
        points = as_points(lidar_points_cam, 'lidar_points_cam')
        if points is not None and 'pred_depth_map' in data_sample:
            depth, valid = original_depth(data_sample, ori_hw)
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
        points = as_points(lidar_points_cam, 'lidar_points_cam')
        gt = None if gt_bboxes_3d is None else as_camera_boxes(
            gt_bboxes_3d, 'gt_bboxes_3d')
        stats = self.evaluate(data_sample, cam2img, ori_hw, gt, points,
                              pred_score_thr)
        keep = stats['keep']
        pred: InstanceData = data_sample.pred_instances_3d
        boxes = camera_boxes_of(pred, keep)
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
        out['depth'] = depth_picture(*original_depth(data_sample, ori_hw),
                                     depth_range)
        if stats['depth_error'] is not None:
            out['error'] = self.draw_depth_error(image, stats['depth_error'],
                                                 max_depth_error)
        if 'pred_fusion_weight' in data_sample:
            out['fusion'] = fusion_picture(image, data_sample, fusion_stride)
        return out

    #: The depth-error picture (:func:`depth_error_picture`).
    draw_depth_error = staticmethod(depth_error_picture)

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
