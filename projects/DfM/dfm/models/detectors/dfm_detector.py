"""DfM: monocular 3D object detection with depth from motion (ECCV 2022).

The whole network of the paper (§4 and the appendix "Network
Architecture"), for any batch size:

1. A shared 2D backbone + neck on all frames at once (``B * (N + 1)``
   images): the geometric feature ``geo`` (B, 32, h, w) of every frame for
   matching and, for the current frames only, the semantic feature ``sem``
   (B, 32, h, w) (and its pyramid, when the auxiliary 2D head is built),
   ``h, w = ceil(H / 4), ceil(W / 4)``; the neck's full-resolution
   ``geo_full`` is not computed.
2. The plane-sweep volumes over ``D`` coarse depths: the monocular volume is
   the current ``geo`` along ``D``, the stereo volume is ``concat(current
   geo, preceding geo warped to each depth)``; both are consumed in their
   factored forms (``SplitConv3d``), never materialized.
3. Dual-path 3D aggregation -> ``P_mono``, ``P_stereo`` (B, C_p, D, h, w),
   mono/stereo fusion -> ``P_fuse`` and the stereo weight, depth head ->
   coarse depth logits (B, D, h, w).
4. Lifting: ``concat(sem x softmax(logits), P_geo)`` (B, C_sem + C_p, D, h,
   w) sampled at the voxel centres of the BEV-frame grid -> (B, C, nz, ny,
   nx) -> 3D convs, height into channels -> BEV hourglass -> anchor head.
   ``P_geo`` is ``P_stereo`` (``P_mono`` in ``mode='mono_only'``, which has
   no stereo path).

Ego-motion (``pose_head``, optional, a ``PoseFreeHead``; paper §4.4): the
head reads the last backbone stage of the current and of each preceding
frame and predicts ``cur2prev``, which the cost volume then uses:

- ``'pose_free'``: the predicted pose replaces the dataset's; no pose is
  read from the metainfo at test time (when present it is only the target of
  an optional ``loss_pose``), and frames with ``pose_valid=False`` are warped
  with the predicted pose like any other.
- ``'refine'``: the prediction is a correction composed with the given
  metainfo ``cur2prev`` (``pose_valid=False`` placeholders pass through
  unchanged and stay invalid).

The head is trained by its own losses only (the self-supervised
photometric loss on the current frame's predicted depth, and/or the L1
pose loss against metainfo ``cur2prev_exact`` when present, else
``cur2prev``): the pose handed to the cost volume is detached, so the depth
and detection losses do not move it. Predictions then carry
``pred_cur2prev`` (N, 4, 4).

Geometry per sample comes from the metainfo of the data pipeline
(``projects/DfM/docs/conventions.md``): ``cam2img`` (N+1 frames, augmented),
``cur2prev`` (N), ``pose_valid`` (N; all True when absent), ``img_shape``.
They are stacked into tensors once per batch; no step loops over the
samples except the collation of per-sample targets and mmdet3d's
per-sample NMS.

Special cases:

- Static camera (``cur2prev`` = identity, the current image standing in for
  the preceding one): every depth hypothesis reprojects a pixel onto itself,
  so the warped features equal the current ones at every depth; the stereo
  volume is constant along ``D`` and carries no depth signal (the fusion
  can fall back on the monocular path). All values stay finite.
- ``pose_valid=False`` frames (a preceding image whose pose is unknown,
  ``cur2prev`` an identity placeholder): the frame is treated as invalid at
  every depth, i.e. its warped features are zero and it is left out of the
  average over preceding frames. With one preceding frame the stereo volume
  is then ``concat(current geo, 0)``: constant along ``D``, uninformative, as
  for a static camera.

Boxes: the dataset's ``CameraInstance3DBoxes`` (``box_type_3d='Camera'``)
are converted to ``LiDARInstance3DBoxes`` of the BEV frame by the pure
rotation ``inv(BEV2CAM)`` for the anchor head, and its predictions back to
``CameraInstance3DBoxes`` in the (augmented) camera frame of the sample
(``pred_instances_3d``: ``bboxes_3d``, ``scores_3d``, ``labels_3d``, as
mmdet3d's ``KittiMetric`` reads them). The prediction also holds
``pred_depth_map`` (H, W) (the expected depth, metres, read by
``DfMDepthMetric``) and ``pred_fusion_weight`` (h, w) (the stereo weight
averaged over depth under the depth distribution; absent for the 'shared'
fusion, which has no weight).
"""
from typing import Dict, List, Tuple

import numpy as np
import torch
from mmdet3d.models.detectors import Base3DDetector
from mmdet3d.registry import MODELS
from mmdet3d.structures import (Box3DMode, CameraInstance3DBoxes,
                                LiDARInstance3DBoxes)
