# The released synthetic model (checkpoints/dfm_tiny_synthetic.pth, its
# commands in checkpoints/README.md): the study's tiny DfM (fused
# point-wise, the paper's recipe) with a range fitted to the synthetic
# scenes and BEV cells small enough for pedestrians and cyclists, trained
# longer on a larger split:
#   python tools/make_synthetic_kitti.py --out-dir \
#       data/synthetic_kitti_release --num-train 400 --num-val 40 \
#       --seed 21 --image-scale 0.5 --max-object-depth 25 \
#       --static-camera-fraction 0.25
#   python tools/create_data.py kitti --root-path data/synthetic_kitti_release
# The renderer places objects up to 25.5 m deep and 22 m to the side, so
# depth (BEV x) spans [2, 30.8] m and the width +-22.4 m: 16 coarse / 64 fine
# depth bins every 1.92 / 0.46 m (the study's: 3.84 / 0.91 m over
# [2, 59.6]) and 0.4 m BEV cells (the study's 0.8 m: a pedestrian is then
# 2 x 1.5 cells instead of under one), 72 x 112 x 10 voxels (BEVHourglass needs multiples of 4).
_base_ = ['./dfm_tiny_1xb2-240i_synthetic-study.py']
custom_imports = dict(imports=['dfm'], allow_failed_imports=False)

data_root = 'data/synthetic_kitti_release/'
depth_range = (2.0, 30.8)
point_cloud_range = [2.0, -22.4, -3.0, 30.8, 22.4, 1.0]
voxel_size = [0.4, 0.4, 0.4]
ground_z = -1.65
max_iters = 2800

model = dict(
    depth_bins=dict(min=depth_range[0], max=depth_range[1]),
    voxel_lifting=dict(
        point_cloud_range=point_cloud_range, voxel_size=voxel_size),
    bbox_head=dict(
        anchor_generator=dict(ranges=[[
            point_cloud_range[0], point_cloud_range[1], ground_z,
            point_cloud_range[3], point_cloud_range[4], ground_z
        ]] * 3)))


def _with_range(pipeline):
    return [
        dict(t, point_cloud_range=point_cloud_range)
        if 'point_cloud_range' in t else t for t in pipeline
    ]


train_dataloader = dict(
    dataset=dict(
        data_root=data_root,
        pipeline=_with_range(_base_.train_dataloader.dataset.pipeline)))
val_dataloader = dict(
    dataset=dict(
        data_root=data_root,
        pipeline=_with_range(_base_.val_dataloader.dataset.pipeline)))
test_dataloader = val_dataloader
val_evaluator = [
    dict(_base_.val_evaluator[0], ann_file=data_root + 'kitti_infos_val.pkl'),
    dict(_base_.val_evaluator[1], depth_range=depth_range),
    dict(
        _base_.val_evaluator[2],
        ann_file=data_root + 'kitti_infos_val.pkl',
        moving_flags_file=data_root + 'synthetic_kitti.json')
]
test_evaluator = val_evaluator

# lr 1e-3 -> 1e-4 at 5/6 of the schedule; a checkpoint every 250 iterations
# (resume with tools/train.py --resume), the val split every 500 for the
# learning curves (tools/plot_learning_curves.py)
train_cfg = dict(max_iters=max_iters, val_interval=500)
param_scheduler = [
    dict(
        type='MultiStepLR',
        begin=0,
        end=max_iters,
        by_epoch=False,
        milestones=[2400],
        gamma=0.1)
]
default_hooks = dict(
    checkpoint=dict(by_epoch=False, interval=250, max_keep_ckpts=2))
