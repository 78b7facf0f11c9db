# The paper's schedule: AdamW (0.9, 0.999), weight decay 1e-4, lr 1e-3 for
# 50 epochs then 1e-4, 60 epochs, no warm-up; total batch 8 (8 GPUs x 1).
lr = 1e-3
optim_wrapper = dict(
    type='OptimWrapper',
    optimizer=dict(type='AdamW', lr=lr, betas=(0.9, 0.999), weight_decay=1e-4),
    clip_grad=dict(max_norm=35, norm_type=2))
param_scheduler = [
    dict(
        type='MultiStepLR',
        begin=0,
        end=60,
        by_epoch=True,
        milestones=[50],
        gamma=0.1)
]

train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=60, val_interval=5)
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')

# tools/train.py --auto-scale-lr scales lr by (total batch) / 8
auto_scale_lr = dict(enable=False, base_batch_size=8)
