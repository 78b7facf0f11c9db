"""The LiDAR teacher of DfM's imitation loss (LIGA-Stereo's, kept by DfM:
paper appendix "Training Loss").

A SECOND-style detector on the student's BEV frame and voxel grid: the
LiDAR points are mapped into the BEV frame with each sample's ``lidar2cam``
(which carries the flip of the image augmentation), hard-voxelized, averaged
per voxel (``HardSimpleVFE``), encoded by a 3D encoder (``voxel_encoders``)
whose output volume lies on exactly the grid of the student's
``StereoVolumeToVoxel``, averaged over ``height_pool`` height cells, its
height folded into channels, and passed through DfM's ``BEVHourglass`` and
``DfMAnchor3DHead``. :meth:`DfMLiDARTeacher.extract_feat` returns the two
features the student imitates: ``volume`` and ``bev``.
"""
from typing import Dict, List, Sequence, Tuple

import torch
import torch.nn.functional as F
from mmcv.ops import Voxelization
from mmdet3d.models.detectors import Base3DDetector
from mmdet3d.registry import MODELS
from mmdet3d.structures.det3d_data_sample import SampleList
from mmdet3d.utils import ConfigType, OptConfigType, OptMultiConfig
from torch import Tensor

from ...geometry.box_frames import BEV2CAM
from ..detectors.checks import check_anchor_ranges
from ..lifting.voxel_lifting import voxel_grid_shape


def _same(given, value) -> bool:
    if isinstance(value, (list, tuple)):
        return isinstance(given, (list, tuple)) and list(given) == list(value)
    return given == value


def _filled(cfg: dict, values: dict, owner: str) -> dict:
    """``cfg`` with the fields the teacher derives; a field the config sets
    to another value is an error."""
    cfg = dict(cfg)
    for key, value in values.items():
        given = cfg.get(key)
        if given is not None and not _same(given, value):
            raise ValueError(f'DfMLiDARTeacher: {owner}.{key} is {given}, '
                             f'but the teacher derives {value}; remove the '
                             'field or make them agree')
        cfg[key] = value
    return cfg


def lidar_points_to_bev(points: Tensor, lidar2cam: Tensor) -> Tensor:
    """LiDAR-frame points in DfM's BEV frame (``bev = cam2bev @ lidar2cam @
    lidar``, ``cam2bev`` the transpose of ``BEV2CAM``).

    Args:
        points: ``(P, C >= 3)``, ``x, y, z`` first; the other columns are
            kept.
        lidar2cam: ``(4, 4)`` LiDAR -> (augmented) camera.

    Returns:
        ``(P, C)`` points of ``points``' dtype.
    """
    if points.dim() != 2 or points.shape[1] < 3:
        raise ValueError('points: expected (P, C >= 3) xyz-first points, got '
                         f'{tuple(points.shape)}')
    if tuple(lidar2cam.shape) != (4, 4):
        raise ValueError('lidar2cam: expected (4, 4), got '
                         f'{tuple(lidar2cam.shape)}')
    cam2bev = torch.eye(4, dtype=torch.float64, device=points.device)
    cam2bev[:3, :3] = torch.tensor(
        BEV2CAM, dtype=torch.float64, device=points.device)[:3, :3].T
    lidar2bev = cam2bev @ lidar2cam.to(points.device, torch.float64)
    xyz = points[:, :3].double() @ lidar2bev[:3, :3].T + lidar2bev[:3, 3]
    return torch.cat([xyz.to(points.dtype), points[:, 3:]], dim=1)


