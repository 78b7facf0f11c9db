"""DfMAnchor3DHead: anchors on the BEV cells, the IoU loss on decoded
positives (checked against mmcv's rotated IoU), the loss normalizers (by
hand, and averaged over two gloo ranks), BEV-frame predictions."""
import copy
import math
from pathlib import Path
from typing import Dict, List

import pytest
import torch
import torch.distributed as torch_dist
import torch.multiprocessing as torch_mp
import torch.nn.functional as F
from mmcv.ops import box_iou_rotated
from mmdet3d.registry import MODELS, TASK_UTILS
from mmdet3d.structures import CameraInstance3DBoxes, LiDARInstance3DBoxes
from mmengine.config import Config
from mmengine.registry import init_default_scope
from mmengine.structures import InstanceData

import dfm  # noqa: F401  (registers the DfM modules)
from dfm.geometry.box_frames import bev_boxes_to_cam, cam_boxes_to_bev
from dfm.models.dense_heads.dfm_anchor3d_head import loss_normalizers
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
    # copies: tests change the head's test_cfg
    head_cfg.update(
        in_channels=16,
        train_cfg=copy.deepcopy(cfg.train_cfg),
        test_cfg=copy.deepcopy(cfg.test_cfg))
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


@pytest.mark.parametrize('dir_branch', ['cls', 'reg'])
def test_direction_classifier_reads_its_branch(cfg, dir_branch):
    """``dir_branch='cls'`` (the authors' release, the base config's): the
    direction logits are the 1x1 conv of the classification tower's
    features; ``'reg'``: of the regression tower's."""
    init_default_scope('mmdet3d')
    head_cfg = copy.deepcopy(cfg.bbox_head)
    head_cfg.update(
        in_channels=16,
        dir_branch=dir_branch,
        train_cfg=copy.deepcopy(cfg.train_cfg),
        test_cfg=copy.deepcopy(cfg.test_cfg))
    head = MODELS.build(head_cfg)
    x = torch.randn(1, 16, *BEV_HW)
    tower = head.cls_convs if dir_branch == 'cls' else head.reg_convs
    _, _, direction = head.forward_single(x)
    assert torch.equal(direction, head.conv_dir_cls(tower(x)))
    assert Config.fromfile(str(TINY_CONFIG.parent /
                               'dfm.py')).model.bbox_head.dir_branch == 'cls'
    with pytest.raises(ValueError, match='dir_branch'):
        MODELS.build(dict(head_cfg, dir_branch='both'))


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
    # decoded predictions, summed over the positives and divided by their
    # count clamped to the head's minimum (the base config's: 10)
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
    expected = (1 - reference_iou_3d(centred(decoded), target)).sum() / max(
        int(positive.sum()), head.reg_normalizer_min)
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
            else:  # a 40-logit margin the wrong way, weight 0.2, summed
                # over the P positives, divided by P or max(P, 10): >= 0.8
                assert loss_dir > 0.5, yaw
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


def test_base_config_uses_the_authors_values():
    """The base model config (the paper's) has the authors' loss
    normalizers (normalizer_clamp_value=10) and test settings (nms_pre
    4096, max_num 500, score_thr 0.1, nms_thr 0.25)."""
    model = Config.fromfile(str(TINY_CONFIG.parent / 'dfm.py')).model
    assert model.bbox_head.cls_normalizer_offset == 10
    assert model.bbox_head.reg_normalizer_min == 10
    test = model.test_cfg
    assert (test.nms_pre, test.max_num, test.score_thr,
            test.nms_thr) == (4096, 500, 0.1, 0.25)
    assert test.use_rotate_nms and not test.nms_across_levels


def test_normalizer_arguments(cfg):
    for bad, match in ((dict(cls_normalizer_offset=-1.), 'offset'),
                       (dict(reg_normalizer_min=0.), 'reg_normalizer_min')):
        head_cfg = copy.deepcopy(cfg.bbox_head)
        head_cfg.update(in_channels=16, **bad)
        with pytest.raises(ValueError, match=match):
            MODELS.build(head_cfg)


def gt_instances(rows: List[List[float]], labels: List[int]) -> InstanceData:
    return InstanceData(
        bboxes_3d=LiDARInstance3DBoxes(torch.tensor(rows)),
        labels_3d=torch.tensor(labels))


