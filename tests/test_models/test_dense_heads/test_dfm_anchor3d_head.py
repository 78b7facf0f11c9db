"""DfMAnchor3DHead: anchors on the BEV cells, the IoU loss on decoded
positives (checked against mmcv's rotated IoU), BEV-frame predictions."""
import copy
import math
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
from dfm.geometry.box_frames import bev_boxes_to_cam, cam_boxes_to_bev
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


def encoded_outputs(head, gt_bev: LiDARInstance3DBoxes, dir_bin: int):
    """Head outputs that encode one box: every anchor's deltas decode to it
    (the coder's own encoding), the car anchor nearest its centre is the
    only confident one, and every anchor's direction logits pick
    ``dir_bin``."""
    anchors = head.prior_generator.grid_anchors([BEV_HW],
                                                device='cpu')[0].reshape(
                                                    -1, 7)
    deltas = head.bbox_coder.encode(anchors,
                                    gt_bev.tensor.expand(len(anchors), 7))
    grid = (*BEV_HW, 6)  # 3 sizes x 2 rotations per cell
    is_car = torch.arange(6).repeat(BEV_HW[0] * BEV_HW[1]) // 2 == CAR
    dist = (anchors[:, :2] - gt_bev.tensor[:, :2]).norm(dim=1)
    best = torch.where(is_car, dist, torch.inf).argmin()
    cls = torch.full((len(anchors), 3), -20.)
    cls[best, CAR] = 20.
    direction = torch.full((len(anchors), 2), -20.)
    direction[:, dir_bin] = 20.

    def layout(values):  # (ny * nx * A, K) -> [(1, A * K, ny, nx)]
        return [values.reshape(*grid, -1).flatten(2).permute(2, 0, 1)[None]]

    return layout(cls), layout(deltas), layout(direction)


def test_half_turned_boxes_decode_with_their_direction_bin(head):
    """A camera box and the same box turned by pi (heading reversed: the
    same BEV rectangle) go through the detector's conversion to the BEV
    frame, are encoded as head outputs with the direction bin computed by
    hand from the head's ``dir_offset`` (``floor(((yaw - dir_offset) mod
    2 pi) / pi)``), decoded by ``predict_by_feat`` and converted back to
    camera boxes: each comes back with its own heading (mod 2 pi), the two
    fall in opposite bins, the training target of ``loss_dir`` is that bin
    (its loss ~0), and the other bin decodes the reversed heading.

    Catches (verified) swapped direction bins in the decoding, and a
    heading lost in the camera <-> BEV box conversion (yaw negated)."""
    head.test_cfg.update(score_thr=0.5, max_num=5, nms_pre=100)
    meta = dict(box_type_3d=CameraInstance3DBoxes)
    bins = []
    for yaw in (0.4, 0.4 + math.pi, -2.0, -2.0 + math.pi):
        cam = CameraInstance3DBoxes(
            torch.tensor([[1.0, 1.65, 20.3, 3.9, 1.56, 1.6, yaw]]))
        gt_bev = cam_boxes_to_bev(cam)
        offset = (float(gt_bev.tensor[0, 6]) - head.dir_offset) % (2 * math.pi)
        dir_bin = int(offset // math.pi)
        bins.append(dir_bin)
        for chosen, heading in ((dir_bin, yaw), (1 - dir_bin, yaw + math.pi)):
            outs = encoded_outputs(head, gt_bev, chosen)
            result = head.predict_by_feat(*outs, batch_input_metas=[meta])[0]
            assert len(result.bboxes_3d) == 1
            decoded = bev_boxes_to_cam(result.bboxes_3d).tensor[0]
            # float32 encode -> decode of a box 20 m away: ~1e-5 rounding
            torch.testing.assert_close(
                decoded[:6], cam.tensor[0, :6], atol=1e-4, rtol=0)
            error = (float(decoded[6]) - heading +
                     math.pi) % (2 * math.pi) - math.pi
            assert abs(error) < 1e-4, (yaw, chosen, float(decoded[6]))
            gt = InstanceData(bboxes_3d=gt_bev, labels_3d=torch.tensor([CAR]))
            loss_dir = float(
                head.loss_by_feat(*outs, [gt], [meta])['loss_dir'][0])
            if chosen == dir_bin:
                assert loss_dir < 1e-6, yaw
            else:  # a 40-logit margin the wrong way, weight 0.2
                assert loss_dir > 1, yaw
    assert bins[0] != bins[1] and bins[2] != bins[3]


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
