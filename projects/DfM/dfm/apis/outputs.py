"""Result formats of the DfM inferencer: KITTI result lines and a JSON
dictionary of the boxes.

Boxes are ``CameraInstance3DBoxes`` in the camera frame of the input image
(``projects/DfM/docs/conventions.md``): ``(x, y, z)`` the bottom centre,
``(l, h, w)`` the size and ``yaw`` KITTI's ``rotation_y``.
"""
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from mmdet3d.structures import CameraInstance3DBoxes

from ..geometry.box_frames import boxes_3d_to_2d
from ..visualization.image_geometry import map_to_original_image

#: Field order of the JSON ``bboxes_3d`` rows.
BOX_3D_FIELDS = ('x', 'y', 'z', 'l', 'h', 'w', 'yaw')


def image_boxes(bboxes_3d: CameraInstance3DBoxes, cam2img: np.ndarray,
                img_hw: Tuple[int, int]) -> Tuple[np.ndarray, np.ndarray]:
    """2D boxes of 3D boxes in an image: the extent of the projected
    corners clipped to the pixel-centre range, as the auxiliary 2D targets
    of ``DfMDetector``.

    Args:
        bboxes_3d: ``(M, 7)`` camera boxes.
        cam2img: ``(4, 4)`` projection of the image.
        img_hw: ``(H, W)`` of the image.

    Returns:
        tuple: ``(M, 4)`` float64 ``x1, y1, x2, y2`` and the ``(M,)`` bool
        mask of the boxes entirely in front of the camera with a positive
        clipped area.
    """
    num = len(bboxes_3d)
    if num == 0:
        return np.zeros((0, 4)), np.zeros(0, dtype=bool)
    corners = bboxes_3d.corners.double()
    mat = torch.as_tensor(np.asarray(cam2img, dtype=np.float64))
    boxes, usable = boxes_3d_to_2d(corners, mat.expand(num, 4, 4),
                                   torch.tensor([img_hw] * num))
    return boxes.numpy(), usable.numpy()


def kitti_alpha(bboxes_3d: CameraInstance3DBoxes) -> np.ndarray:
    """KITTI observation angle ``alpha = yaw - atan2(x, z)`` of camera boxes
    (as mmdet3d's ``KittiMetric`` writes it)."""
    box = bboxes_3d.tensor.double().numpy()
    return -np.arctan2(box[:, 0], box[:, 2]) + box[:, 6]


def kitti_result_lines(bboxes_3d: CameraInstance3DBoxes, scores: np.ndarray,
                       labels: np.ndarray, class_names: Sequence[str],
                       cam2img: np.ndarray, img_hw: Tuple[int,
                                                          int]) -> List[str]:
    """KITTI result lines (the object devkit's 16 fields, mmdet3d's
    submission layout: ``type -1 -1 alpha x1 y1 x2 y2 h w l x y z ry
    score``).

    Boxes that do not project into the image (a corner behind the camera or
    an empty clipped 2D box) have no 2D box and are left out, as mmdet3d's
    ``KittiMetric`` leaves them out.

    Args:
        bboxes_3d: ``(M, 7)`` camera boxes.
        scores: ``(M,)``.
        labels: ``(M,)`` class indices into ``class_names``.
        class_names: names written in the ``type`` field.
        cam2img: ``(4, 4)`` projection of the image.
        img_hw: ``(H, W)`` of the image.

    Returns:
        One line (without newline) per written box.
    """
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if not len(labels) == len(scores) == len(bboxes_3d):
        raise ValueError(f'{len(bboxes_3d)} boxes, {len(scores)} scores and '
                         f'{len(labels)} labels')
    if len(labels) and (labels.min() < 0 or labels.max() >= len(class_names)):
        raise ValueError(f'labels must index class_names ({len(class_names)}'
                         f' classes), got {sorted(set(labels.tolist()))}')
    boxes_2d, usable = image_boxes(bboxes_3d, cam2img, img_hw)
    box = bboxes_3d.tensor.double().numpy()
    alpha = kitti_alpha(bboxes_3d)
    lines = []
    for i in np.nonzero(usable)[0]:
        x, y, z, length, height, width, yaw = box[i]
        x1, y1, x2, y2 = boxes_2d[i]
        lines.append(f'{class_names[labels[i]]} -1 -1 {alpha[i]:.4f} '
                     f'{x1:.4f} {y1:.4f} {x2:.4f} {y2:.4f} '
                     f'{height:.4f} {width:.4f} {length:.4f} '
                     f'{x:.4f} {y:.4f} {z:.4f} {yaw:.4f} {scores[i]:.4f}')
    return lines


