# Study variant: pose-free DfM (paper §4.4). The cost volume warps with the
# ego-motion predicted by PoseFreeHead from the last backbone stage of both
# frames, learned from the self-supervised photometric loss only (no pose
# label); test needs no pose. The pose metric compares it with the exact
# synthetic pose. output_scale 0.1 (monodepth2: 0.01) lets the short
# schedule reach the ~2 m per frame of the synthetic drives.
_base_ = ['./dfm_tiny_1xb2-240i_synthetic-study.py']
model = dict(pose_head=dict(_base_.pose_head, output_scale=0.1))
val_evaluator = [*_base_.val_evaluator, dict(type='DfMPoseMetric')]
test_evaluator = val_evaluator
