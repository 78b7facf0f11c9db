# The LiDAR teacher of the synthetic study's imitation rows
# (tools/synthetic_study.py imitation): the tiny synthetic teacher on
# data/synthetic_kitti_study, 720 iterations of batch 2 (lr x0.1 at 600),
# one checkpoint and one evaluation at the end.
_base_ = ['./second-teacher-tiny_1xb2-24e_synthetic.py']
custom_imports = dict(imports=['dfm'], allow_failed_imports=False)

data_root = 'data/synthetic_kitti_study/'
max_iters = 720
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
        milestones=[600],
        gamma=0.1)
]
train_dataloader = dict(dataset=dict(data_root=data_root))
val_dataloader = dict(dataset=dict(data_root=data_root))
test_dataloader = val_dataloader
val_evaluator = [
    dict(_base_.val_evaluator[0], ann_file=data_root + 'kitti_infos_val.pkl')
]
test_evaluator = val_evaluator
default_hooks = dict(
    logger=dict(interval=40),
    checkpoint=dict(by_epoch=False, interval=max_iters, max_keep_ckpts=1))
log_processor = dict(by_epoch=False, window_size=20)
