"""DfMAnchor3DHead: anchors on the BEV cells, the IoU loss on decoded
positives (checked against mmcv's rotated IoU), BEV-frame predictions."""
import copy
from pathlib import Path

import pytest
import torch
from mmcv.ops import box_iou_rotated
from mmdet3d.registry import MODELS, TASK_UTILS
from mmdet3d.structures import CameraInstance3DBoxes, LiDARInstance3DBoxes
from mmengine.config import Config
from mmengine.registry import init_default_scope
from mmengine.structures import InstanceData

import dfm  # noqa: F401  (registers the DfM modules)
from dfm.models.lifting import BEV2CAM, voxel_centers_cam

TINY_CONFIG = (
    Path(__file__).resolve().parents[3] / 'configs' / '_base_' / 'models' /
    'dfm_tiny_synthetic.py')
BEV_HW = (76, 72)  # tiny config: 0.8 m cells over y +-30.4, x [2, 59.6]
CAR = 2


@pytest.fixture(scope='module')
def cfg() -> Config:
    init_default_scope('mmdet3d')
    return Config.fromfile(str(TINY_CONFIG)).model


@pytest.fixture
def head(cfg):
    init_default_scope('mmdet3d')
    torch.manual_seed(0)
    head_cfg = copy.deepcopy(cfg.bbox_head)
    # the detector derives in_channels from the tiny BEV hourglass (16)
    head_cfg.update(
        in_channels=16, train_cfg=cfg.train_cfg, test_cfg=cfg.test_cfg)
    head = MODELS.build(head_cfg)
    head.init_weights()
    return head


def test_layers(head):
    assert len(head.cls_convs) == len(head.reg_convs) == 2
    assert head.conv_cls.kernel_size == head.conv_reg.kernel_size == (3, 3)
    assert head.conv_dir_cls.kernel_size == (1, 1)
    cls, reg, direction = head.forward_single(torch.randn(2, 16, *BEV_HW))
    assert tuple(cls.shape) == (2, 6 * 3, *BEV_HW)
    assert tuple(reg.shape) == (2, 6 * 7, *BEV_HW)
    assert tuple(direction.shape) == (2, 6 * 2, *BEV_HW)


def test_anchors_on_bev_cell_centres(cfg, head):
    anchors = head.prior_generator.grid_anchors([BEV_HW], device='cpu')[0]
    assert tuple(anchors.shape) == (1, *BEV_HW, 3, 2, 7)
    lift = cfg.voxel_lifting
    centres_cam = voxel_centers_cam(lift.point_cloud_range, lift.voxel_size)
    rot = torch.tensor(BEV2CAM, dtype=torch.float64)[:3, :3]
    centres_bev = centres_cam @ rot  # (nz, ny, nx, 3), BEV = R^T cam
    torch.testing.assert_close(
        anchors[0, :, :, CAR, 0, :2].double(),
        centres_bev[0, :, :, :2],
        atol=1e-4,
        rtol=0)
    assert torch.allclose(anchors[..., 2], torch.tensor(-1.65))
    torch.testing.assert_close(
        anchors[0, 0, 0, :, 0, 3:6],
        torch.tensor([[0.8, 0.6, 1.73], [1.76, 0.6, 1.73], [3.9, 1.6, 1.56]]))


def reference_iou_3d(boxes1: torch.Tensor, boxes2: torch.Tensor):
    """Aligned rotated 3D IoU of (x, y, z_centre, dx, dy, dz, yaw) boxes from
    mmcv's BEV ``box_iou_rotated`` (clockwise=True: the same angle sense)."""
    bev = [0, 1, 3, 4, 6]
    iou_bev = box_iou_rotated(boxes1[:, bev], boxes2[:, bev], aligned=True)
    area1 = boxes1[:, 3] * boxes1[:, 4]
    area2 = boxes2[:, 3] * boxes2[:, 4]
    inter_bev = iou_bev * (area1 + area2) / (1 + iou_bev)
    top = torch.minimum(boxes1[:, 2] + boxes1[:, 5] / 2,
                        boxes2[:, 2] + boxes2[:, 5] / 2)
    bottom = torch.maximum(boxes1[:, 2] - boxes1[:, 5] / 2,
                           boxes2[:, 2] - boxes2[:, 5] / 2)
    inter = inter_bev * (top - bottom).clamp(min=0)
    volume1 = area1 * boxes1[:, 5]
    volume2 = area2 * boxes2[:, 5]
    return inter / (volume1 + volume2 - inter)