def prediction_to_dict(data_sample,
                       class_names: Sequence[str],
                       cam2img: np.ndarray,
                       img_hw: Tuple[int, int],
                       fusion_stride: int = 4) -> Dict:
    """JSON-serializable summary of one ``DfMDetector`` prediction.

    Args:
        data_sample (Det3DDataSample): the prediction with the pipeline's
            metainfo.
        class_names: names of the label indices.
        cam2img: ``(4, 4)`` projection of the original input image.
        img_hw: ``(H, W)`` of the original input image.
        fusion_stride: stride of ``pred_fusion_weight`` on the input of the
            model.

    Returns:
        dict: ``img_path``, ``prev_img_paths``, ``box_type_3d``
        (``'Camera'``), ``box_fields`` (:data:`BOX_3D_FIELDS`),
        ``bboxes_3d`` (M x 7), ``scores_3d``, ``labels_3d``,
        ``label_names``, ``bboxes_2d`` (M x 4, null for boxes that do not
        project into the image), ``cam2img`` (4x4 of the input image),
        ``cur2prev`` (N x 4 x 4, as given; an identity placeholder where
        ``pose_valid`` is False), ``pose_valid``, ``static_camera``,
        ``pred_cur2prev`` (N x 4 x 4, the ego-motion the model warped with
        when it has a pose head -- predicted or refined --, else null) and
        ``mean_fusion_weight`` (the mean stereo weight over the pixels of
        the original image that the model saw, e.g. below a bottom crop;
        null for models without a weight).
    """
    meta = data_sample.metainfo
    pred = data_sample.pred_instances_3d
    bboxes_3d = CameraInstance3DBoxes(pred.bboxes_3d.tensor.detach().cpu())
    labels = pred.labels_3d.cpu().numpy().astype(np.int64)
    boxes_2d, usable = image_boxes(bboxes_3d, cam2img, img_hw)
    weight = None
    if 'pred_fusion_weight' in data_sample:
        weight_map, valid = map_to_original_image(
            data_sample.pred_fusion_weight.cpu().numpy(),
            meta['img_aug_mat'][0],
            img_hw,
            stride=fusion_stride,
            valid_hw=tuple(data_sample.pred_depth_map.shape))
        weight = float(weight_map[valid].mean()) if valid.any() else None
    return dict(
        img_path=meta.get('img_path'),
        prev_img_paths=list(meta.get('prev_img_paths', [])),
        box_type_3d='Camera',
        box_fields=list(BOX_3D_FIELDS),
        bboxes_3d=bboxes_3d.tensor.double().numpy().tolist(),
        scores_3d=pred.scores_3d.cpu().double().numpy().tolist(),
        labels_3d=labels.tolist(),
        label_names=[class_names[i] for i in labels],
        bboxes_2d=[
            b.tolist() if ok else None for b, ok in zip(boxes_2d, usable)
        ],
        cam2img=np.asarray(cam2img, dtype=np.float64).tolist(),
        cur2prev=np.asarray(meta['cur2prev'], dtype=np.float64).tolist(),
        pose_valid=np.asarray(meta['pose_valid'], dtype=bool).tolist(),
        static_camera=bool(meta['static_camera']),
        pred_cur2prev=data_sample.pred_cur2prev.cpu().double().numpy().tolist(
        ) if 'pred_cur2prev' in data_sample else None,
        mean_fusion_weight=weight)


def evaluation_to_dict(stats: Dict, num_gt: Optional[int]) -> Dict:
    """JSON-serializable form of ``DfMLocalVisualizer.evaluate`` (all
    predictions, in the order of ``bboxes_3d``).

    Args:
        stats: its output (``matches``, ``depth_error``).
        num_gt: number of ground-truth boxes (None: none given).

    Returns:
        dict: ``num_gt``; ``gt_matches`` (with ground truth: one dict per
        prediction, ``gt_index`` (-1: unmatched), ``iou_3d``,
        ``centre_error_m`` (null when unmatched); else null);
        ``depth_abs_error_median_m`` and ``depth_error_lidar_pixels`` (with
        LiDAR: the median ``|depth - LiDAR depth|`` over the LiDAR pixels of
        the original image with a prediction, null when there are none;
        else null).
    """
    matches, depth_error = stats.get('matches'), stats.get('depth_error')
    gt_matches = None
    if matches is not None:
        gt_matches = [
            dict(
                gt_index=int(index),
                iou_3d=float(iou),
                centre_error_m=None if index < 0 else float(error)) for index,
            iou, error in zip(matches['gt_index'], matches['iou_3d'],
                              matches['centre_error_m'])
        ]
    median = pixels = None
    if depth_error is not None:
        pixels = int(depth_error['num_pixels'])
        median = float(depth_error['median_m']) if pixels else None
    return dict(
        num_gt=num_gt,
        gt_matches=gt_matches,
        depth_abs_error_median_m=median,
        depth_error_lidar_pixels=pixels)
