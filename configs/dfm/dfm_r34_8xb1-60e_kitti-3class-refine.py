# DfM on KITTI with pose refinement: PoseFreeHead in 'refine' mode predicts
# a correction of the stored KITTI pose (off by ~0.1 deg / ~5 cm on the
# shared pair), composed as delta @ cur2prev and learned from the
# photometric loss; the cost volume warps with the refined pose. The pose
# metric's target is then the stored pose: it reports the correction size.
_base_ = ['./dfm_r34_8xb1-60e_kitti-3class.py']
model = dict(pose_head=dict(_base_.pose_head, mode='refine'))
val_evaluator = [*_base_.val_evaluator, dict(type='DfMPoseMetric')]
test_evaluator = val_evaluator
