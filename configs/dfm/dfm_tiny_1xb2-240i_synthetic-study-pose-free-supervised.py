# Study variant: pose-free at test time, but the pose head also trained with
# the L1 pose loss against the dataset pose (the paper's pose-free
# baseline, Table "pose-free designs": translation + unit-quaternion L1).
_base_ = ['./dfm_tiny_1xb2-240i_synthetic-study-pose-free.py']
model = dict(
    pose_head=dict(
        loss_pose=dict(
            _delete_=True, translation_weight=1.0, rotation_weight=1.0)))
