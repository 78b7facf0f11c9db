# The tiny synthetic config in bfloat16 mixed precision on a CPU
# (AutocastOptimWrapper: mmengine's AmpOptimWrapper needs CUDA; bfloat16
# needs no loss scaler); the geometry, the distributions and the losses stay
# float32.
_base_ = ['./dfm_tiny_1xb2-24e_synthetic.py']

optim_wrapper = dict(type='AutocastOptimWrapper', dtype='bfloat16')
