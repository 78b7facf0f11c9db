# The synthetic study of tools/synthetic_study.py (the paper's Table 3
# ablation and the pose table): the tiny DfM, fused point-wise, on
# data/synthetic_kitti_study (rendered by that tool), a fixed schedule of
# 240 iterations of batch 2 with lr 1e-3 -> 1e-4 at iteration 200, one
# checkpoint and one evaluation at the end. The variants inherit this file.
_base_ = ['./dfm_tiny_1xb2-24e_synthetic.py']
custom_imports = dict(imports=['dfm'], allow_failed_imports=False)

data_root = 'data/synthetic_kitti_study/'
max_iters = 240
train_cfg = dict(
    _delete_=True,
    type='IterBasedTrainLoop',
    max_iters=max_iters,
    val_interval=max_iters)
param_scheduler = [
    dict(
        type='MultiStepLR',
        begin=0,
        end=max_iters,
        by_epoch=False,
        milestones=[200],
        gamma=0.1)
]
train_dataloader = dict(dataset=dict(data_root=data_root))
val_dataloader = dict(dataset=dict(data_root=data_root))
test_dataloader = val_dataloader
# + the mean fusion weight on static / moving cameras and objects (the
# variants without a weight map -- mono, stereo, shared -- drop it)
val_evaluator = [
    dict(_base_.val_evaluator[0], ann_file=data_root + 'kitti_infos_val.pkl'),
    _base_.val_evaluator[1],
    dict(
        type='DfMFusionWeightMetric',
        ann_file=data_root + 'kitti_infos_val.pkl',
        moving_flags_file=data_root + 'synthetic_kitti.json')
]
test_evaluator = val_evaluator
default_hooks = dict(
    logger=dict(interval=20),
    checkpoint=dict(by_epoch=False, interval=max_iters, max_keep_ckpts=1))
log_processor = dict(by_epoch=False, window_size=20)
