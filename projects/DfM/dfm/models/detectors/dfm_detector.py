"""DfM: monocular 3D object detection with depth from motion (ECCV 2022).

The network of the paper (§4, appendix "Network Architecture") for any batch
size, wired in the paper's order; ``docs/architecture.md`` names the module
that owns each step: batch geometry (``BatchGeometry``) -> 2D backbone and
neck on all ``B * (N + 1)`` frames -> optional ego-motion (``PoseFreeHead``:
``'pose_free'`` or ``'refine'``; the cost volume warps with the detached
prediction) -> temporal cost volume -> dual-path 3D aggregation, mono/stereo
fusion, depth head -> lifting of ``concat(sem x depth, P_geo)`` to voxels,
height into channels, BEV hourglass -> anchor head.

A static camera gives a stereo volume without depth signal; a
``pose_valid=False`` frame is left out of the cost volume's average. The
depth bins and the channel counts between the parts are set once here.
"""
from functools import partial
from typing import Dict, Optional, Tuple

import torch
from mmdet3d.models.detectors import Base3DDetector
from mmdet3d.registry import MODELS
from mmdet3d.structures.det3d_data_sample import SampleList
from mmdet3d.utils import ConfigType, OptConfigType, OptMultiConfig
from torch import Tensor

from ...geometry.box_frames import cam_boxes_to_bev
from ...geometry.depth_bins import DepthBins
from ...structures import BatchGeometry, camera_gt_instances
from ..activation_checkpoint import maybe_checkpoint
from ..memory_format import channels_last_3d_convs
from .checks import check_anchor_ranges, check_multi_frame_inputs
from .part_configs import (build_aux_2d_head, build_imitation, fill_cfg,
                           prepare_part_cfgs)

#: the ``semantic_depth`` choices of :class:`DfMDetector`
SEMANTIC_DEPTHS = ('fine_detached', 'coarse')