from mmdet3d.structures.det3d_data_sample import SampleList
from mmdet3d.utils import ConfigType, OptConfigType, OptMultiConfig
from mmengine.structures import InstanceData
from torch import Tensor

from ..lifting.voxel_lifting import BEV2CAM
from ..pose.photometric import denormalize_images

# Corners nearer than this (metres of depth) make a 3D box's image
# projection unbounded; such boxes give no 2D target.
MIN_CORNER_DEPTH = 0.1


def cam_boxes_to_bev(boxes: CameraInstance3DBoxes) -> LiDARInstance3DBoxes:
    """Camera boxes -> ``LiDARInstance3DBoxes`` of the BEV frame.

    The BEV frame is a pure rotation of the camera frame (``BEV2CAM``), so
    the conversion is exact: the boxes have the same corners.

    Args:
        boxes (CameraInstance3DBoxes): (M, 7) camera boxes.

    Returns:
        LiDARInstance3DBoxes: (M, 7) boxes in the BEV frame.
    """
    if not isinstance(boxes, CameraInstance3DBoxes):
        raise ValueError('expected CameraInstance3DBoxes (box_type_3d='
                         f'"Camera"), got {type(boxes).__name__}')
    cam2bev = boxes.tensor.new_tensor(BEV2CAM)[:3, :3].T
    return boxes.convert_to(Box3DMode.LIDAR, rt_mat=cam2bev)


def bev_boxes_to_cam(boxes: LiDARInstance3DBoxes) -> CameraInstance3DBoxes:
    """``LiDARInstance3DBoxes`` of the BEV frame -> camera boxes (the inverse
    of :func:`cam_boxes_to_bev`)."""
    if not isinstance(boxes, LiDARInstance3DBoxes):
        raise ValueError('expected LiDARInstance3DBoxes in the BEV frame, '
                         f'got {type(boxes).__name__}')
    bev2cam = boxes.tensor.new_tensor(BEV2CAM)[:3, :3]
    return boxes.convert_to(Box3DMode.CAM, rt_mat=bev2cam)


def boxes_3d_to_2d(corners: Tensor, cam2img: Tensor,
                   img_shape: Tensor) -> Tuple[Tensor, Tensor]:
    """Image boxes of 3D boxes: the projected corners' extent, clipped.

    Args:
        corners (Tensor): (M, 8, 3) camera-frame corners.
        cam2img (Tensor): (M, 4, 4) projection of each box's image.
        img_shape (Tensor): (M, 2) ``(H, W)`` of each box's image.

    Returns:
        tuple: ``(x1, y1, x2, y2)`` boxes (M, 4) clipped to the pixel-centre
        range ``[0, W - 1] x [0, H - 1]``, and a (M,) bool mask of the usable
        ones: every corner at depth >= ``MIN_CORNER_DEPTH`` and a positive
        area after clipping.
    """
    if corners.dim() != 3 or corners.shape[1:] != (8, 3):
        raise ValueError(f'corners: expected (M, 8, 3), got '
                         f'{tuple(corners.shape)}')
    num = corners.shape[0]
    if cam2img.shape != (num, 4, 4) or img_shape.shape != (num, 2):
        raise ValueError(f'cam2img {tuple(cam2img.shape)} and img_shape '
                         f'{tuple(img_shape.shape)} must be ({num}, 4, 4) '
                         f'and ({num}, 2)')
    mat = cam2img.double()
    hom = corners.double() @ mat[:, :3, :3].transpose(1, 2) + mat[:, None, :3,
                                                                  3]
    depth = hom[..., 2]
    in_front = (depth >= MIN_CORNER_DEPTH).all(dim=1)
    uv = hom[..., :2] / depth.clamp(min=MIN_CORNER_DEPTH)[..., None]
    upper = (img_shape.double().flip(-1) - 1)[:, None]
    uv = torch.minimum(uv.clamp(min=0), upper)
    boxes = torch.cat([uv.amin(dim=1), uv.amax(dim=1)], dim=1)
    positive = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
    usable = in_front & positive
    return boxes.to(corners.dtype), usable


