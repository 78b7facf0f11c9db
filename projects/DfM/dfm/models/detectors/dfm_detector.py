"""DfM: monocular 3D object detection with depth from motion (ECCV 2022).

The paper's network (§4, appendix "Network Architecture") in its order
(``docs/architecture.md`` names each step's owner): batch geometry -> 2D
backbone and neck on all frames -> ego-motion (``PoseFreeHead``, optional)
-> temporal cost volume -> dual-path 3D aggregation, fusion, depth head ->
voxels of ``concat(sem x depth, P_geo)``, BEV hourglass -> anchor head.
"""
from functools import partial
from typing import Dict, Iterator, Optional, Tuple

import torch
from mmdet3d.models.detectors import Base3DDetector
from mmdet3d.registry import MODELS
from mmdet3d.structures.det3d_data_sample import SampleList
from mmdet3d.utils import ConfigType, OptConfigType, OptMultiConfig
from torch import Tensor, nn

from ...geometry.depth_bins import DepthBins
from ...structures import BatchGeometry
from ..activation_checkpoint import maybe_checkpoint
from ..memory_format import channels_last_3d_convs, default_layout_3d_convs
from .checks import (check_detector_args, check_multi_frame_inputs,
                     checked_match_key)
from .features import DfMFeatures
from .frame_features import frame_features
from .geometric_pose_source import build_pose_sources
from .part_configs import (build_3d_parts, build_aux_2d_head, build_imitation,
                           prepare_part_cfgs)
from .predictions import add_dense_predictions


