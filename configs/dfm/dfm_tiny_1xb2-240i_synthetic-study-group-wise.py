# Study variant: group-wise fusion weights (the appendix's alternative).
_base_ = ['./dfm_tiny_1xb2-240i_synthetic-study.py']
model = dict(fusion=dict(fusion_type='group_wise'))