@MODELS.register_module()
class DfMDetector(Base3DDetector):
    """The DfM detector (see the module docstring for the data flow).

    Args:
        backbone (dict): 2D backbone (e.g. ``DfMResNet``), run on all frames.
        neck (dict): Feature neck (``DfMFeatureNeck``) taking ``[img,
            *backbone(img)]`` and ``outputs`` / ``semantic_index`` (see
            :meth:`DfMFeatureNeck.forward`), returning ``geo`` (all frames),
            ``sem`` and, for the auxiliary 2D head, ``sem_pyramid`` (current
            frames).
        aggregation (dict): ``DfMDualPathAggregation``. Its
            ``stereo_path`` is dropped in ``mode='mono_only'`` and its
            ``mono_path`` in ``mode='stereo_only'``.
        fusion (dict): ``MonoStereoFusion``; its ``mode`` (``'fused'``,
            ``'mono_only'``, ``'stereo_only'``) selects the paths built.
        depth_head (dict): ``DfMDepthHead`` with its ``loss_depth``.
        voxel_lifting (dict): ``StereoVolumeToVoxel`` (BEV-frame grid).
        voxel_to_bev (dict): ``VoxelToBEV`` (3D convs, height to channels).
        bev_backbone (dict): ``BEVHourglass``.
        bbox_head (dict): ``DfMAnchor3DHead`` (``train_cfg`` / ``test_cfg``
            are passed to it).
        cost_volume (dict, optional): ``TemporalCostVolume``; required
            unless ``mode='mono_only'`` (then not built).
        pose_head (dict, optional): ``PoseFreeHead`` (``'pose_free'`` or
            ``'refine'``) on the last backbone stage; None: the metainfo
            ``cur2prev`` is used as given.
        aux_2d_head (dict, optional): Auxiliary 2D head on the current
            frame's semantic pyramid (e.g. ``mmdet.ATSSHead`` with its own
            ``train_cfg``), trained on the 2D boxes of the projected 3D
            boxes. None: not built.
        train_cfg (dict, optional): Training config of ``bbox_head``
            (assigners, ...).
        test_cfg (dict, optional): Test config of ``bbox_head`` (NMS).
        data_preprocessor (dict, optional): e.g. ``Det3DDataPreprocessor``
            (normalization, bottom/right padding of all frames).
        init_cfg (dict, optional): mmengine init config.
    """

    def __init__(self,
                 backbone: ConfigType,
                 neck: ConfigType,
                 aggregation: ConfigType,
                 fusion: ConfigType,
                 depth_head: ConfigType,
                 voxel_lifting: ConfigType,
                 voxel_to_bev: ConfigType,
                 bev_backbone: ConfigType,
                 bbox_head: ConfigType,
                 cost_volume: OptConfigType = None,
                 pose_head: OptConfigType = None,
                 aux_2d_head: OptConfigType = None,
                 train_cfg: OptConfigType = None,
                 test_cfg: OptConfigType = None,
                 data_preprocessor: OptConfigType = None,
                 init_cfg: OptMultiConfig = None) -> None:
        super().__init__(
            data_preprocessor=data_preprocessor, init_cfg=init_cfg)
        self.mode = fusion.get('mode', 'fused')
        aggregation = dict(aggregation)
        if self.mode == 'mono_only':
            aggregation['stereo_path'] = None
        elif self.mode == 'stereo_only':
            aggregation['mono_path'] = None
        self.with_stereo = self.mode != 'mono_only'
        if self.with_stereo and cost_volume is None:
            raise ValueError(f'mode {self.mode!r} uses the stereo path: '
                             'cost_volume must be configured')
        self.backbone = MODELS.build(backbone)
        self.neck = MODELS.build(neck)
        self.cost_volume = MODELS.build(
            cost_volume) if self.with_stereo else None
        self.aggregation = MODELS.build(aggregation)
        self.fusion = MODELS.build(fusion)
        self.depth_head = MODELS.build(depth_head)
        self.voxel_lifting = MODELS.build(voxel_lifting)
        self.voxel_to_bev = MODELS.build(voxel_to_bev)
        self.bev_backbone = MODELS.build(bev_backbone)
        bbox_head = dict(bbox_head, train_cfg=train_cfg, test_cfg=test_cfg)
        self.bbox_head = MODELS.build(bbox_head)
        self.aux_2d_head = MODELS.build(
            aux_2d_head) if aux_2d_head is not None else None
        if pose_head is not None and not self.with_stereo:
            raise ValueError("DfMDetector: mode 'mono_only' uses no "
                             'ego-motion: pose_head must be None')
        self.pose_head = MODELS.build(
            pose_head) if pose_head is not None else None
        self.train_cfg = train_cfg
        self.test_cfg = test_cfg
        self._check_consistency()

    def _check_consistency(self) -> None:
        """Raise ``ValueError`` when the parts disagree on bins, strides,
        ranges or channels."""
        head = self.depth_head
        num_bins = head.num_coarse_bins
        paths = [
            p
            for p in (self.aggregation.mono_path, self.aggregation.stereo_path)
            if p is not None
        ]
        depth_range = head.depth_range
        checks = [('aggregation num_bins', paths[0].num_bins, num_bins),
                  ('fusion num_bins', self.fusion.num_bins, num_bins),
                  ('fusion in_channels', self.fusion.in_channels,
                   paths[0].out_channels),
                  ('voxel_lifting depth_range',
                   tuple(self.voxel_lifting.depth_range), depth_range),
                  ('voxel_lifting stride', self.voxel_lifting.stride,
                   head.feat_stride)]
        if self.cost_volume is not None:
            cfg = self.cost_volume.depth_cfg
            cost_range = (float(cfg['min']), float(cfg['max']))
            checks += [('cost_volume num_bins', self.cost_volume.num_depths,
                        num_bins),
                       ('cost_volume depth range', cost_range, depth_range),
                       ('cost_volume stride', self.cost_volume.stride,
                        head.feat_stride)]
        sem_channels = self.neck.sem_channels[-1]
        checks += [
            ('voxel_to_bev in_channels', self.voxel_to_bev.conv.in_channels,
             sem_channels + paths[0].out_channels),
            ('bbox_head in_channels', self.bbox_head.in_channels,
             self.bev_backbone.out_channels),
        ]
        for name, got, expected in checks:
            if got != expected:
                raise ValueError(f'DfMDetector: {name} is {got}, expected '
                                 f'{expected} (must match the depth head / '
                                 'the feeding module)')
        num_height = self.voxel_lifting.grid_shape[0]
        bev_in = self.bev_backbone.stem.conv.in_channels
        if bev_in != self.voxel_to_bev.out_channels:
            raise ValueError(
                f'DfMDetector: bev_backbone in_channels is {bev_in}, '
                f'voxel_to_bev gives {self.voxel_to_bev.out_channels} '
                f'(mid_channels x num_height / height_stride; the voxel grid '
                f'has {num_height} height cells)')
        pcr = self.voxel_lifting.point_cloud_range
        for anchor_range in self.bbox_head.prior_generator.ranges:
            if not np.allclose([anchor_range[i] for i in (0, 1, 3, 4)],
                               [pcr[i] for i in (0, 1, 3, 4)]):
                raise ValueError(
                    f'DfMDetector: anchor range {anchor_range} must span '
                    f'the voxel grid {pcr} in x and y (anchors on the BEV '
                    'cell centres)')
        if self.aux_2d_head is not None and self.neck.sem_pyramid is None:
            raise ValueError('aux_2d_head needs the neck\'s semantic pyramid '
                             '(neck.pyramid_cfg must not be None)')

    @staticmethod
    def _meta(sample, key: str):
        if key not in sample.metainfo:
            raise ValueError(
                f'DfMDetector: data sample metainfo has no {key!r} (the '
                'multi-frame pipeline and PackDfMInputs provide it)')
        return sample.metainfo[key]

    @property
    def pose_free(self) -> bool:
        """Whether the ego-motion is predicted without any given pose."""
        return self.pose_head is not None and self.pose_head.mode == \
            'pose_free'

    @staticmethod
    def _meta_poses(sample, key: str, num_prev: int) -> np.ndarray:
        motion = np.asarray(DfMDetector._meta(sample, key), dtype=np.float64)
        if motion.shape != (num_prev, 4, 4):
            raise ValueError(f'DfMDetector: metainfo {key} must be '
                             f'({num_prev}, 4, 4), got {motion.shape}')
        return motion

    def _batch_geometry(self, batch_data_samples: SampleList, num_frames: int,
                        device: torch.device) -> dict:
        """Per-sample metainfo stacked into tensors.

        Returns:
            dict: ``cam2img`` (B, F, 4, 4) float64 (F = ``num_frames``, the
            frames used), ``img_shape`` (B, 2) long and, for F > 1,
            ``static_camera`` (B,) bool, ``pose_valid`` (B, F - 1) bool
            (all True when absent) and ``cur2prev`` (B, F - 1, 4, 4) float64
            (the given pose; absent in ``'pose_free'`` mode, where
            ``pose_target`` holds it when every sample has one, for the
            pose loss). ``cur2prev_exact`` (B, F - 1, 4, 4), when every
            sample's metainfo has it, is the pose loss target.
        """
        num_prev = num_frames - 1
        cam2img, img_shape, static, valid = [], [], [], []
        poses = dict(cur2prev=[], cur2prev_exact=[])
        for sample in batch_data_samples:
            mats = np.asarray(self._meta(sample, 'cam2img'), dtype=np.float64)
            per_frame = mats.ndim == 3 and mats.shape[1:] == (4, 4)
            if not per_frame or len(mats) < num_frames:
                raise ValueError(
                    'DfMDetector: metainfo cam2img must be a list of one 4x4 '
                    f'matrix per frame ({num_frames} used), got shape '
                    f'{mats.shape}')
            cam2img.append(mats[:num_frames])
            img_shape.append(tuple(self._meta(sample, 'img_shape'))[:2])
            if num_prev == 0:
                continue
            static.append(bool(sample.metainfo.get('static_camera', False)))
            flags = np.asarray(
                sample.metainfo.get('pose_valid', np.ones(num_prev, bool)),
                dtype=bool)
            if flags.shape != (num_prev, ):
                raise ValueError('DfMDetector: metainfo pose_valid must be '
                                 f'({num_prev},), got {flags.shape}')
            valid.append(flags)
            for key, values in poses.items():
                if key in sample.metainfo or (key == 'cur2prev'
                                              and not self.pose_free):
                    values.append(self._meta_poses(sample, key, num_prev))
        geometry = dict(
            cam2img=torch.as_tensor(np.stack(cam2img), device=device),
            img_shape=torch.as_tensor(img_shape, device=device))
        if num_prev == 0:
            return geometry
        geometry['static_camera'] = torch.as_tensor(static, device=device)
        geometry['pose_valid'] = torch.as_tensor(
            np.stack(valid), device=device)
        for key, values in poses.items():
            if len(values) == len(batch_data_samples):
                geometry[key] = torch.as_tensor(
                    np.stack(values), device=device)
        if self.pose_free and 'cur2prev' in geometry:
            geometry['pose_target'] = geometry.pop('cur2prev')
        return geometry

    def _predict_pose(self, backbone_feats: Tensor, geometry: dict) -> dict:
        """Run the pose head; put its ``cur2prev`` into ``geometry``.

        Args:
            backbone_feats (Tensor): (B, F, C, h', w') last backbone stage
                of the used frames, current first.
            geometry (dict): from :meth:`_batch_geometry`, updated in place:
                ``cur2prev`` becomes the detached prediction (and, in
                ``'pose_free'`` mode, ``pose_valid`` all True: every frame
                is warped); the given pose and validity are kept as
                ``cur2prev_given`` and ``pose_known``.

        Returns:
            dict: the head's raw output and ``cur2prev_pred`` (B, F - 1, 4,
            4) float64, differentiable.
        """
        given = geometry.get('cur2prev')
        pred = self.pose_head(backbone_feats[:, 0], backbone_feats[:, 1:])
        cur2prev_pred = self.pose_head.decode(pred, given,
                                              geometry['static_camera'],
                                              geometry['pose_valid'])
        if given is not None:
            geometry['cur2prev_given'] = given
        geometry['pose_known'] = geometry['pose_valid']
        if self.pose_free:
            geometry['pose_valid'] = torch.ones_like(geometry['pose_valid'])
        geometry['cur2prev'] = cur2prev_pred.detach()
        return dict(pred, cur2prev_pred=cur2prev_pred)

    def _stereo_warp(self, prev_geo: Tensor, geometry: dict) -> Tensor:
        """Preceding features warped to every depth and averaged over the
        frames valid there (``pose_valid`` frames only).

        Args:
            prev_geo (Tensor): (B, N, C, h, w).
            geometry (dict): from :meth:`_batch_geometry`.

        Returns:
            Tensor: (B, C, D, h, w), 0 where no frame is valid.
        """
        warped, valid = self.cost_volume.warp_frames(
            prev_geo, geometry['cam2img'], geometry['cur2prev'],
            geometry['img_shape'].cpu().numpy())
        valid = valid & geometry['pose_valid'][:, :, None, None, None]
        weight = valid.unsqueeze(2).to(warped.dtype)  # (B, N, 1, D, h, w)
        count = weight.sum(dim=1).clamp(min=1)
        return (warped * weight).sum(dim=1) / count

    def extract_feat(self, batch_inputs_dict: dict,
                     batch_data_samples: SampleList) -> Dict[str, object]:
        """Run the network up to the BEV features.

        Args:
            batch_inputs_dict (dict): ``imgs`` (B, N+1, 3, H, W), current
                frame first (``Det3DDataPreprocessor`` output).
            batch_data_samples (list[Det3DDataSample]): Per-sample metainfo.

        Returns:
            dict: ``bev`` (B, C_bev, ny, nx), ``depth_logits`` (B, D, h, w)
            coarse logits, ``depth_prob`` (B, D, h, w), ``fusion_weight``
            (B, D, h, w) or None, ``p_mono`` / ``p_stereo`` (B, C_p, D, h,
            w) or None, ``sem_pyramid`` (current frame's levels) or None,
            ``pose`` (see :meth:`_predict_pose`) or None, ``img_hw`` (H, W)
            of the batch and ``geometry``.
        """
        imgs = batch_inputs_dict.get('imgs')
        if not isinstance(imgs, Tensor) or imgs.dim() != 5:
            raise ValueError(
                'DfMDetector: inputs["imgs"] must be (B, N+1, 3, H, W) (the '
                'current frame first), got '
                f'{getattr(imgs, "shape", type(imgs).__name__)}')
        batch, num_frames = imgs.shape[:2]
        if self.with_stereo and num_frames < 2:
            raise ValueError(
                f'DfMDetector: mode {self.mode!r} needs the current and at '
                f'least one preceding frame, got {num_frames} frame(s)')
        if len(batch_data_samples) != batch:
            raise ValueError(f'DfMDetector: {batch} images but '
                             f'{len(batch_data_samples)} data samples')
        used = num_frames if self.with_stereo else 1
        geometry = self._batch_geometry(batch_data_samples, used, imgs.device)
        frames = imgs[:, :used].flatten(0, 1)  # (B * F, 3, H, W)
        # geo for every frame; sem (and its pyramid) for the current frames
        # (every used-th image) only
        outputs = ['geo', 'sem']
        if self.aux_2d_head is not None:
            outputs.append('sem_pyramid')
        current = None if used == 1 else torch.arange(
            0, batch * used, used, device=imgs.device)
        backbone_feats = self.backbone(frames)
        pose = None
        if self.pose_head is not None:
            pose = self._predict_pose(
                backbone_feats[-1].unflatten(0, (batch, used)), geometry)
        feats = self.neck([frames, *backbone_feats],
                          outputs=outputs,
                          semantic_index=current)
        geo = feats['geo'].unflatten(0, (batch, used))
        sem = feats['sem']  # (B, C_sem, h, w)
        cur_geo = geo[:, 0]

        mono_in = cur_geo if self.aggregation.mono_path is not None else None
        stereo_in = None
        if self.with_stereo:
            stereo_in = (cur_geo, self._stereo_warp(geo[:, 1:], geometry))
        p_mono, p_stereo = self.aggregation(mono_in, stereo_in)
        p_fuse, fusion_weight = self.fusion(p_mono, p_stereo)
        depth_logits = self.depth_head(p_fuse)
        depth_prob = self.depth_head.coarse_distribution(depth_logits)

        p_geo = p_stereo if p_stereo is not None else p_mono
        volume = torch.cat([sem.unsqueeze(2) * depth_prob.unsqueeze(1), p_geo],
                           dim=1)
        voxels = self.voxel_lifting(volume, geometry['cam2img'][:, 0])
        bev = self.bev_backbone(self.voxel_to_bev(voxels))

        sem_pyramid = feats.get('sem_pyramid')
        return dict(
            bev=bev,
            depth_logits=depth_logits,
            depth_prob=depth_prob,
            fusion_weight=fusion_weight,
            p_mono=p_mono,
            p_stereo=p_stereo,
            sem_pyramid=sem_pyramid,
            pose=pose,
            img_hw=tuple(imgs.shape[-2:]),
            geometry=geometry)

    @staticmethod
    def _stack_pixel_maps(batch_data_samples: SampleList, key: str,
                          img_hw: Tuple[int, int]) -> Tensor:
        """``(B, H, W)`` stack of a per-sample ``(h_i, w_i)`` map, padded
        with zeros at the bottom/right to the batch input size (as the
        data preprocessor pads the images)."""
        maps = []
        for i, sample in enumerate(batch_data_samples):
            if key not in sample:
                raise ValueError(f'DfMDetector: data sample {i} has no {key!r}'
                                 ' (PackDfMInputs keys must include '
                                 'depth_map and fg_mask for training)')
            value = sample.get(key)
            if value.dim() != 2 or value.shape[0] > img_hw[0] or (
                    value.shape[1] > img_hw[1]):
                raise ValueError(
                    f'DfMDetector: {key} of sample {i} has shape '
                    f'{tuple(value.shape)}, expected (H, W) within the '
                    f'batch input {tuple(img_hw)}')
            maps.append(value)
        out = maps[0].new_zeros((len(maps), *img_hw))
        for i, value in enumerate(maps):
            out[i, :value.shape[0], :value.shape[1]] = value
        return out

    @staticmethod
    def _gt_instances_3d(
        batch_data_samples: SampleList
    ) -> Tuple[List[CameraInstance3DBoxes], List[Tensor]]:
        """Per-sample camera boxes and labels, without ignored labels
        (< 0)."""
        boxes, labels = [], []
        for i, sample in enumerate(batch_data_samples):
            gt = sample.gt_instances_3d
            if not isinstance(gt.bboxes_3d, CameraInstance3DBoxes):
                raise ValueError(
                    f'DfMDetector: gt_instances_3d.bboxes_3d of sample {i} is '
                    f'{type(gt.bboxes_3d).__name__}; DfM needs '
                    'CameraInstance3DBoxes (dataset box_type_3d="Camera")')
            keep = gt.labels_3d >= 0
            boxes.append(gt.bboxes_3d[keep])
            labels.append(gt.labels_3d[keep])
        return boxes, labels

    def _gt_bev_instances(self, boxes: List[CameraInstance3DBoxes],
                          labels: List[Tensor],
                          device: torch.device) -> List[InstanceData]:
        """BEV-frame ground truth of the anchor head (one conversion for the
        whole batch)."""
        counts = [len(b) for b in boxes]
        bev = cam_boxes_to_bev(CameraInstance3DBoxes.cat(boxes).to(device))
        out = []
        start = 0
        for count, label in zip(counts, labels):
            out.append(
                InstanceData(
                    bboxes_3d=bev[start:start + count],
                    labels_3d=label.to(device)))
            start += count
        return out

    def _gt_2d_instances(self, boxes: List[CameraInstance3DBoxes],
                         labels: List[Tensor],
                         geometry: dict) -> List[InstanceData]:
        """2D targets of the auxiliary head: the projected 3D boxes (see
        :func:`boxes_3d_to_2d`), computed for the whole batch at once."""
        counts = torch.tensor([len(b) for b in boxes])
        device = geometry['cam2img'].device
        corners = CameraInstance3DBoxes.cat(boxes).to(device).corners
        owner = torch.repeat_interleave(
            torch.arange(len(boxes), device=device), counts.to(device))
        cam2img = geometry['cam2img'][:, 0]
        boxes_2d, usable = boxes_3d_to_2d(corners, cam2img[owner],
                                          geometry['img_shape'][owner])
        out = []
        for box, label, keep in zip(
                boxes_2d.split(counts.tolist()), labels,
                usable.split(counts.tolist())):
            out.append(
                InstanceData(bboxes=box[keep], labels=label.to(device)[keep]))
        return out

    def loss(self, batch_inputs_dict: dict, batch_data_samples: SampleList,
             **kwargs) -> dict:
        """Losses of a batch.

        Returns:
            dict: ``loss_depth``; the 3D head's ``loss_cls``, ``loss_bbox``,
            ``loss_dir`` and ``loss_iou`` (lists over BEV levels); with the
            auxiliary head ``loss_cls_2d``, ``loss_bbox_2d`` and
            ``loss_centerness_2d`` (lists over pyramid levels).
        """
        feats = self.extract_feat(batch_inputs_dict, batch_data_samples)
        img_hw = feats['img_hw']
        depth_map = self._stack_pixel_maps(batch_data_samples, 'gt_depth_map',
                                           img_hw)
        fg_mask = self._stack_pixel_maps(batch_data_samples, 'gt_fg_mask',
                                         img_hw).bool()
        losses = dict(
            self.depth_head.loss(feats['depth_logits'], depth_map, fg_mask))

        boxes, labels = self._gt_instances_3d(batch_data_samples)
        metas = [sample.metainfo for sample in batch_data_samples]
        device = feats['bev'].device
        head_out = self.bbox_head((feats['bev'], ))
        losses.update(
            self.bbox_head.loss_by_feat(
                *head_out, self._gt_bev_instances(boxes, labels, device),
                metas))

        if self.aux_2d_head is not None:
            outs_2d = self.aux_2d_head(feats['sem_pyramid'])
            losses_2d = self.aux_2d_head.loss_by_feat(
                *outs_2d,
                self._gt_2d_instances(boxes, labels, feats['geometry']), metas)
            losses.update({
                f'{name}_2d': value
                for name, value in losses_2d.items()
            })
        if self.pose_head is not None:
            losses.update(self._pose_losses(batch_inputs_dict['imgs'], feats))
        return losses

    def _pose_losses(self, imgs: Tensor, feats: dict) -> Dict[str, Tensor]:
        """Losses of the pose head (see :class:`PoseFreeHead`).

        The photometric loss synthesizes the current view from the
        preceding images (the preprocessor's normalization undone) with the
        current frame's predicted depth at image resolution (without
        gradient when the head detaches it).
        """
        geometry = feats['geometry']
        kwargs = dict(
            cur2prev=geometry.get('cur2prev_given'),
            # frames whose dataset pose is unknown have no pose target
            pose_valid=geometry['pose_known'],
            static_camera=geometry['static_camera'],
            img_shape=geometry['img_shape'])
        if self.pose_head.loss_pose_cfg is not None:
            target = geometry.get('cur2prev_exact',
                                  geometry.get('pose_target'))
            if target is None:
                raise ValueError(
                    'DfMDetector: the pose head\'s loss_pose needs a target '
                    'pose: metainfo cur2prev_exact (or, in pose_free mode, '
                    'cur2prev) for every sample')
            kwargs['gt_cur2prev'] = target
        photometric = self.pose_head.loss_photometric_cfg
        if photometric is not None:
            num_frames = geometry['cam2img'].shape[1]
            with torch.set_grad_enabled(not photometric['detach_depth']):
                depth = self.depth_head.predict_depth_map(
                    feats['depth_logits'], feats['img_hw'])
            preprocessor = self.data_preprocessor
            kwargs.update(
                imgs=denormalize_images(imgs[:, :num_frames],
                                        preprocessor.mean.flatten().tolist(),
                                        preprocessor.std.flatten().tolist()),
                depth=depth,
                cam2img=geometry['cam2img'])
        pose = feats['pose']
        return self.pose_head.loss_by_feat(pose, pose['cur2prev_pred'],
                                           **kwargs)

    def predict(self, batch_inputs_dict: dict, batch_data_samples: SampleList,
                **kwargs) -> SampleList:
        """Detections and depth of a batch.

        Returns:
            list[Det3DDataSample]: The input samples with
            ``pred_instances_3d`` (``bboxes_3d`` CameraInstance3DBoxes in the
            sample's camera frame, ``scores_3d``, ``labels_3d``), an empty
            ``pred_instances``, ``pred_depth_map`` (H, W), unless the fusion
            is 'shared', ``pred_fusion_weight`` (h, w), cropped to each
            sample's ``img_shape``, and with a pose head ``pred_cur2prev``
            (N, 4, 4) float64.
        """
        feats = self.extract_feat(batch_inputs_dict, batch_data_samples)
        metas = [sample.metainfo for sample in batch_data_samples]
        head_out = self.bbox_head((feats['bev'], ))
        results = self.bbox_head.predict_by_feat(
            *head_out, batch_input_metas=metas)
        for result in results:
            result.bboxes_3d = bev_boxes_to_cam(result.bboxes_3d)
        self.add_pred_to_datasample(batch_data_samples, results)

        depth = self.depth_head.predict_depth_map(feats['depth_logits'],
                                                  feats['img_hw'])
        weight_map = None
        if feats['fusion_weight'] is not None:
            weight_map = self.fusion.weight_map(feats['fusion_weight'],
                                                feats['depth_prob'])
        stride = self.depth_head.feat_stride
        for i, sample in enumerate(batch_data_samples):
            height, width = (int(v) for v in feats['geometry']['img_shape'][i])
            sample.pred_depth_map = depth[i, :height, :width]
            if feats['pose'] is not None:
                sample.pred_cur2prev = feats['geometry']['cur2prev'][i]
            if weight_map is not None:
                sample.pred_fusion_weight = weight_map[
                    i, :-(-height // stride), :-(-width // stride)]
        return batch_data_samples

    def _forward(self, batch_inputs_dict: dict, batch_data_samples: SampleList,
                 **kwargs) -> Dict[str, object]:
        """Network outputs without post-processing.

        Returns:
            dict: ``cls_scores``, ``bbox_preds``, ``dir_cls_preds`` (lists
            over BEV levels, each (B, A * K, ny, nx)), ``depth_logits``
            (B, D, h, w), ``fusion_weight`` (B, D, h, w) or None, with the
            auxiliary head ``outs_2d`` (its forward outputs) and with a
            pose head ``cur2prev`` (B, N, 4, 4).
        """
        feats = self.extract_feat(batch_inputs_dict, batch_data_samples)
        cls_scores, bbox_preds, dir_cls_preds = self.bbox_head(
            (feats['bev'], ))
        outs = dict(
            cls_scores=cls_scores,
            bbox_preds=bbox_preds,
            dir_cls_preds=dir_cls_preds,
            depth_logits=feats['depth_logits'],
            fusion_weight=feats['fusion_weight'])
        if self.aux_2d_head is not None:
            outs['outs_2d'] = self.aux_2d_head(feats['sem_pyramid'])
        if feats['pose'] is not None:
            outs['cur2prev'] = feats['pose']['cur2prev_pred']
        return outs


def num_parameters(module: torch.nn.Module) -> int:
    """Number of trainable parameters of a module."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
