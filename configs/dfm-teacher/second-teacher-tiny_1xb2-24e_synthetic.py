# The LiDAR teacher of the tiny DfM on the synthetic KITTI-format tree (see
# configs/_base_/datasets/synthetic-kitti-3class.py), trained on the CPU:
# the KITTI teacher's design (second-teacher_8xb6-80e_kitti-3class.py) at
# the tiny model's sizes. The points are voxelized at 0.4 x 0.4 x 0.2 m,
# encoded densely (DfMDenseVoxelEncoder: the sparse network's function, on
# the CPU) to an 8-channel volume on the tiny student's 10 x 76 x 72 grid,
# pooled to 5 heights of 0.8 m, then the tiny BEV hourglass (16 channels)
# and anchor head. Schedule: the tiny student's (AdamW 1e-3, 24 epochs,
# x0.1 at epoch 20).
_base_ = [
    '../_base_/models/dfm_tiny_synthetic.py',
    '../_base_/datasets/synthetic-kitti-3class.py',
    '../_base_/schedules/adamw-step-60e.py', '../_base_/default_runtime.py'
]
custom_imports = dict(imports=['dfm'], allow_failed_imports=False)

model = dict(
    _delete_=True,
    type='DfMLiDARTeacher',
    data_preprocessor=dict(type='Det3DDataPreprocessor'),
    point_cloud_range=_base_.point_cloud_range,
    voxel_size=_base_.voxel_size,
    # input grid 20 x 152 x 144 (z, y, x)
    voxel_layer=dict(
        voxel_size=[0.4, 0.4, 0.2],
        max_num_points=5,
        max_voxels=(40000, 40000)),
    voxel_encoder=dict(type='HardSimpleVFE', num_features=3),
    middle_encoder=dict(
        type='DfMDenseVoxelEncoder',
        base_channels=8,
        encoder_channels=((8, ), (16, 16)),
        encoder_strides=(1, 2),
        out_channels=_base_.model.voxel_to_bev.mid_channels,
        norm_cfg=dict(type='BN1d', eps=1e-3, momentum=0.01)),
    height_pool=2,
    bev_backbone=_base_.model.bev_backbone,
    bbox_head=_base_.model.bbox_head,
    train_cfg=_base_.model.train_cfg,
    test_cfg=_base_.model.test_cfg)

backend_args = None
detection_range = _base_.detection_range
train_pipeline = [
    dict(
        type='LoadPointsFromFile',
        coord_type='LIDAR',
        load_dim=4,
        use_dim=4,
        backend_args=backend_args),
    # the multi-frame flip needs the images (their geometry carries it)
    dict(type='LoadMultiFrameImages', backend_args=backend_args),
    dict(type='ObjectTruncationFilter', truncation_threshold=0.98),
    dict(type='LoadAnnotations3D', with_bbox_3d=True, with_label_3d=True),
    dict(type='MultiFrameRandomFlip', prob=0.5),
    dict(
        type='PointsBEVRangeFilter',
        point_cloud_range=detection_range,
        filter_height=True),
    dict(
        type='ObjectCornerRangeFilter',
        point_cloud_range=detection_range,
        min_corners=1),
    dict(
        type='PackDfMInputs', keys=['points', 'gt_bboxes_3d', 'gt_labels_3d'])
]
test_pipeline = [
    dict(
        type='LoadPointsFromFile',
        coord_type='LIDAR',
        load_dim=4,
        use_dim=4,
        backend_args=backend_args),
    dict(
        type='PointsBEVRangeFilter',
        point_cloud_range=detection_range,
        filter_height=True),
    dict(type='PackDfMInputs', keys=['points'])
]

max_epochs = 24
train_cfg = dict(max_epochs=max_epochs, val_interval=4)
param_scheduler = [
    dict(
        type='MultiStepLR',
        begin=0,
        end=max_epochs,
        by_epoch=True,
        milestones=[20],
        gamma=0.1)
]
auto_scale_lr = dict(base_batch_size=2)

train_dataloader = dict(
    batch_size=2, num_workers=1, dataset=dict(pipeline=train_pipeline))
val_dataloader = dict(num_workers=1, dataset=dict(pipeline=test_pipeline))
test_dataloader = val_dataloader
val_evaluator = [_base_.val_evaluator[0]]
test_evaluator = val_evaluator
default_hooks = dict(logger=dict(interval=10))
log_processor = dict(window_size=10)
randomness = dict(seed=0, deterministic=False)
