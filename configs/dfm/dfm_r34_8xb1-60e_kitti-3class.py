# DfM with poses on KITTI (the paper, §4 and appendix): modified ResNet-34,
# 288 depth bins over [2, 59.6] m, 0.2 m voxels, 3 classes, one preceding
# frame (random in training, the farthest at test), 320-row bottom crop,
# flip + resize [0.95, 1.05], AdamW 1e-3 -> 1e-4 at epoch 50, 60 epochs,
# 8 GPUs x 1 sample:
#   tools/dist_train.sh configs/dfm/dfm_r34_8xb1-60e_kitti-3class.py 8
# Trains from scratch; for ImageNet weights set
# model.backbone.init_cfg=dict(type='Pretrained', checkpoint=LOCAL_FILE).
_base_ = [
    '../_base_/models/dfm.py', '../_base_/datasets/kitti-temporal-3class.py',
    '../_base_/schedules/adamw-step-60e.py', '../_base_/default_runtime.py'
]
custom_imports = dict(imports=['dfm'], allow_failed_imports=False)

# one sample per GPU: synchronize the backbone's BatchNorm over the GPUs
# (mmengine converts it in distributed runs only; CPU runs need sync_bn=None)
sync_bn = 'torch'
default_hooks = dict(checkpoint=dict(interval=5))
