# DfM (ECCV 2022) on KITTI: the paper's architecture (§4, appendix "Network
# Architecture"). Frames: docs/conventions.md; the BEV frame (x forward, y
# left, z up) is dfm.models.lifting.voxel_lifting.BEV2CAM.
custom_imports = dict(imports=['dfm'], allow_failed_imports=False)

class_names = ['Pedestrian', 'Cyclist', 'Car']
# depth: 288 bins of 0.2 m over [2, 59.6]; the volumes use 288 / 4 = 72 at
# stride 4 (model.depth_bins, handed by the detector to every part)
depth_range = (2.0, 59.6)
# BEV frame: depth (x) [2, 59.6], width (y) +-30.4, height (z) cam y [-1, 3]
point_cloud_range = [2.0, -30.4, -3.0, 59.6, 30.4, 1.0]
voxel_size = [0.2, 0.2, 0.2]
# anchors sit on the ground: the KITTI camera is ~1.65 m above it (cam
# y = +1.65), i.e. BEV z = -1.65, the anchors' bottom (the coder adds h / 2)
ground_z = -1.65
# GroupNorm (batch-size free, works on CPU and in CPU-distributed runs) for
# everything after the backbone; the backbone keeps BN to match ImageNet
# ResNet checkpoints (use SyncBN on multi-GPU, GN for CPU-distributed runs);
# 32 groups in the 2D and the 3D parts, as the authors' release
norm_cfg = dict(type='GN', num_groups=32, requires_grad=True)
norm_cfg_3d = dict(type='GN', num_groups=32, requires_grad=True)
backbone_norm_cfg = dict(type='BN', requires_grad=True)