@MODELS.register_module()
class DfMLiDARTeacher(Base3DDetector):
    """SECOND-style LiDAR detector on the student's voxel grid (see the
    module docstring).

    Args:
        point_cloud_range (list[float]): The student's
            ``[x_min, y_min, z_min, x_max, y_max, z_max]`` in the BEV frame.
        voxel_size (list[float]): The student's voxel ``(dx, dy, dz)``: the
            grid of the output volume and of the BEV features.
        voxel_layer (dict): mmcv ``Voxelization`` arguments but the range:
            ``voxel_size`` (the input grid, the output grid times the
            encoder's total stride), ``max_num_points``, ``max_voxels``
            (int or (train, test)).
        voxel_encoder (dict): e.g. ``HardSimpleVFE`` (its ``num_features``
            feeds the 3D encoder).
        middle_encoder (dict): ``DfMDenseVoxelEncoder`` (CPU) or
            ``DfMSparseVoxelEncoder`` (CUDA); ``in_channels`` and
            ``grid_shape`` are derived.
        bev_backbone (dict): ``BEVHourglass`` (``in_channels`` derived).
        bbox_head (dict): ``DfMAnchor3DHead`` (``in_channels``, train and
            test configs filled in).
        height_pool (int): Height cells averaged before the height is folded
            into channels (must divide the grid's height). Defaults to 1.
        train_cfg (dict, optional): Training config of ``bbox_head``.
        test_cfg (dict, optional): Test config of ``bbox_head``.
        data_preprocessor (dict, optional): e.g. ``Det3DDataPreprocessor``
            (without voxelization: the teacher voxelizes in the BEV frame).
        init_cfg (dict, optional): mmengine init config.
    """

    def __init__(self,
                 point_cloud_range: Sequence[float],
                 voxel_size: Sequence[float],
                 voxel_layer: ConfigType,
                 voxel_encoder: ConfigType,
                 middle_encoder: ConfigType,
                 bev_backbone: ConfigType,
                 bbox_head: ConfigType,
                 height_pool: int = 1,
                 train_cfg: OptConfigType = None,
                 test_cfg: OptConfigType = None,
                 data_preprocessor: OptConfigType = None,
                 init_cfg: OptMultiConfig = None) -> None:
        super().__init__(
            data_preprocessor=data_preprocessor, init_cfg=init_cfg)
        self.point_cloud_range = tuple(float(v) for v in point_cloud_range)
        self.voxel_size = tuple(float(v) for v in voxel_size)
        self.grid_shape = voxel_grid_shape(point_cloud_range, voxel_size)
        voxel_layer = dict(voxel_layer)
        if 'voxel_size' not in voxel_layer:
            raise ValueError('DfMLiDARTeacher: voxel_layer.voxel_size (the '
                             'input voxel size) is required')
        input_shape = voxel_grid_shape(point_cloud_range,
                                       voxel_layer['voxel_size'])
        self.voxel_layer = Voxelization(**_filled(
            voxel_layer, dict(point_cloud_range=list(self.point_cloud_range)),
            'voxel_layer'))
        self.voxel_encoder = MODELS.build(voxel_encoder)
        self.middle_encoder = MODELS.build(
            _filled(
                middle_encoder,
                dict(
                    in_channels=self.voxel_encoder.num_features,
                    grid_shape=list(input_shape)), 'middle_encoder'))
        if tuple(self.middle_encoder.output_shape) != self.grid_shape:
            raise ValueError(
                'DfMLiDARTeacher: the middle encoder turns the input grid '
                f'{input_shape} (z, y, x) of voxel_layer.voxel_size '
                f'{list(voxel_layer["voxel_size"])} into '
                f'{tuple(self.middle_encoder.output_shape)}, not the '
                f'student grid {self.grid_shape} of voxel_size '
                f'{list(voxel_size)}; adjust encoder_strides or the voxel '
                'sizes')
        if height_pool < 1 or self.grid_shape[0] % height_pool:
            raise ValueError(
                f'DfMLiDARTeacher: height_pool ({height_pool}) must be a '
                f'positive divisor of the grid height {self.grid_shape[0]}')
        self.height_pool = height_pool
        bev_channels = self.middle_encoder.out_channels * (
            self.grid_shape[0] // height_pool)
        self.bev_backbone = MODELS.build(
            _filled(bev_backbone, dict(in_channels=bev_channels),
                    'bev_backbone'))
        self.bbox_head = MODELS.build(
            _filled(
                dict(bbox_head, train_cfg=train_cfg, test_cfg=test_cfg),
                dict(in_channels=self.bev_backbone.out_channels), 'bbox_head'))
        self.train_cfg = train_cfg
        self.test_cfg = test_cfg
        check_anchor_ranges(self.bbox_head.prior_generator.ranges,
                            self.point_cloud_range)

    def voxelize(
            self, points: List[Tensor],
            batch_data_samples: SampleList) -> Tuple[Tensor, Tensor, Tensor]:
        """Hard voxelization of each sample's points in the BEV frame.

        Args:
            points: per sample ``(P_i, C)`` LiDAR-frame points.
            batch_data_samples: per-sample metainfo with ``lidar2cam``.

        Returns:
            tuple: ``voxels`` ``(M, max_num_points, C)``, ``num_points``
            ``(M,)`` and ``coors`` ``(M, 4)`` ``(batch, z, y, x)``.
        """
        if len(points) != len(batch_data_samples):
            raise ValueError(f'DfMLiDARTeacher: {len(points)} point clouds '
                             f'but {len(batch_data_samples)} data samples')
        voxels, coors, num_points = [], [], []
        for i, (cloud, sample) in enumerate(zip(points, batch_data_samples)):
            if 'lidar2cam' not in sample.metainfo:
                raise ValueError(
                    f'DfMLiDARTeacher: data sample {i} has no lidar2cam in '
                    'its metainfo (pack it with PackDfMInputs)')
            lidar2cam = torch.as_tensor(sample.metainfo['lidar2cam'])
            cloud_voxels, cloud_coors, cloud_num = self.voxel_layer(
                lidar_points_to_bev(cloud, lidar2cam).contiguous())
            voxels.append(cloud_voxels)
            coors.append(F.pad(cloud_coors, (1, 0), value=i))
            num_points.append(cloud_num)
        return torch.cat(voxels), torch.cat(num_points), torch.cat(coors)

    def extract_feat(self, batch_inputs_dict: dict,
                     batch_data_samples: SampleList) -> Dict[str, Tensor]:
        """The teacher's features.

        Args:
            batch_inputs_dict (dict): ``points``: per sample ``(P_i, C)``
                LiDAR-frame points.
            batch_data_samples (list[Det3DDataSample]): With ``lidar2cam``
                in the metainfo.

        Returns:
            dict: ``encoder_volume`` ``(B, C_v, nz, ny, nx)`` (the 3D
            encoder's output, zero away from the points), ``volume`` ``(B,
            C_v, nz / height_pool, ny, nx)`` (its heights averaged: the
            volume whose heights become the BEV channels, as the student's
            ``VoxelToBEV.reduced_volume``) and ``bev`` ``(B, C_bev, ny, nx)``
            (the hourglass output).
        """
        points = batch_inputs_dict.get('points')
        if not isinstance(points, (list, tuple)):
            raise ValueError('DfMLiDARTeacher: inputs["points"] must be a '
                             'list of (P, C) point clouds (pack "points" with '
                             'PackDfMInputs)')
        voxels, num_points, coors = self.voxelize(points, batch_data_samples)
        features = self.voxel_encoder(voxels, num_points, coors)
        volume = self.middle_encoder(features, coors, len(points))
        pooled = F.avg_pool3d(volume, (self.height_pool, 1, 1)) \
            if self.height_pool > 1 else volume
        bev = self.bev_backbone(pooled.flatten(1, 2))
        return dict(encoder_volume=volume, volume=pooled, bev=bev)

    def loss(self, batch_inputs_dict: dict, batch_data_samples: SampleList,
             **kwargs) -> dict:
        """The anchor head's losses against the samples' camera boxes."""
        feats = self.extract_feat(batch_inputs_dict, batch_data_samples)
        return self.bbox_head.loss((feats['bev'], ), batch_data_samples)

    def predict(self, batch_inputs_dict: dict, batch_data_samples: SampleList,
                **kwargs) -> SampleList:
        """The samples with ``pred_instances_3d`` (camera boxes)."""
        feats = self.extract_feat(batch_inputs_dict, batch_data_samples)
        results = self.bbox_head.predict((feats['bev'], ), batch_data_samples)
        return self.add_pred_to_datasample(batch_data_samples, results)

    def _forward(self,
                 batch_inputs_dict: dict,
                 batch_data_samples: SampleList = None,
                 **kwargs) -> Tuple[List[Tensor], ...]:
        """The head's raw outputs (class scores, box deltas, direction
        logits, one entry per level)."""
        feats = self.extract_feat(batch_inputs_dict, batch_data_samples)
        return self.bbox_head((feats['bev'], ))
