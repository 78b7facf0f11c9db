# A tiny DfM for tests and CPU runs on small synthetic KITTI-format data:
# narrow backbone and neck, 16 coarse / 64 fine depth bins, 0.8 m BEV cells
# (0.4 m in height), the paper's ranges and losses.
_base_ = ['./dfm.py']

voxel_size = [0.8, 0.8, 0.4]
norm_cfg = dict(type='GN', num_groups=4, requires_grad=True)

model = dict(
    depth_bins=dict(num_coarse_bins=16, num_fine_bins=64),
    backbone=dict(
        depth=18, stage_channels=(16, 32, 32, 32), norm_cfg=norm_cfg),
    neck=dict(
        in_channels=(3, 16, 32, 32, 32),
        spp_channels=8,
        up_channels=(16, 8),
        geo_channels=(8, 8),
        sem_channels=(16, 8),
        pyramid_cfg=dict(out_channels=16),
        norm_cfg=norm_cfg),
    aggregation=dict(
        mono_path=dict(
            in_channels=8,
            mid_channels=8,
            out_channels=8,
            const_channels=8,
            norm_cfg=norm_cfg),
        stereo_path=dict(
            in_channels=16,
            mid_channels=8,
            out_channels=8,
            const_channels=8,
            norm_cfg=norm_cfg)),
    fusion=dict(norm_cfg=norm_cfg),
    voxel_lifting=dict(voxel_size=voxel_size),
    # 10 height cells averaged in pairs (8 x 5 = 40 BEV channels)
    voxel_to_bev=dict(
        mid_channels=8, num_height=10, height_stride=2, norm_cfg=norm_cfg),
    bev_backbone=dict(channels=16, norm_cfg=norm_cfg),
    bbox_head=dict(feat_channels=16, norm_cfg=norm_cfg),
    # half-resolution images: half the paper's 2D anchor size
    aux_2d_head=dict(
        in_channels=16,
        feat_channels=16,
        stacked_convs=1,
        norm_cfg=norm_cfg,
        anchor_generator=dict(octave_base_scale=8)),
    # CPU-sized NMS (the paper's 4096 in / 500 out): mmcv's CPU rotated NMS
    # is quadratic in the boxes per class
    test_cfg=dict(nms_pre=1000, max_num=50))
# the tiny backbone's last stage has 32 channels
pose_head = dict(
    _base_.pose_head, in_channels=32, squeeze_channels=64, mid_channels=64)
