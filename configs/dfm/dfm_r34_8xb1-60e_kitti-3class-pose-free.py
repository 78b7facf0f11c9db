# Pose-free DfM on KITTI (paper §4.4): PoseFreeHead on the last backbone
# stage predicts the ego-motion (translation + unnormalized quaternion) that
# the cost volume warps with, learned from the self-supervised photometric
# loss (SSIM + L1, smoothness 1e-3, auto-masking) on the predicted depth;
# no pose label in training, none needed at test (the KITTI test split has
# none). Preceding frames without poses are usable (require_pose=False).
_base_ = ['./dfm_r34_8xb1-60e_kitti-3class.py']
model = dict(pose_head=_base_.pose_head)
train_dataloader = dict(dataset=dict(require_pose=False))
val_dataloader = dict(dataset=dict(require_pose=False))
test_dataloader = val_dataloader
val_evaluator = [*_base_.val_evaluator, dict(type='DfMPoseMetric')]
test_evaluator = val_evaluator