#: hand-placed boxes, apart from each other (no anchor near two of them):
#: 3 positive anchors in SAMPLE_A, 9 in SAMPLE_B (checked below)
SAMPLE_A = ([[20.3, 1.1, -1.65, 4.1, 1.7, 1.5, 0.3],
             [12.7, -6.2, -1.65, 0.7, 0.6, 1.7, 1.2]], [CAR, 0])
SAMPLE_B = ([[30.5, 8.3, -1.65, 3.8, 1.6, 1.5, -0.1],
             [41.2, -3.7, -1.65, 4.0, 1.7, 1.6, 3.0],
             [25.9, -14.6, -1.65, 1.8, 0.6, 1.7, 1.6],
             [50.1, 12.2, -1.65, 4.2, 1.8, 1.5, 0.05],
             [35.0, 20.4, -1.65, 3.9, 1.6, 1.56, 1.55],
             [8.6, 18.0, -1.65, 4.0, 1.6, 1.5,
              0.0]], [CAR, CAR, 1, CAR, CAR, CAR])


def reference_sums(head, cfg, outs, gt: InstanceData) -> Dict[str, float]:
    """One sample's summed, weighted classification, box and direction
    losses and its positive count, in float64 from the base config's
    definitions: per class, anchors of that class's size with nearest-BEV
    IoU >= pos_iou_thr to a box of that class, or the best for a box (>=
    min_pos_iou), are positive, < neg_iou_thr negative, others ignored;
    sigmoid focal loss (alpha 0.25, gamma 2) over every non-ignored anchor;
    smooth L1 (beta 1/9, weight 0.5) of the deltas with the yaw as sin(a -
    b); cross entropy (weight 0.2) of the direction bin of the box's yaw."""
    anchors = head.prior_generator.grid_anchors([BEV_HW], device='cpu')[0]
    anchors = anchors.reshape(-1, 3, 2, 7).double()  # cell, size, rotation
    logits = outs[0][0][0].permute(1, 2, 0).reshape(-1, 3, 2, 3).double()
    deltas = outs[1][0][0].permute(1, 2, 0).reshape(-1, 3, 2, 7).double()
    dirs = outs[2][0][0].permute(1, 2, 0).reshape(-1, 3, 2, 2).double()
    iou = TASK_UTILS.build(dict(type='BboxOverlapsNearest3D'))
    boxes, labels = gt.bboxes_3d.tensor.double(), gt.labels_3d
    sums = dict(cls=0., box=0., dir=0., num_pos=0)
    for k, assigner in enumerate(cfg.train_cfg.assigner):
        cls_anchors = anchors[:, k].reshape(-1, 7)
        cls_logits = logits[:, k].reshape(-1, 3)
        target = torch.zeros_like(cls_logits)
        weight = torch.ones(len(cls_anchors), dtype=torch.float64)
        cls_boxes = boxes[labels == k]
        if len(cls_boxes):
            overlaps = iou(cls_anchors.float(), cls_boxes.float()).double()
            best, owner = overlaps.max(1)
            positive = best >= assigner.pos_iou_thr
            weight[(best >= assigner.neg_iou_thr) & ~positive] = 0
            for g in range(len(cls_boxes)):
                top = overlaps[:, g].max()
                if top >= assigner.min_pos_iou:
                    hit = overlaps[:, g] == top
                    positive |= hit
                    owner[hit] = g
            weight[positive] = 1
            target[positive, k] = 1
            pos_anchors = cls_anchors[positive]
            pos_boxes = cls_boxes[owner[positive]]
            pred = deltas[:, k].reshape(-1, 7)[positive].clone()
            goal = head.bbox_coder.encode(pos_anchors, pos_boxes)
            pred[:,
                 6], goal[:,
                          6] = (torch.sin(pred[:, 6]) * torch.cos(goal[:, 6]),
                                torch.cos(pred[:, 6]) * torch.sin(goal[:, 6]))
            diff = (pred - goal).abs()
            beta = 1.0 / 9.0
            smooth_l1 = torch.where(diff < beta, 0.5 * diff**2 / beta,
                                    diff - 0.5 * beta)
            sums['box'] += 0.5 * float(smooth_l1.sum())
            yaw = pos_boxes[:, 6] - head.dir_offset
            bins = torch.floor(torch.remainder(yaw, 2 * math.pi) /
                               math.pi).long().clamp(0, 1)
            direction = F.cross_entropy(
                dirs[:, k].reshape(-1, 2)[positive], bins, reduction='sum')
            sums['dir'] += 0.2 * float(direction)
            sums['num_pos'] += int(positive.sum())
        prob = torch.sigmoid(cls_logits)
        focal = torch.where(target > 0,
                            -0.25 * (1 - prob)**2 * F.logsigmoid(cls_logits),
                            -0.75 * prob**2 * F.logsigmoid(-cls_logits))
        sums['cls'] += float((focal.sum(1) * weight).sum())
    return sums


