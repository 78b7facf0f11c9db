# The lean config for one small GPU: activation checkpointing of the heavy
# stages (model.with_cp) and float16 mixed precision (mmengine's
# AmpOptimWrapper, CUDA only, with its loss scaler); the geometry, the
# distributions and the losses stay float32. GPU memory not measured here
# (no GPU); the CPU figures of checkpointing are in the project README.
_base_ = ['./dfm_r34_1xb1-60e_kitti-3class-lean.py']

model = dict(with_cp=True)
optim_wrapper = dict(type='AmpOptimWrapper', loss_scale='dynamic')
