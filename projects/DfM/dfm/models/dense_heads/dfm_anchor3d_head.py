"""Anchor-based 3D head of DfM on the bird's-eye view (appendix "3D Backbone
and 3D Head").

The head works in the BEV frame of :mod:`dfm.models.lifting.voxel_lifting`
(x forward, y left, z up: a fixed rotation of the camera frame, no
extrinsics), so mmdet3d's LiDAR box machinery applies unchanged: anchors from
``AlignedAnchor3DRangeGenerator`` on the x-y plane, ``DeltaXYZWLHRBBoxCoder``
(SECOND's rotation encoding), ``Max3DIoUAssigner`` with
``BboxOverlapsNearest3D``, a direction classifier, and boxes as
:class:`~mmdet3d.structures.LiDARInstance3DBoxes` (bottom-centre ``z``).
:meth:`DfMAnchor3DHead.loss` and :meth:`DfMAnchor3DHead.predict` take the
data samples' camera boxes and return camera boxes: the conversion to and
from this frame (``dfm.geometry.box_frames``) is the head's own.
"""
from typing import List, Optional, Sequence, Tuple

import torch
from mmcv.cnn import ConvModule
from mmdet3d.models.dense_heads import Anchor3DHead
from mmdet3d.registry import MODELS
from mmdet3d.structures import CameraInstance3DBoxes, LiDARInstance3DBoxes
from mmdet3d.structures.det3d_data_sample import SampleList
from mmdet3d.utils.typing_utils import InstanceList, OptInstanceList
from mmdet.models.utils import images_to_levels, multi_apply
from mmengine import dist
from mmengine.runner import amp
from mmengine.structures import InstanceData
from torch import Tensor, nn

from ...geometry.box_frames import bev_boxes_to_cam, cam_boxes_to_bev
from ...structures import camera_gt_instances


def loss_normalizers(num_samples: int, cls_offset: float, reg_min: float,
                     device: torch.device) -> Tuple[Tensor, Tensor]:
    """Divisors of the summed anchor losses.

    ``n``, the batch's count of target anchors (``num_samples``), is averaged
    over the ranks of a distributed run (``mmengine.dist.all_reduce``, a
    no-op in a single process), so every rank divides by the same number.

    Args:
        num_samples (int): This rank's count: ``sum_i max(P_i, 1)`` over its
            samples, ``P_i`` their positive anchors (with sampling, positives
            plus negatives), as mmdet3d's ``anchor_target_3d`` counts.
        cls_offset (float): Added to ``n`` for the classification loss.
        reg_min (float): Lower bound of ``n`` for the box, direction and IoU
            losses.
        device (torch.device): Device of the count tensor (the losses').

    Returns:
        tuple[Tensor]: Scalars ``n + cls_offset`` and ``max(n, reg_min)``
        (float32).
    """
    count = torch.tensor(float(num_samples), device=device)
    dist.all_reduce(count, op='mean')
    return count + cls_offset, count.clamp(min=reg_min)


