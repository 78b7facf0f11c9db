"""What ``tools/test.py --show-dir`` writes for DfM samples:
mmdet3d's ``Det3DVisualizationHook`` calls the visualizer's
``add_datasample``, which, for DfM's multi-frame data samples (whose
``cam2img`` is the per-frame list of augmented projections), draws the
boxes on the original current image that the hook loads from
``img_path`` and writes the per-frame panel beside it.
"""
from typing import Optional, Sequence

import mmcv
import numpy as np
import torch
from mmdet3d.structures import CameraInstance3DBoxes, Det3DDataSample
from mmengine.dist import master_only
from mmengine.structures import InstanceData

from ..geometry import unproject_pixels
from .inputs import (camera_boxes_of, is_multi_frame_sample,
                     original_image_projection)


class ShowDirMixin:
    """``add_datasample`` of :class:`DfMLocalVisualizer` for DfM samples.

    Mixed into a ``Det3DLocalVisualizer`` (before it, so other samples go
    to its ``add_datasample``) with ``draw_camera_boxes_3d``, ``render``,
    ``render_panel``, ``depth_range``, ``fusion_stride``, ``save_panels``
    and ``panel_tile_width``.
    """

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
            boxes = camera_boxes_of(instances)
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