@MODELS.register_module()
class DfMDetector(Base3DDetector):
    """The DfM detector (see the module docstring for the data flow).

    Args:
        backbone (dict): 2D backbone (e.g. ``DfMResNet``), run on all frames.
        neck (dict): ``DfMFeatureNeck``.
        aggregation (dict): ``DfMDualPathAggregation``.
        fusion (dict): ``MonoStereoFusion``; its ``mode`` (``'fused'``,
            ``'mono_only'``, ``'stereo_only'``) selects the paths built.
        depth_head (dict): ``DfMDepthHead`` with its ``loss_depth``.
        voxel_lifting (dict): ``StereoVolumeToVoxel`` (BEV-frame grid).
        voxel_to_bev (dict): ``VoxelToBEV`` (3D convs, height to channels).
        bev_backbone (dict): ``BEVHourglass``.
        bbox_head (dict): ``DfMAnchor3DHead`` (gets train/test_cfg).
        depth_bins (dict, optional): :class:`~dfm.geometry.DepthBins`
            fields; default: the paper's.
        cost_volume (dict, optional): ``TemporalCostVolume``; required
            unless ``mode='mono_only'`` (then not built).
        pose_head (dict, optional): ``PoseFreeHead`` (``'pose_free'`` or
            ``'refine'``) on the last backbone stage.
        aux_2d_head (dict, optional): ``DfMATSSHead`` on the current frame's
            semantic pyramid, trained on the projected 3D boxes.
        semantic_depth (str): The depth distribution the semantic features
            are lifted with (``sem x p`` in the voxels): ``'fine_detached'``
            (the paper's): the fine distribution (``D_f`` bins at the depth
            head's output stride) read at each voxel, without gradient, times
            the semantic map read at the voxel's pixel; ``'coarse'``: the
            coarse distribution (``D_c`` bins at the volume's stride), with
            gradient, as one ``(B, C, D_c, h, w)`` product volume. Defaults
            to ``'coarse'``.
        imitation (dict, optional): LiDAR-teacher imitation (the paper's
            appendix "Training Loss", LIGA-Stereo's): ``teacher`` (a
            ``DfMLiDARTeacher`` config or a config file),
            ``teacher_checkpoint`` (its trained checkpoint: loaded, frozen,
            eval mode) and the
            ``FeatureImitation`` fields (``pairs`` of ``'bev'``, the BEV
            hourglass output, and/or ``'volume'``, the reduced voxel volume of
            ``voxel_to_bev``). Training only: the losses
            ``loss_imitation_<pair>`` need ``inputs['points']``; inference
            never runs the teacher. Defaults to None (no imitation).
        with_cp (bool): Activation checkpointing of the heavy stages
            (backbone blocks, neck, each 3D path, fusion, fine depth loss,
            lifting + voxel convs, BEV hourglass): same gradients, less
            memory, about one more forward. Defaults to False.
        conv3d_channels_last (bool): Store the 3D convolutions' weights
            channels-last (:mod:`dfm.models.memory_format`), so that the
            volumes run channels-last through them: same values up to
            float32 summation order; oneDNN's backward of an 8-channel 3D
            conv is 3.8x faster so (the whole step's gain is not settled,
            see the README). Defaults to True.
        train_cfg (dict, optional): Training config of ``bbox_head``.
        test_cfg (dict, optional): Test config of ``bbox_head`` (NMS).
        data_preprocessor (dict, optional): e.g. ``Det3DDataPreprocessor``.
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
                 depth_bins: OptConfigType = None,
                 cost_volume: OptConfigType = None,
                 pose_head: OptConfigType = None,
                 aux_2d_head: OptConfigType = None,
                 semantic_depth: str = 'coarse',
                 imitation: OptConfigType = None,
                 with_cp: bool = False,
                 conv3d_channels_last: bool = True,
                 train_cfg: OptConfigType = None,
                 test_cfg: OptConfigType = None,
                 data_preprocessor: OptConfigType = None,
                 init_cfg: OptMultiConfig = None) -> None:
        super().__init__(
            data_preprocessor=data_preprocessor, init_cfg=init_cfg)
        self.mode = fusion.get('mode', 'fused')
        self.with_stereo = self.mode != 'mono_only'
        if self.with_stereo and cost_volume is None:
            raise ValueError(f'mode {self.mode!r} uses the stereo path: '
                             'cost_volume must be configured')
        if pose_head is not None and not self.with_stereo:
            raise ValueError("DfMDetector: mode 'mono_only' uses no "
                             'ego-motion: pose_head must be None')
        if semantic_depth not in SEMANTIC_DEPTHS:
            raise ValueError(f'DfMDetector: semantic_depth must be one of '
                             f'{SEMANTIC_DEPTHS}, got {semantic_depth!r}')
        self.semantic_depth = semantic_depth
        self.depth_bins = DepthBins(**(depth_bins or {}))
        self.with_cp = with_cp
        cfgs = prepare_part_cfgs(
            dict(
                backbone=backbone,
                cost_volume=cost_volume if self.with_stereo else None,
                aggregation=aggregation,
                fusion=fusion,
                depth_head=depth_head,
                voxel_lifting=voxel_lifting,
                bev_backbone=bev_backbone), self.depth_bins, self.mode,
            with_cp)
        self.backbone = MODELS.build(cfgs['backbone'])
        self.neck = MODELS.build(neck)
        self.cost_volume = MODELS.build(
            cfgs['cost_volume']) if self.with_stereo else None
        source_strides = (1, self.depth_bins.stride)
        if self.cost_volume is not None and \
                self.cost_volume.source_stride not in source_strides:
            raise ValueError(
                'DfMDetector: cost_volume.source_stride must be 1 (the '
                "neck's full-resolution geo_full) or the volume's stride "
                f'{self.depth_bins.stride} (geo), got '
                f'{self.cost_volume.source_stride}')
        self.aggregation = MODELS.build(cfgs['aggregation'])
        path_channels = self.aggregation.out_channels
        self.fusion = MODELS.build(
            fill_cfg(cfgs['fusion'], dict(in_channels=path_channels),
                     'fusion'))
        self.depth_head = MODELS.build(
            fill_cfg(
                cfgs['depth_head'],
                dict(
                    in_channels=self.fusion.out_channels,
                    with_conv=self.fusion.volumes == 'features'),
                'depth_head'))
        self.voxel_lifting = MODELS.build(cfgs['voxel_lifting'])
        self.voxel_to_bev = MODELS.build(
            fill_cfg(
                voxel_to_bev,
                dict(in_channels=self.neck.sem_channels[-1] + path_channels),
                'voxel_to_bev'))
        self.bev_backbone = MODELS.build(
            fill_cfg(cfgs['bev_backbone'],
                     dict(in_channels=self.voxel_to_bev.out_channels),
                     'bev_backbone'))
        self.bbox_head = MODELS.build(
            fill_cfg(
                dict(bbox_head, train_cfg=train_cfg, test_cfg=test_cfg),
                dict(in_channels=self.bev_backbone.out_channels), 'bbox_head'))
        self.aux_2d_head = build_aux_2d_head(aux_2d_head, self.neck)
        self.teacher, self.imitation = build_imitation(imitation,
                                                       self.voxel_lifting)
        self.pose_head = MODELS.build(
            pose_head) if pose_head is not None else None
        self.train_cfg = train_cfg
        self.test_cfg = test_cfg
        check_anchor_ranges(self.bbox_head.prior_generator.ranges,
                            self.voxel_lifting.point_cloud_range)
        self.conv3d_channels_last = conv3d_channels_last
        if conv3d_channels_last:
            channels_last_3d_convs(self)

    def init_weights(self) -> None:
        """mmengine's initialization, run on the 3D convolutions in the
        default layout (random initializers fill memory in order): the
        initialized weights do not depend on ``conv3d_channels_last``."""
        if self.conv3d_channels_last:
            channels_last_3d_convs(self, channels_last=False)
        super().init_weights()
        if self.conv3d_channels_last:
            channels_last_3d_convs(self)

    def extract_feat(self, batch_inputs_dict: dict,
                     batch_data_samples: SampleList) -> Dict[str, object]:
        """Run the network up to the BEV features.

        Args:
            batch_inputs_dict (dict): ``imgs`` (B, N+1, 3, H, W), current
                frame first (``Det3DDataPreprocessor`` output); optional
                ``prev_frame_feats``: the preceding frames' ``frame_feats``
                (B, N, ...), not recomputed.
            batch_data_samples (list[Det3DDataSample]): Per-sample metainfo.

        Returns:
            dict: ``bev`` (B, C_bev, ny, nx), ``volume`` (B, C_v, nz', ny,
            nx) (the reduced voxel volume whose heights are the BEV
            hourglass's input channels), ``depth_logits``,
            ``depth_prob`` and ``fusion_weight`` (B, D, h, w), ``p_mono`` /
            ``p_stereo`` (B, C_p, D, h, w), ``sem_pyramid``, ``frame_feats``
            (the current frame's, (B, 1, ...), for the next step of a
            video), ``pose``, ``img_hw`` and ``geometry``.
        """
        imgs = batch_inputs_dict.get('imgs')
        check_multi_frame_inputs(imgs, len(batch_data_samples),
                                 self.with_stereo, self.mode)
        used = imgs.shape[1] if self.with_stereo else 1
        geometry = BatchGeometry.from_data_samples(
            batch_data_samples,
            used,
            imgs.device,
            require_pose=getattr(self.pose_head, 'mode', '') != 'pose_free')
        feats = self._frame_feats(imgs[:, :used],
                                  batch_inputs_dict.get('prev_frame_feats'))
        match = self.match_key
        pose = None
        if self.pose_head is not None:
            pose, geometry = self.pose_head.predict_geometry(
                feats['last_stage'], geometry)

        stereo_in = None
        if self.with_stereo:
            warped, _ = self.cost_volume.warp(
                feats[match][:, 1:],
                geometry.cam2img,
                geometry.warp_cur2prev,
                geometry.img_shape,
                frame_valid=geometry.warp_valid)
            stereo_in = (feats['geo'][:, 0], warped)
        mono_in = feats['geo'][:, 0] \
            if self.aggregation.mono_path is not None else None
        p_mono, p_stereo = self.aggregation(mono_in, stereo_in)
        p_fuse, fusion_weight = maybe_checkpoint(
            self.fusion, p_mono, p_stereo, enabled=self.with_cp)
        depth_logits = self.depth_head(p_fuse)
        depth_prob = self.depth_head.coarse_distribution(depth_logits)

        p_geo = p_stereo if p_stereo is not None else p_mono
        volume = maybe_checkpoint(
            self._lift,
            feats['sem'],
            depth_logits,
            depth_prob,
            p_geo,
            geometry.cam2img[:, 0],
            tuple(imgs.shape[-2:]),
            enabled=self.with_cp)
        bev = self.bev_backbone(self.voxel_to_bev.volume_to_bev(volume))
        return dict(
            bev=bev,
            volume=volume,
            depth_logits=depth_logits,
            depth_prob=depth_prob,
            fusion_weight=fusion_weight,
            p_mono=p_mono,
            p_stereo=p_stereo,
            sem_pyramid=feats.get('sem_pyramid'),
            frame_feats={
                match: feats[match][:, :1],
                'last_stage': feats['last_stage'][:, :1]
            },
            pose=pose,
            img_hw=tuple(imgs.shape[-2:]),
            geometry=geometry)

    @property
    def match_key(self) -> str:
        """The neck output the cost volume samples in the preceding frames:
        ``'geo_full'`` (stride 1) when the cost volume matches at full
        resolution, else ``'geo'`` (the volume's stride)."""
        if (self.cost_volume is not None
                and self.cost_volume.source_stride < self.cost_volume.stride):
            return 'geo_full'
        return 'geo'

    def _frame_feats(self,
                     frames: Tensor,
                     cached: Optional[dict] = None) -> Dict[str, Tensor]:
        """``geo`` (B, F', C, h, w), :attr:`match_key` and ``last_stage``
        of every frame (B, F, ...), ``sem`` (and ``sem_pyramid``) of the
        current one, for ``frames`` (B, F, 3, H, W); only the current frames
        are computed with ``cached`` preceding ones (then F' = 1)."""
        batch, run = frames.shape[0], 1 if cached is not None else \
            frames.shape[1]
        match = self.match_key
        backbone_feats = self.backbone(frames[:, :run].flatten(0, 1))
        feats = maybe_checkpoint(
            partial(
                self.neck,
                outputs=sorted({'geo', match, 'sem'}) +
                (['sem_pyramid'] if self.aux_2d_head is not None else []),
                semantic_index=None if run == 1 else torch.arange(
                    0, batch * run, run, device=frames.device)),
            [frames[:, :run].flatten(0, 1), *backbone_feats],
            enabled=self.with_cp)
        for key in {'geo', match}:
            feats[key] = feats[key].unflatten(0, (batch, run))
        feats['last_stage'] = backbone_feats[-1].unflatten(0, (batch, run))
        for key in (match, 'last_stage') if cached is not None else ():
            if key not in cached:
                raise ValueError(
                    f'DfMDetector: prev_frame_feats must hold {key!r} (this '
                    f'model matches on {match!r}), got {sorted(cached)}')
            if cached[key].shape[:2] != (batch, frames.shape[1] - 1):
                raise ValueError(
                    f'DfMDetector: prev_frame_feats[{key!r}] must be (B, '
                    f'{frames.shape[1] - 1}, ...), got '
                    f'{tuple(cached[key].shape)}')
            feats[key] = torch.cat([feats[key], cached[key]], dim=1)
        return feats

    def _lift(self, sem: Tensor, depth_logits: Tensor, depth_prob: Tensor,
              p_geo: Tensor, cam2img: Tensor, img_hw: Tuple[int,
                                                            int]) -> Tensor:
        """The voxel features ``concat(sem x p, p_geo)`` (see
        ``semantic_depth``) through ``voxel_to_bev``'s 3D layers: the
        reduced volume (B, C_v, nz', ny, nx).

        Args:
            sem: ``(B, C_s, h, w)`` semantic features.
            depth_logits: ``(B, D_c, h, w)`` coarse logits.
            depth_prob: ``(B, D_c, h, w)`` their coarse distribution.
            p_geo: ``(B, C_p, D_c, h, w)`` geometry volume.
            cam2img: ``(B, 4, 4)`` current-frame projections.
            img_hw: padded input size.
        """
        lifting = self.voxel_lifting
        if self.semantic_depth == 'coarse':
            voxels = lifting(
                torch.cat([sem.unsqueeze(2) * depth_prob.unsqueeze(1), p_geo],
                          dim=1),
                cam2img,
                img_hw=img_hw)
            return self.voxel_to_bev(voxels, keep_heights=True)
        # the voxel centres projected once; the semantic map and the
        # geometry volume share their stride-4 grid
        projection = lifting.project(cam2img)
        grid = lifting.grid(cam2img, tuple(sem.shape[-2:]), lifting.stride,
                            img_hw, projection)
        with torch.no_grad():
            fine = self.depth_head.fine_distribution(depth_logits, img_hw)
            out_stride = self.depth_head.out_stride
            prob = lifting(
                fine.unsqueeze(1),
                cam2img,
                grid=lifting.grid(cam2img, tuple(fine.shape[-2:]), out_stride,
                                  img_hw, projection))
        sem_voxels = lifting.sample_map(sem, cam2img, grid=grid)
        voxels = torch.cat([
            sem_voxels * prob.to(sem_voxels.dtype),
            lifting(p_geo, cam2img, grid=grid)
        ],
                           dim=1)
        return self.voxel_to_bev(voxels, keep_heights=True)

    def loss(self, batch_inputs_dict: dict, batch_data_samples: SampleList,
             **kwargs) -> dict:
        """Losses of a batch: ``loss_depth``, the 3D head's (lists over
        levels), the auxiliary head's (``*_2d``) and the pose head's."""
        feats = self.extract_feat(batch_inputs_dict, batch_data_samples)
        losses = dict(
            self.depth_head.loss(feats['depth_logits'], batch_data_samples,
                                 feats['img_hw']))
        losses.update(
            self.bbox_head.loss((feats['bev'], ), batch_data_samples))
        if self.aux_2d_head is not None:
            losses_2d = self.aux_2d_head.loss(feats['sem_pyramid'],
                                              batch_data_samples)
            losses.update({f'{k}_2d': v for k, v in losses_2d.items()})
        if self.pose_head is not None:
            losses.update(self._pose_losses(batch_inputs_dict['imgs'], feats))
        if self.imitation is not None:
            losses.update(
                self._imitation_losses(batch_inputs_dict, batch_data_samples,
                                       feats))
        return losses

    def _imitation_losses(self, batch_inputs_dict: dict,
                          batch_data_samples: SampleList,
                          feats: dict) -> Dict[str, Tensor]:
        """``loss_imitation_<pair>``: the student's ``bev`` / ``volume``
        against the frozen LiDAR teacher's, inside the ground-truth boxes."""
        points = batch_inputs_dict.get('points')
        if points is None:
            raise ValueError(
                "DfMDetector: the imitation loss needs inputs['points'] (add "
                "'points' to the keys of PackDfMInputs in the train pipeline)")
        boxes, _ = camera_gt_instances(batch_data_samples)
        gt_bev = [cam_boxes_to_bev(b.to(feats['bev'].device)) for b in boxes]
        return self.imitation(
            dict(bev=feats['bev'], volume=feats['volume']),
            self.teacher(points, batch_data_samples), gt_bev)

    def _pose_losses(self, imgs: Tensor, feats: dict) -> Dict[str, Tensor]:
        """Losses of the pose head, with the current frame's predicted depth
        at image resolution for its photometric loss."""
        photometric = self.pose_head.loss_photometric_cfg
        depth = None
        if photometric is not None:
            with torch.set_grad_enabled(not photometric['detach_depth']):
                depth = self.depth_head.predict_depth_map(
                    feats['depth_logits'], feats['img_hw'])
        return self.pose_head.loss_from_geometry(
            feats['pose'], feats['geometry'], imgs, depth,
            (self.data_preprocessor.mean, self.data_preprocessor.std))

    def predict(self,
                batch_inputs_dict: dict,
                batch_data_samples: SampleList,
                keep_frame_feats: bool = False,
                **kwargs) -> SampleList:
        """Detections and depth of a batch (with ``keep_frame_feats``, each
        sample also keeps its ``frame_feats`` for the next step of a video,
        see :meth:`extract_feat`).

        Returns:
            list[Det3DDataSample]: The samples with ``pred_instances_3d``
            (camera boxes, ``scores_3d``, ``labels_3d``), ``pred_depth_map``
            (H, W), ``pred_fusion_weight`` (h, w) (not for the 'shared'
            fusion), cropped to ``img_shape``, and with a pose head
            ``pred_cur2prev`` (N, 4, 4) float64.
        """
        feats = self.extract_feat(batch_inputs_dict, batch_data_samples)
        results = self.bbox_head.predict((feats['bev'], ), batch_data_samples)
        self.add_pred_to_datasample(batch_data_samples, results)
        depth = self.depth_head.predict_depth_map(feats['depth_logits'],
                                                  feats['img_hw'])
        weight_map = None
        if feats['fusion_weight'] is not None:
            weight_map = self.fusion.weight_map(feats['fusion_weight'],
                                                feats['depth_prob'])
        geometry: BatchGeometry = feats['geometry']
        stride = self.depth_bins.stride
        for i, sample in enumerate(batch_data_samples):
            height, width = geometry.img_shape[i].tolist()
            sample.pred_depth_map = depth[i, :height, :width]
            if feats['pose'] is not None:
                sample.pred_cur2prev = geometry.warp_cur2prev[i]
            if keep_frame_feats:
                sample.frame_feats = {
                    k: v[i:i + 1]
                    for k, v in feats['frame_feats'].items()
                }
            if weight_map is not None:
                sample.pred_fusion_weight = weight_map[
                    i, :-(-height // stride), :-(-width // stride)]
        return batch_data_samples

    def _forward(self,
                 batch_inputs_dict: dict,
                 batch_data_samples: Optional[SampleList] = None,
                 **kwargs) -> Dict[str, object]:
        """Network outputs without post-processing.

        Returns:
            dict: ``cls_scores``, ``bbox_preds``, ``dir_cls_preds`` (per BEV
            level, (B, A * K, ny, nx)), ``depth_logits`` and
            ``fusion_weight`` (B, D, h, w), ``outs_2d`` (auxiliary head) and
            ``cur2prev`` (B, N, 4, 4) (pose head).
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