@MODELS.register_module()
class DfMAnchor3DHead(Anchor3DHead):
    """mmdet3d's ``Anchor3DHead`` with conv towers and a rotated 3D IoU loss.

    Layout (the paper's): ``stacked_convs`` 3x3 conv layers for the
    classification branch and as many for the regression branch, then a
    ``pred_kernel_size`` conv for the class scores and one for the box
    deltas, and a 1x1 conv for the direction classifier on the branch
    ``dir_branch`` names (the authors' release: the classification branch).

    Losses (``loss_by_feat``): mmdet3d's classification, box-delta and
    direction losses, plus ``loss_iou``: the IoU loss between the decoded
    positive predictions and their ground-truth boxes (rotated 3D IoU of
    ``(x, y, z_centre, x_size, y_size, z_size, yaw)`` boxes, e.g.
    ``DfMRotatedIoU3DLoss``), averaged like the box loss.

    Normalizers (:func:`loss_normalizers`): with ``n`` the batch's positive
    anchors (at least 1 per sample, averaged over the ranks of a distributed
    run), the summed classification loss is divided by
    ``n + cls_normalizer_offset`` and the box, direction and IoU losses by
    ``max(n, reg_normalizer_min)``. The defaults divide all four by ``n``
    (mmdet3d's ``Anchor3DHead``); the authors' release uses 10 for both,
    which keeps batches with few positives from getting large losses.

    Boxes are ``LiDARInstance3DBoxes`` in the BEV frame for training targets
    and for predictions, whatever ``box_type_3d`` the metainfo names (the
    dataset's camera boxes are converted by the detector).

    Args:
        stacked_convs (int): Conv layers per branch before the predictors.
            Defaults to 2.
        pred_kernel_size (int): Kernel size of the class and box predictors
            (the direction predictor is 1x1). Defaults to 3.
        norm_cfg (dict, optional): Normalization of the tower convs.
            Defaults to GroupNorm with 32 groups.
        loss_iou (dict, optional): Config of the IoU loss on decoded boxes;
            None: no IoU loss. Defaults to None.
        cls_normalizer_offset (float): Added to the positive count of the
            classification loss's divisor, >= 0. Defaults to 0.
        reg_normalizer_min (float): Lower bound of the box, direction and
            IoU losses' divisor, > 0. Defaults to 1 (no effect: the count
            is at least 1).
        dir_branch (str): The tower the direction classifier reads:
            ``'reg'`` (regression) or ``'cls'`` (classification, the
            authors' release). Defaults to ``'reg'``.
        **kwargs: Arguments of ``Anchor3DHead`` (``num_classes``,
            ``in_channels``, ``feat_channels``, ``anchor_generator``,
            ``bbox_coder``, ``loss_cls``, ``loss_bbox``, ``loss_dir``,
            ``train_cfg``, ``test_cfg``, ...).
    """

    def __init__(self,
                 stacked_convs: int = 2,
                 pred_kernel_size: int = 3,
                 norm_cfg: Optional[dict] = dict(
                     type='GN', num_groups=32, requires_grad=True),
                 loss_iou: Optional[dict] = None,
                 cls_normalizer_offset: float = 0.0,
                 reg_normalizer_min: float = 1.0,
                 dir_branch: str = 'reg',
                 **kwargs) -> None:
        if dir_branch not in ('reg', 'cls'):
            raise ValueError("dir_branch must be 'reg' or 'cls', got "
                             f'{dir_branch!r}')
        self.dir_branch = dir_branch
        if cls_normalizer_offset < 0:
            raise ValueError('cls_normalizer_offset must be >= 0, got '
                             f'{cls_normalizer_offset}')
        if reg_normalizer_min <= 0:
            raise ValueError('reg_normalizer_min must be > 0, got '
                             f'{reg_normalizer_min}')
        self.cls_normalizer_offset = cls_normalizer_offset
        self.reg_normalizer_min = reg_normalizer_min
        if stacked_convs < 0:
            raise ValueError(f'stacked_convs must be >= 0, got '
                             f'{stacked_convs}')
        if pred_kernel_size % 2 != 1:
            raise ValueError('pred_kernel_size must be odd, got '
                             f'{pred_kernel_size}')
        # read by _init_layers, which Anchor3DHead.__init__ calls
        self.stacked_convs = stacked_convs
        self.pred_kernel_size = pred_kernel_size
        self.norm_cfg = norm_cfg
        super().__init__(**kwargs)
        if not self.use_direction_classifier:
            raise ValueError('DfMAnchor3DHead needs the direction classifier'
                             ' (use_direction_classifier=True)')
        self.loss_iou = MODELS.build(loss_iou) if loss_iou else None

    def _init_layers(self) -> None:
        """Conv towers and predictors (see the class docstring)."""

        def tower() -> nn.Sequential:
            return nn.Sequential(*[
                ConvModule(
                    self.in_channels if i == 0 else self.feat_channels,
                    self.feat_channels,
                    3,
                    padding=1,
                    norm_cfg=self.norm_cfg) for i in range(self.stacked_convs)
            ])

        if self.stacked_convs == 0 and self.in_channels != self.feat_channels:
            raise ValueError(
                f'stacked_convs=0 needs in_channels ({self.in_channels}) == '
                f'feat_channels ({self.feat_channels})')
        self.cls_convs = tower()
        self.reg_convs = tower()
        pad = self.pred_kernel_size // 2
        self.cls_out_channels = self.num_anchors * self.num_classes
        self.conv_cls = nn.Conv2d(
            self.feat_channels,
            self.cls_out_channels,
            self.pred_kernel_size,
            padding=pad)
        self.conv_reg = nn.Conv2d(
            self.feat_channels,
            self.num_anchors * self.box_code_size,
            self.pred_kernel_size,
            padding=pad)
        self.conv_dir_cls = nn.Conv2d(self.feat_channels, self.num_anchors * 2,
                                      1)

    def forward_single(self, x: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
        """Predictions of one BEV map.

        Args:
            x (Tensor): BEV features (B, in_channels, ny, nx).

        Returns:
            tuple: class scores (B, A * num_classes, ny, nx), box deltas
            (B, A * 7, ny, nx) and direction logits (B, A * 2, ny, nx) with
            ``A = num_anchors`` per location.
        """
        cls_feat = self.cls_convs(x)
        reg_feat = self.reg_convs(x)
        dir_feat = cls_feat if self.dir_branch == 'cls' else reg_feat
        return (self.conv_cls(cls_feat), self.conv_reg(reg_feat),
                self.conv_dir_cls(dir_feat))

    @staticmethod
    def _bev_metas(batch_input_metas: Sequence[dict]) -> List[dict]:
        """Metainfo copies naming the BEV-frame box type."""
        return [
            dict(meta, box_type_3d=LiDARInstance3DBoxes)
            for meta in batch_input_metas
        ]

    def predict_by_feat(self,
                        cls_scores: List[Tensor],
                        bbox_preds: List[Tensor],
                        dir_cls_preds: List[Tensor],
                        batch_input_metas: Optional[List[dict]] = None,
                        **kwargs) -> InstanceList:
        """mmdet3d's decoding and rotated NMS, with boxes returned as
        ``LiDARInstance3DBoxes`` in the BEV frame (see the class docstring).
        """
        if batch_input_metas is None:
            raise ValueError('predict_by_feat needs batch_input_metas')
        return super().predict_by_feat(
            cls_scores,
            bbox_preds,
            dir_cls_preds,
            batch_input_metas=self._bev_metas(batch_input_metas),
            **kwargs)

    def _iou_boxes(self, anchors: Tensor, deltas: Tensor) -> Tensor:
        """Decoded boxes ``(N, 7)`` with the gravity-centre ``z`` the IoU
        loss expects (the coder's ``z`` is the bottom)."""
        boxes = self.bbox_coder.decode(anchors, deltas)
        return torch.cat(
            [boxes[:, :2], boxes[:, 2:3] + 0.5 * boxes[:, 5:6], boxes[:, 3:]],
            dim=1)

    def _loss_by_feat_single(self, cls_score: Tensor, bbox_pred: Tensor,
                             dir_cls_pred: Tensor, anchors: Tensor,
                             labels: Tensor, label_weights: Tensor,
                             bbox_targets: Tensor, bbox_weights: Tensor,
                             dir_targets: Tensor, dir_weights: Tensor,
                             cls_normalizer: Tensor,
                             reg_normalizer: Tensor) -> Tuple[Tensor, ...]:
        """Losses of one level: classification over all anchors, box
        deltas, direction and IoU over the positive ones.

        Args:
            cls_score (Tensor): Class logits (B, A * num_classes, ny, nx).
            bbox_pred (Tensor): Box deltas (B, A * 7, ny, nx).
            dir_cls_pred (Tensor): Direction logits (B, A * 2, ny, nx).
            anchors (Tensor): Anchors of the level for every sample, in the
                order of the flattened predictions, (B * A_level, 7).
            labels, label_weights (Tensor): Per anchor (B, A_level); label
                ``num_classes`` is background.
            bbox_targets, bbox_weights (Tensor): Per anchor (B, A_level, 7).
            dir_targets, dir_weights (Tensor): Per anchor (B, A_level).
            cls_normalizer, reg_normalizer (Tensor): Divisors of the summed
                losses (:func:`loss_normalizers`).

        Returns:
            tuple[Tensor]: class, box, direction and IoU losses (the IoU
            loss is None without ``loss_iou``; the positive losses are a
            zero that keeps the graph when there is no positive).
        """
        code = self.box_code_size
        labels = labels.reshape(-1)
        loss_cls = self.loss_cls(
            cls_score.permute(0, 2, 3, 1).reshape(-1, self.num_classes),
            labels,
            label_weights.reshape(-1),
            avg_factor=cls_normalizer)
        pos = ((labels >= 0) &
               (labels < self.num_classes)).nonzero(as_tuple=False).reshape(-1)
        bbox_pred = bbox_pred.permute(0, 2, 3, 1).reshape(-1, code)[pos]
        dir_cls_pred = dir_cls_pred.permute(0, 2, 3, 1).reshape(-1, 2)[pos]
        if pos.numel() == 0:
            zero = bbox_pred.sum()
            return (loss_cls, zero, dir_cls_pred.sum(),
                    zero if self.loss_iou is not None else None)
        bbox_targets = bbox_targets.reshape(-1, code)[pos]
        box_weights = bbox_weights.reshape(-1, code)[pos]
        code_weight = self.train_cfg.get('code_weight', None)
        if code_weight:
            box_weights = box_weights * box_weights.new_tensor(code_weight)
        pred, target = bbox_pred, bbox_targets
        if self.diff_rad_by_sin:
            pred, target = self.add_sin_difference(pred, target)
        loss_bbox = self.loss_bbox(
            pred, target, box_weights, avg_factor=reg_normalizer)
        loss_dir = self.loss_dir(
            dir_cls_pred,
            dir_targets.reshape(-1)[pos],
            dir_weights.reshape(-1)[pos],
            avg_factor=reg_normalizer)
        if self.loss_iou is None:
            return loss_cls, loss_bbox, loss_dir, None
        pos_anchors = anchors[pos]
        loss_iou = self.loss_iou(
            self._iou_boxes(pos_anchors, bbox_pred),
            self._iou_boxes(pos_anchors, bbox_targets),
            bbox_weights.reshape(-1, code)[pos, 0],
            avg_factor=reg_normalizer)
        return loss_cls, loss_bbox, loss_dir, loss_iou

    def loss_by_feat(
            self,
            cls_scores: List[Tensor],
            bbox_preds: List[Tensor],
            dir_cls_preds: List[Tensor],
            batch_gt_instances_3d: InstanceList,
            batch_input_metas: List[dict],
            batch_gt_instances_ignore: OptInstanceList = None) -> dict:
        """Losses of all levels.

        Args:
            cls_scores, bbox_preds, dir_cls_preds (list[Tensor]): Outputs of
                :meth:`forward`, one per level.
            batch_gt_instances_3d (list[InstanceData]): Per sample
                ``bboxes_3d`` (``LiDARInstance3DBoxes`` in the BEV frame)
                and ``labels_3d`` (valid class indices only).
            batch_input_metas (list[dict]): Per-sample metainfo.
            batch_gt_instances_ignore (list, optional): Ignored boxes.

        Returns:
            dict[str, list[Tensor]]: ``loss_cls``, ``loss_bbox``,
            ``loss_dir`` and (with ``loss_iou``) ``loss_iou``, one entry per
            level.
        """
        for i, gt in enumerate(batch_gt_instances_3d):
            if not isinstance(gt.bboxes_3d, LiDARInstance3DBoxes):
                raise ValueError(
                    f'batch_gt_instances_3d[{i}].bboxes_3d: expected '
                    'LiDARInstance3DBoxes in the BEV frame, got '
                    f'{type(gt.bboxes_3d).__name__}')
        featmap_sizes = [featmap.size()[-2:] for featmap in cls_scores]
        if len(featmap_sizes) != self.prior_generator.num_levels:
            raise ValueError(f'expected {self.prior_generator.num_levels} '
                             f'levels, got {len(featmap_sizes)}')
        device = cls_scores[0].device
        batch_input_metas = self._bev_metas(batch_input_metas)
        anchor_list = self.get_anchors(
            featmap_sizes, batch_input_metas, device=device)
        level_anchors = [
            anchors.reshape(-1, self.box_code_size)
            for anchors in anchor_list[0]
        ]
        num_imgs = len(batch_input_metas)
        label_channels = self.cls_out_channels if self.use_sigmoid_cls else 1
        cls_reg_targets = self.anchor_target_3d(
            anchor_list,
            batch_gt_instances_3d,
            batch_input_metas,
            batch_gt_instances_ignore=batch_gt_instances_ignore,
            num_classes=self.num_classes,
            label_channels=label_channels,
            sampling=self.sampling)
        if cls_reg_targets is None:
            raise ValueError('no valid anchors for the loss')
        (labels_list, label_weights_list, bbox_targets_list, bbox_weights_list,
         dir_targets_list, dir_weights_list, num_total_pos,
         num_total_neg) = cls_reg_targets
        num_total_samples = (
            num_total_pos + num_total_neg if self.sampling else num_total_pos)
        cls_normalizer, reg_normalizer = loss_normalizers(
            num_total_samples, self.cls_normalizer_offset,
            self.reg_normalizer_min, device)
        anchors_per_level = images_to_levels(
            [torch.cat(level_anchors)] * num_imgs,
            [anchors.shape[0] for anchors in level_anchors])
        with amp.autocast(enabled=False):
            losses_cls, losses_bbox, losses_dir, losses_iou = multi_apply(
                self._loss_by_feat_single,
                [score.float() for score in cls_scores],
                [pred.float() for pred in bbox_preds],
                [pred.float() for pred in dir_cls_preds], [
                    anchors.reshape(-1, self.box_code_size)
                    for anchors in anchors_per_level
                ],
                labels_list,
                label_weights_list,
                bbox_targets_list,
                bbox_weights_list,
                dir_targets_list,
                dir_weights_list,
                cls_normalizer=cls_normalizer,
                reg_normalizer=reg_normalizer)
        losses = dict(
            loss_cls=losses_cls, loss_bbox=losses_bbox, loss_dir=losses_dir)
        if self.loss_iou is not None:
            losses['loss_iou'] = losses_iou
        return losses

    def loss(self, x: Tuple[Tensor], batch_data_samples: SampleList) -> dict:
        """Losses against the samples' ground truth.

        Args:
            x (tuple[Tensor]): BEV features, one ``(B, C, ny, nx)`` per level.
            batch_data_samples (list[Det3DDataSample]): ``gt_instances_3d``
                with ``CameraInstance3DBoxes`` (labels < 0, e.g. DontCare,
                are dropped) and the metainfo.

        Returns:
            dict[str, list[Tensor]]: as :meth:`loss_by_feat`.
        """
        device = x[0].device
        boxes, labels = camera_gt_instances(batch_data_samples)
        # one conversion for the whole batch
        bev = cam_boxes_to_bev(CameraInstance3DBoxes.cat(boxes).to(device))
        gt_bev, start = [], 0
        for box, label in zip(boxes, labels):
            gt_bev.append(
                InstanceData(
                    bboxes_3d=bev[start:start + len(box)],
                    labels_3d=label.to(device)))
            start += len(box)
        metas = [sample.metainfo for sample in batch_data_samples]
        return self.loss_by_feat(*self(x), gt_bev, metas)

    def predict(self, x: Tuple[Tensor], batch_data_samples: SampleList,
                **kwargs) -> InstanceList:
        """Detections of a batch as camera boxes.

        Args:
            x (tuple[Tensor]): BEV features, one ``(B, C, ny, nx)`` per level.
            batch_data_samples (list[Det3DDataSample]): For the metainfo.

        Returns:
            list[InstanceData]: Per sample ``bboxes_3d``
            (``CameraInstance3DBoxes`` in the sample's augmented camera
            frame), ``scores_3d`` and ``labels_3d``.
        """
        metas = [sample.metainfo for sample in batch_data_samples]
        results = self.predict_by_feat(*self(x), batch_input_metas=metas)
        for result in results:
            result.bboxes_3d = bev_boxes_to_cam(result.bboxes_3d)
        return results