def centred(boxes: torch.Tensor) -> torch.Tensor:
    return torch.cat(
        [boxes[:, :2], boxes[:, 2:3] + boxes[:, 5:6] / 2, boxes[:, 3:]], 1)


def test_iou_loss_on_decoded_positives(head):
    gt = InstanceData(
        bboxes_3d=LiDARInstance3DBoxes(
            torch.tensor([[20.3, 1.1, -1.65, 4.1, 1.7, 1.5, 0.3]])),
        labels_3d=torch.tensor([CAR]))
    torch.manual_seed(1)
    outs = [[0.1 * torch.randn(1, c, *BEV_HW)] for c in (18, 42, 12)]
    losses = head.loss_by_feat(*outs, [copy.deepcopy(gt)],
                               [dict(box_type_3d=CameraInstance3DBoxes)])
    assert set(losses) == {'loss_cls', 'loss_bbox', 'loss_dir', 'loss_iou'}

    # independent: the positives are the car anchors matching the box at
    # IoU >= 0.6 (BEV nearest IoU, the car assigner); 1 - IoU of their
    # decoded predictions, averaged over the positives
    anchors = head.prior_generator.grid_anchors([BEV_HW], device='cpu')[0]
    car = anchors[0, :, :, CAR].reshape(-1, 7)
    overlaps = TASK_UTILS.build(dict(type='BboxOverlapsNearest3D'))(
        car, gt.bboxes_3d.tensor)[:, 0]
    positive = overlaps >= 0.6
    positive[overlaps.argmax()] = True
    assert 0 < positive.sum() < 10
    deltas = outs[1][0][0].permute(1, 2, 0).reshape(*BEV_HW, 3, 2, 7)
    deltas = deltas[:, :, CAR].reshape(-1, 7)
    decoded = head.bbox_coder.decode(car[positive], deltas[positive])
    target = centred(gt.bboxes_3d.tensor).expand(int(positive.sum()), 7)
    expected = (1 - reference_iou_3d(centred(decoded), target)).mean()
    torch.testing.assert_close(
        losses['loss_iou'][0], expected, atol=1e-4, rtol=1e-4)


def test_no_ground_truth_gives_zero_box_losses(head):
    outs = [[torch.randn(2, c, *BEV_HW, requires_grad=True)]
            for c in (18, 42, 12)]
    empty = InstanceData(
        bboxes_3d=LiDARInstance3DBoxes(torch.zeros(0, 7)),
        labels_3d=torch.zeros(0, dtype=torch.long))
    losses = head.loss_by_feat(*outs, [empty, copy.deepcopy(empty)],
                               [dict(), dict()])
    assert losses['loss_iou'][0] == 0 and losses['loss_bbox'][0] == 0
    total = sum(v[0] for v in losses.values())
    assert torch.isfinite(total)
    total.backward()
    assert torch.isfinite(outs[0][0].grad).all()


def test_predictions_are_bev_frame_boxes(head):
    head.test_cfg.update(score_thr=0.0, max_num=5, nms_pre=100)
    outs = [[torch.randn(1, c, *BEV_HW)] for c in (18, 42, 12)]
    result = head.predict_by_feat(
        *outs, batch_input_metas=[dict(box_type_3d=CameraInstance3DBoxes)])
    boxes = result[0].bboxes_3d
    assert isinstance(boxes, LiDARInstance3DBoxes) and len(boxes) == 5
    assert bool((boxes.tensor[:, 0] > 0).all())  # in front: BEV x = depth


def test_bad_inputs(head, cfg):
    outs = [[torch.randn(1, c, *BEV_HW)] for c in (18, 42, 12)]
    cam_gt = InstanceData(
        bboxes_3d=CameraInstance3DBoxes(torch.zeros(1, 7)),
        labels_3d=torch.tensor([0]))
    with pytest.raises(ValueError, match='LiDARInstance3DBoxes'):
        head.loss_by_feat(*outs, [cam_gt], [dict()])
    head_cfg = copy.deepcopy(cfg.bbox_head)
    head_cfg.update(in_channels=16, use_direction_classifier=False)
    with pytest.raises(ValueError, match='direction classifier'):
        MODELS.build(head_cfg)