model = dict(
    type='DfMDetector',
    depth_bins=dict(
        min=depth_range[0],
        max=depth_range[1],
        num_coarse_bins=72,
        num_fine_bins=288,
        stride=4),
    data_preprocessor=dict(
        type='Det3DDataPreprocessor',
        mean=[123.675, 116.28, 103.53],
        std=[58.395, 57.12, 57.375],
        bgr_to_rgb=True,
        pad_size_divisor=32),
    backbone=dict(
        type='DfMResNet',
        depth=34,
        stage_channels=(64, 128, 128, 128),
        strides=(1, 2, 1, 1),
        dilations=(1, 1, 2, 4),
        # the paper's blocks output the residual sum (no ReLU after it)
        block_with_final_relu=False,
        # no init_cfg: from scratch; the KITTI configs add torchvision's
        # ImageNet ResNet-34 (init_cfg=dict(type='Pretrained', ...))
        norm_cfg=backbone_norm_cfg),
    neck=dict(
        type='DfMFeatureNeck',
        in_channels=(3, 64, 128, 128, 128),
        spp_channels=32,
        up_channels=(64, 32),
        geo_channels=(32, 32),
        sem_channels=(128, 32),
        pyramid_cfg=dict(
            type='mmdet.FPN',
            out_channels=64,
            num_outs=5,
            start_level=0,
            add_extra_convs='on_output'),
        norm_cfg=norm_cfg),
    # the paper's matching: the preceding frames' features are read from
    # the full-resolution geometric map at the reprojected sub-pixel
    # position; the volume itself is at stride 4
    cost_volume=dict(type='TemporalCostVolume', source_stride=1),
    # each path as the authors': stem, one residual conv (x + GN(conv(x)),
    # no activation), one hourglass, no output conv; the monocular path
    # keeps a depth embedding (its input is constant along depth)
    aggregation=dict(
        type='DfMDualPathAggregation',
        mono_path=dict(
            in_channels=32,
            mid_channels=32,
            out_channels=32,
            const_channels=32,
            depth_embedding=True,
            res_block='single_conv',
            out_conv=False,
            norm_cfg=norm_cfg_3d),
        stereo_path=dict(
            in_channels=64,
            mid_channels=32,
            out_channels=32,
            const_channels=32,
            res_block='single_conv',
            out_conv=False,
            norm_cfg=norm_cfg_3d)),
    # the paper's fusion: per-path depth-logit volumes (1 channel per depth),
    # phi a 1x1 conv from their 2 D channels to D weights; the fused logits
    # are the depth head's (its channels are derived by the detector)
    fusion=dict(
        type='MonoStereoFusion',
        fusion_type='point_wise',
        mode='fused',
        volumes='logits',
        norm_cfg=norm_cfg_3d),
    depth_head=dict(
        type='DfMDepthHead',
        out_stride=1,
        loss_depth=dict(
            type='DfMDepthLoss',
            gamma=2.0,
            fg_weight=5.0,
            bg_weight=1.0,
            loss_weight=1.0)),
    # the semantic features are lifted with the fine (288-bin, full
    # resolution) distribution, detached, as the authors' code
    semantic_depth='fine_detached',
    voxel_lifting=dict(
        type='StereoVolumeToVoxel',
        point_cloud_range=point_cloud_range,
        voxel_size=voxel_size),
    # in: 32 (semantic x depth) + 32 (stereo feature) channels, derived by
    # the detector; 20 height cells averaged in groups of 4 after one 3D
    # conv (the authors': 32 x 5 = 160 BEV channels)
    voxel_to_bev=dict(
        type='VoxelToBEV',
        mid_channels=32,
        num_height=20,
        height_reduction='avg_pool',
        height_stride=4,
        norm_cfg=norm_cfg_3d),
    # the authors' (LIGA-Stereo's) BEV hourglass layout
    bev_backbone=dict(
        type='BEVHourglass', channels=64, layout='liga', norm_cfg=norm_cfg),
    bbox_head=dict(
        type='DfMAnchor3DHead',
        num_classes=3,
        feat_channels=64,
        stacked_convs=2,
        pred_kernel_size=3,
        norm_cfg=norm_cfg,
        use_direction_classifier=True,
        assign_per_class=True,
        anchor_generator=dict(
            type='AlignedAnchor3DRangeGenerator',
            ranges=[[2.0, -30.4, ground_z, 59.6, 30.4, ground_z]] * 3,
            # [l, w, h] of Pedestrian, Cyclist, Car
            sizes=[[0.8, 0.6, 1.73], [1.76, 0.6, 1.73], [3.9, 1.6, 1.56]],
            rotations=[0, 1.57],
            reshape_out=False),
        diff_rad_by_sin=True,
        bbox_coder=dict(type='DeltaXYZWLHRBBoxCoder'),
        loss_cls=dict(
            type='mmdet.FocalLoss',
            use_sigmoid=True,
            gamma=2.0,
            alpha=0.25,
            loss_weight=1.0),
        loss_bbox=dict(
            type='mmdet.SmoothL1Loss', beta=1.0 / 9.0, loss_weight=0.5),
        loss_dir=dict(
            type='mmdet.CrossEntropyLoss', use_sigmoid=False, loss_weight=0.2),
        loss_iou=dict(type='DfMRotatedIoU3DLoss', loss_weight=1.0),
        # the authors' loss normalizers (normalizer_clamp_value=10): the
        # classification loss / (num_pos + 10), the box, direction and IoU
        # losses / max(num_pos, 10), num_pos averaged over the GPUs
        cls_normalizer_offset=10.0,
        reg_normalizer_min=10.0,
        # the authors' direction classifier reads the classification tower
        dir_branch='cls'),
    aux_2d_head=dict(
        type='DfMATSSHead',
        num_classes=3,
        in_channels=64,
        feat_channels=64,
        # the authors': 4 convs per tower, one anchor per position of
        # 16 * stride = 64 ... 1024 pixels
        stacked_convs=4,
        norm_cfg=norm_cfg,
        anchor_generator=dict(
            type='mmdet.AnchorGenerator',
            ratios=[1.0],
            octave_base_scale=16,
            scales_per_octave=1,
            strides=[4, 8, 16, 32, 64]),
        bbox_coder=dict(
            type='mmdet.DeltaXYWHBBoxCoder',
            target_means=[0.0, 0.0, 0.0, 0.0],
            target_stds=[0.1, 0.1, 0.2, 0.2]),
        loss_cls=dict(
            type='mmdet.FocalLoss',
            use_sigmoid=True,
            gamma=2.0,
            alpha=0.25,
            loss_weight=1.0),
        loss_bbox=dict(type='mmdet.GIoULoss', loss_weight=2.0),
        loss_centerness=dict(
            type='mmdet.CrossEntropyLoss', use_sigmoid=True, loss_weight=1.0),
        train_cfg=dict(
            assigner=dict(
                type='mmdet.ATSSAssigner',
                topk=9,
                iou_calculator=dict(type='mmdet.BboxOverlaps2D')),
            allowed_border=-1,
            pos_weight=-1,
            debug=False)),
    train_cfg=dict(
        assigner=[
            dict(  # Pedestrian
                type='Max3DIoUAssigner',
                iou_calculator=dict(type='BboxOverlapsNearest3D'),
                pos_iou_thr=0.5,
                neg_iou_thr=0.35,
                min_pos_iou=0.35,
                ignore_iof_thr=-1),
            dict(  # Cyclist
                type='Max3DIoUAssigner',
                iou_calculator=dict(type='BboxOverlapsNearest3D'),
                pos_iou_thr=0.5,
                neg_iou_thr=0.35,
                min_pos_iou=0.35,
                ignore_iof_thr=-1),
            dict(  # Car
                type='Max3DIoUAssigner',
                iou_calculator=dict(type='BboxOverlapsNearest3D'),
                pos_iou_thr=0.6,
                neg_iou_thr=0.45,
                min_pos_iou=0.45,
                ignore_iof_thr=-1),
        ],
        allowed_border=0,
        pos_weight=-1,
        debug=False),
    test_cfg=dict(
        use_rotate_nms=True,
        nms_across_levels=False,
        nms_thr=0.25,
        score_thr=0.1,
        min_bbox_size=0,
        # the authors' values: up to 4096 boxes into the rotated NMS, 500 out
        nms_pre=4096,
        max_num=500))

# The ego-motion head of the pose-free and refine variants (paper §4.4; not
# part of the base model): monodepth2's pose decoder on the last backbone
# stage, translation + unnormalized quaternion, trained by the
# self-supervised photometric loss; those configs add
# model.pose_head=dict(pose_head, mode=...).
pose_head = dict(
    type='PoseFreeHead',
    in_channels=128,
    mode='pose_free',
    loss_pose=None,
    loss_photometric=dict())
