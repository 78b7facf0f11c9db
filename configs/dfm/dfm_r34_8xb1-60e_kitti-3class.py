# DfM with poses on KITTI (the paper, §4 and appendix): modified ResNet-34,
# 288 depth bins over [2, 59.6] m, 0.2 m voxels, 3 classes, one preceding
# frame (random in training, the farthest at test), 320-row bottom crop,
# flip + resize [0.95, 1.05], AdamW 1e-3 -> 1e-4 at epoch 50, 60 epochs,
# 8 GPUs x 1 sample:
#   tools/dist_train.sh configs/dfm/dfm_r34_8xb1-60e_kitti-3class.py 8
# The backbone starts from torchvision's ImageNet ResNet-34 (the stem, layer1
# and layer2 load; the 128-wide layer3/layer4 start from scratch), downloaded
# once into $TORCH_HOME/hub/checkpoints. Without internet access, download
# https://download.pytorch.org/models/resnet34-b627a593.pth elsewhere and add
#   --cfg-options model.backbone.init_cfg.checkpoint=/path/to/resnet34-b627a593.pth
# (or model.backbone.init_cfg=None to train from scratch).
_base_ = [
    '../_base_/models/dfm.py', '../_base_/datasets/kitti-temporal-3class.py',
    '../_base_/schedules/adamw-step-60e.py', '../_base_/default_runtime.py'
]
custom_imports = dict(imports=['dfm'], allow_failed_imports=False)

# The blocks that find no ImageNet weights start as the authors' do: from
# the default initialization, not as identities (zero_init_residual).
model = dict(
    backbone=dict(
        zero_init_residual=False,
        init_cfg=dict(type='Pretrained', checkpoint='torchvision://resnet34')))

# one sample per GPU: synchronize the backbone's BatchNorm over the GPUs
# (mmengine converts it in distributed runs only; CPU runs need sync_bn=None)
sync_bn = 'torch'
default_hooks = dict(checkpoint=dict(interval=5))