@MODELS.register_module()
class DfMDetector(Base3DDetector):
    """The DfM detector (the module docstring gives the data flow).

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
        depth_bins (dict, optional): ``DepthBins`` fields (the paper's).
        cost_volume (dict, optional): ``TemporalCostVolume`` (not built in
            ``'mono_only'``).
        pose_head (dict, optional): ``PoseFreeHead``.
        aux_2d_head (dict, optional): ``DfMATSSHead``.
        semantic_depth (str): ``p`` of the voxels' ``sem x p``:
            ``'fine_detached'`` (the paper's) or ``'coarse'``
            (``StereoVolumeToVoxel.lift_separable`` / ``lift_product``).
            Defaults to ``'coarse'``.
        imitation (dict, optional): ``teacher``, ``teacher_checkpoint`` and
            the ``FeatureImitation`` fields (training only). Defaults to
            None.
        with_cp (bool): Activation checkpointing. Defaults to False.
        conv3d_channels_last (bool): The 3D convolutions channels-last
            (:mod:`dfm.models.memory_format`). Defaults to True.
        pose_source (str, optional): The ego-motion of ``predict`` and
            ``_forward``: ``'given'``, ``'learned'`` or ``'geometric'``
            (:func:`build_pose_sources`). Defaults to None (the model's).
        geometric_pose (dict, optional): ``GeometricPoseSource`` arguments
            (with ``'geometric'``). Defaults to None.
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
                 pose_source: Optional[str] = None,
                 geometric_pose: OptConfigType = None,
                 train_cfg: OptConfigType = None,
                 test_cfg: OptConfigType = None,
                 data_preprocessor: OptConfigType = None,
                 init_cfg: OptMultiConfig = None) -> None:
        super().__init__(
            data_preprocessor=data_preprocessor, init_cfg=init_cfg)
        self.mode = fusion.get('mode', 'fused')
        self.with_stereo = self.mode != 'mono_only'
        check_detector_args(self.mode, cost_volume, pose_head, semantic_depth)
        (self.train_pose_source, self.pose_source,
         self.geometric_pose) = build_pose_sources(pose_source, geometric_pose,
                                                   self.mode, pose_head)
        self.semantic_depth, self.with_cp = semantic_depth, with_cp
        self.depth_bins = DepthBins(**(depth_bins or {}))
        self.train_cfg, self.test_cfg = train_cfg, test_cfg
        cfgs = prepare_part_cfgs(self.depth_bins, self.mode, with_cp, backbone,
                                 cost_volume, aggregation, fusion, depth_head,
                                 voxel_lifting, bev_backbone)
        self._build_parts(
            cfgs, neck, voxel_to_bev,
            dict(bbox_head, train_cfg=train_cfg, test_cfg=test_cfg),
            aux_2d_head, imitation, pose_head)
        self.conv3d_channels_last = conv3d_channels_last
        if conv3d_channels_last:
            channels_last_3d_convs(self)

    def _build_parts(self, cfgs: dict, neck: dict, voxel_to_bev: dict,
                     bbox_head: dict, aux_2d_head: OptConfigType,
                     imitation: OptConfigType,
                     pose_head: OptConfigType) -> None:
        """The parts, in this order (the random initialization follows it),
        each with the channel count of the part feeding it."""
        self.backbone = MODELS.build(cfgs['backbone'])
        self.neck = MODELS.build(neck)
        # match_key: the neck output the cost volume samples in the
        # preceding frames
        self.cost_volume, self.match_key = None, 'geo'
        if self.with_stereo:
            self.cost_volume = MODELS.build(cfgs['cost_volume'])
            self.match_key = checked_match_key(self.cost_volume.source_stride,
                                               self.depth_bins.stride)
        # what later frames of a video reuse (FrameFeatureCache)
        self.frame_feat_keys = (self.match_key, 'last_stage')
        (self.aggregation, self.fusion, self.depth_head, self.voxel_lifting,
         self.voxel_to_bev, self.bev_backbone, self.bbox_head) = \
            build_3d_parts(cfgs, voxel_to_bev, bbox_head,
                           self.neck.sem_channels[-1])
        self.aux_2d_head = build_aux_2d_head(aux_2d_head, self.neck)
        self.teacher, self.imitation = build_imitation(imitation,
                                                       self.voxel_lifting)
        self.pose_head = MODELS.build(
            pose_head) if pose_head is not None else None

    def init_weights(self) -> None:
        """mmengine's, in the default layout (see ``memory_format``)."""
        with default_layout_3d_convs(self, self.conv3d_channels_last):
            super().init_weights()

    def extract_feat(self,
                     batch_inputs_dict: dict,
                     batch_data_samples: SampleList,
                     pose_source: Optional[str] = None) -> DfMFeatures:
        """Run the network up to the BEV features.

        Args:
            batch_inputs_dict (dict): ``imgs`` (B, N+1, 3, H, W), current
                frame first; optional ``prev_frame_feats``: the preceding
                frames' ``frame_feats`` (B, N, ...), not recomputed.
            batch_data_samples (list[Det3DDataSample]): Per-sample metainfo.
            pose_source (str, optional): Where the ego-motion comes from
                (the ``pose_source`` argument's choices); None:
                ``self.pose_source``.
        """
        source = pose_source or self.pose_source
        img_hw = tuple(batch_inputs_dict['imgs'].shape[-2:])
        frames, pose, geometry = self._frames_and_pose(batch_inputs_dict,
                                                       batch_data_samples,
                                                       source)
        if source == 'geometric':
            pose, geometry = self.geometric_pose.predict(
                frames, self.match_key, geometry, batch_inputs_dict['imgs'],
                partial(self._depth_and_spread, img_hw=img_hw),
                (self.data_preprocessor.mean, self.data_preprocessor.std),
                batch_data_samples)
        p_mono, p_stereo = self.aggregation(
            *self._aggregation_inputs(frames, geometry))
        p_fuse, fusion_weight = maybe_checkpoint(
            self.fusion, p_mono, p_stereo, enabled=self.with_cp)
        depth_logits = self.depth_head(p_fuse)
        depth_prob = self.depth_head.coarse_distribution(depth_logits)
        volume = maybe_checkpoint(
            self._lift,
            frames['sem'],
            depth_logits,
            depth_prob,
            p_stereo if p_stereo is not None else p_mono,
            geometry.cam2img[:, 0],
            img_hw,
            enabled=self.with_cp)
        return DfMFeatures(
            bev=self.bev_backbone(self.voxel_to_bev.volume_to_bev(volume)),
            volume=volume,
            depth_logits=depth_logits,
            depth_prob=depth_prob,
            fusion_weight=fusion_weight,
            p_mono=p_mono,
            p_stereo=p_stereo,
            sem_pyramid=frames.get('sem_pyramid'),
            frame_feats={k: frames[k][:, :1]
                         for k in self.frame_feat_keys},
            pose=pose,
            img_hw=img_hw,
            geometry=geometry)

    def _frames_and_pose(self, batch_inputs_dict: dict,
                         batch_data_samples: SampleList,
                         pose_source: str) -> Tuple:
        """The 2D features of the used frames (:func:`frame_features`), the
        pose head's pose (with ``pose_source='learned'``, else None) and the
        batch's geometry (warping with that pose)."""
        imgs = batch_inputs_dict.get('imgs')
        check_multi_frame_inputs(imgs, len(batch_data_samples),
                                 self.with_stereo, self.mode)
        used = imgs.shape[1] if self.with_stereo else 1
        geometry = BatchGeometry.from_data_samples(
            batch_data_samples,
            used,
            imgs.device,
            require_pose=pose_source == 'given' or
            (pose_source == 'learned' and self.pose_head.mode != 'pose_free'))
        frames = frame_features(self.backbone, self.neck, imgs[:, :used],
                                self.frame_feat_keys, self.aux_2d_head
                                is not None,
                                batch_inputs_dict.get('prev_frame_feats'),
                                self.with_cp)
        if pose_source != 'learned':
            return frames, None, geometry
        return (frames,
                *self.pose_head.predict(frames['last_stage'], geometry))

    def _aggregation_inputs(self, frames: Dict[str, Tensor],
                            geometry: BatchGeometry) -> Tuple:
        """The mono path's input (the current ``geo``) and the stereo path's
        (it and the preceding frames warped to every depth; None without a
        stereo path); the aggregation reads only the paths it builds."""
        cur, stereo_in = frames['geo'][:, 0], None
        if self.with_stereo:
            warped, _ = self.cost_volume.warp(
                frames[self.match_key][:, 1:],
                geometry.cam2img,
                geometry.warp_cur2prev,
                geometry.img_shape,
                frame_valid=geometry.warp_valid)
            stereo_in = (cur, warped)
        return cur, stereo_in

    def _depth_and_spread(self, frames: Dict[str,
                                             Tensor], geometry: BatchGeometry,
                          img_hw: tuple) -> Tuple[Tensor, Tensor]:
        """``(B, H, W)`` depth map of the network up to the depth head and
        the spread of its distribution (the geometric pose's pass 1)."""
        p_fuse, _ = self.fusion(*self.aggregation(
            *self._aggregation_inputs(frames, geometry)))
        return self.depth_head.predict_depth_and_spread(
            self.depth_head(p_fuse), img_hw)

    def _lift(self, sem: Tensor, depth_logits: Tensor, depth_prob: Tensor,
              p_geo: Tensor, cam2img: Tensor, img_hw: tuple) -> Tensor:
        """The voxels ``concat(sem x p, p_geo)`` (``semantic_depth``) through
        ``voxel_to_bev``'s 3D layers: (B, C_v, nz', ny, nx)."""
        if self.semantic_depth == 'coarse':
            voxels = self.voxel_lifting.lift_product(sem, depth_prob, p_geo,
                                                     cam2img, img_hw)
        else:
            with torch.no_grad():
                fine = self.depth_head.fine_distribution(depth_logits, img_hw)
            voxels = self.voxel_lifting.lift_separable(
                sem, fine, self.depth_head.out_stride, p_geo, cam2img, img_hw)
        return self.voxel_to_bev(voxels, keep_heights=True)

    def loss(self, batch_inputs_dict: dict, batch_data_samples: SampleList,
             **kwargs) -> dict:
        """The losses of every head and loss part (:meth:`_loss_inputs`)."""
        feats = self.extract_feat(batch_inputs_dict, batch_data_samples,
                                  self.train_pose_source)
        losses = {}
        for head, args in self._loss_inputs(feats, batch_inputs_dict,
                                            batch_data_samples):
            losses.update(head.loss(*args))
        return losses

    def _loss_inputs(self, feats: DfMFeatures, inputs: dict,
                     samples: SampleList) -> Iterator[Tuple[nn.Module, tuple]]:
        """Each head and loss part with the arguments of its ``loss`` (the
        README's "Heads and losses" says why some take more)."""
        yield self.depth_head, (feats.depth_logits, samples, feats.img_hw)
        yield self.bbox_head, ((feats.bev, ), samples)
        if self.aux_2d_head is not None:
            yield self.aux_2d_head, (feats.sem_pyramid, samples)
        if self.pose_head is not None:
            depth_map = partial(self.depth_head.predict_depth_map,
                                feats.depth_logits, feats.img_hw)
            yield self.pose_head, (feats.pose, feats.geometry, inputs['imgs'],
                                   depth_map, (self.data_preprocessor.mean,
                                               self.data_preprocessor.std))
        if self.imitation is not None:
            yield self.imitation, (dict(bev=feats.bev, volume=feats.volume),
                                   inputs, samples, self.teacher)

    def predict(self,
                batch_inputs_dict: dict,
                batch_data_samples: SampleList,
                keep_frame_feats: bool = False,
                **kwargs) -> SampleList:
        """The samples with ``pred_instances_3d`` (camera boxes,
        ``scores_3d``, ``labels_3d``) and :func:`add_dense_predictions`'s
        (and with ``keep_frame_feats`` the ``frame_feats`` of a video)."""
        feats = self.extract_feat(batch_inputs_dict, batch_data_samples)
        results = self.bbox_head.predict((feats.bev, ), batch_data_samples)
        self.add_pred_to_datasample(batch_data_samples, results)
        add_dense_predictions(batch_data_samples, feats, self.depth_head,
                              self.fusion, self.depth_bins.stride,
                              keep_frame_feats)
        return batch_data_samples

    def _forward(self,
                 batch_inputs_dict: dict,
                 batch_data_samples: Optional[SampleList] = None,
                 **kwargs) -> Dict[str, object]:
        """Network outputs without post-processing: ``cls_scores``,
        ``bbox_preds``, ``dir_cls_preds`` (per BEV level, (B, A * K, ny,
        nx)), ``depth_logits`` and ``fusion_weight`` (B, D, h, w),
        ``outs_2d`` (auxiliary head), ``cur2prev`` (B, N, 4, 4) (pose)."""
        feats = self.extract_feat(batch_inputs_dict, batch_data_samples)
        outs = dict(
            zip(('cls_scores', 'bbox_preds', 'dir_cls_preds'),
                self.bbox_head((feats.bev, ))),
            depth_logits=feats.depth_logits,
            fusion_weight=feats.fusion_weight)
        if self.aux_2d_head is not None:
            outs['outs_2d'] = self.aux_2d_head(feats.sem_pyramid)
        if feats.pose is not None:
            outs['cur2prev'] = feats.pose['cur2prev_pred']
        return outs