#: the head sums ~2e5 float32 focal terms (pairwise: ~log2(n) * 6e-8)
SUM_RTOL = 1e-5


def test_loss_normalizers_by_hand(cfg, head):
    """The authors' normalizers, ``n + 10`` for the classification and
    ``max(n, 10)`` for the box and direction losses, ``n = sum_i max(P_i,
    1)``, on a batch of 2 (``n = 12``: unclamped), each sample alone (``n =
    3, 9``: clamped) and a sample beside an empty one (counted as 1); with
    the defaults (offset 0, minimum 1) all four divide by ``n``."""
    torch.manual_seed(3)
    outs = [[0.5 * torch.randn(2, c, *BEV_HW)] for c in (18, 42, 12)]
    gts = [gt_instances(*SAMPLE_A), gt_instances(*SAMPLE_B)]
    empty = gt_instances(torch.zeros(0, 7).tolist(), [])

    def sample(i):
        return [[level[0][i:i + 1]] for level in outs]

    refs = [
        reference_sums(head, cfg, sample(i), gt) for i, gt in enumerate(gts)
    ]
    ref_empty = reference_sums(head, cfg, sample(1), empty)
    assert [r['num_pos'] for r in refs] == [3, 9]
    assert ref_empty['num_pos'] == 0 and ref_empty['box'] == 0

    def check(batch_outs, batch_gts, batch_refs, offset, minimum):
        losses = head.loss_by_feat(*batch_outs, copy.deepcopy(batch_gts),
                                   [dict() for _ in batch_gts])
        n = sum(max(r['num_pos'], 1) for r in batch_refs)
        expected = dict(
            loss_cls=sum(r['cls'] for r in batch_refs) / (n + offset),
            loss_bbox=sum(r['box'] for r in batch_refs) / max(n, minimum),
            loss_dir=sum(r['dir'] for r in batch_refs) / max(n, minimum))
        for key, value in expected.items():
            assert float(losses[key][0]) == pytest.approx(
                value, rel=SUM_RTOL), (key, n)

    both = [[torch.cat([sample(0)[k][0], sample(1)[k][0]])] for k in range(3)]
    for offset, minimum in ((10.0, 10.0), (0.0, 1.0)):
        head.cls_normalizer_offset, head.reg_normalizer_min = offset, minimum
        check(outs, gts, refs, offset, minimum)
        check(sample(0), gts[:1], refs[:1], offset, minimum)
        check(sample(1), gts[1:], refs[1:], offset, minimum)
        check(both, [gts[0], empty], [refs[0], ref_empty], offset, minimum)


def _normalizers_on_rank(rank: int, store: str, counts: List[List[int]],
                         out: str) -> None:
    torch_dist.init_process_group(
        'gloo', init_method=f'file://{store}', rank=rank, world_size=2)
    try:
        results = [[
            float(v) for v in loss_normalizers(pair[rank], 10.0, 10.0,
                                               torch.device('cpu'))
        ] for pair in counts]
        torch.save(results, f'{out}{rank}.pt')
    finally:
        torch_dist.destroy_process_group()


def test_loss_normalizers_average_over_ranks(tmp_path):
    """Two gloo processes with different positive counts both divide by
    their mean (+ 10 for the classification, clamped to >= 10 for the
    others), as the authors' all-reduced normalizer; one process divides by
    its own count. The processes are forked (the modules are loaded)."""
    cpu = torch.device('cpu')
    assert [float(v)
            for v in loss_normalizers(3, 10.0, 10.0, cpu)] == [13.0, 10.0]
    assert [float(v)
            for v in loss_normalizers(12, 10.0, 10.0, cpu)] == [22.0, 12.0]
    counts = [[3, 8], [12, 21]]
    torch_mp.start_processes(
        _normalizers_on_rank,
        args=(str(tmp_path / 'store'), counts, str(tmp_path / 'rank')),
        nprocs=2,
        start_method='fork')
    for rank in range(2):
        results = torch.load(tmp_path / f'rank{rank}.pt')
        assert results == [[15.5, 10.0], [26.5, 16.5]], rank
