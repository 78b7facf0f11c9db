"""bfloat16 mixed precision on the CPU (``AutocastOptimWrapper``): the convs
run in bfloat16, the geometry, distributions and losses stay float32."""
import pytest
import torch
from frozen_reference import build_model, build_samples
from mmdet3d.registry import OPTIM_WRAPPERS
from mmengine.registry import init_default_scope

import dfm.models.cost_volume.temporal_cost_volume as cost_volume_module


def test_bf16_training_step_keeps_the_float32_islands(monkeypatch):
    """Catches autocast leaking into the plane-sweep grid, the voxel
    sampling, the 3D convolutions (CPU) or the losses (non-finite or
    bfloat16 losses), and a wrapper that does not autocast at all (backbone
    features stay float32)."""
    init_default_scope('mmdet3d')
    model = build_model('pose_free').train()
    optim_wrapper = OPTIM_WRAPPERS.build(
        dict(
            type='AutocastOptimWrapper',
            dtype='bfloat16',
            optimizer=torch.optim.AdamW(model.parameters(), lr=1e-3)))
    dtypes = {}
    real_sweep = cost_volume_module.sweep_grid_planar

    def spy_sweep(*args, **kwargs):
        grid, valid = real_sweep(*args, **kwargs)
        dtypes['plane-sweep grid'] = grid.dtype
        return grid, valid

    monkeypatch.setattr(cost_volume_module, 'sweep_grid_planar', spy_sweep)
    model.backbone.register_forward_hook(
        lambda m, i, o: dtypes.__setitem__('backbone', o[-1].dtype))
    model.voxel_lifting.register_forward_hook(
        lambda m, i, o: dtypes.__setitem__('voxels', o.dtype))
    model.aggregation.stereo_path.register_forward_hook(
        lambda m, i, o: dtypes.__setitem__('3D path', o.dtype))
    model.voxel_to_bev.register_forward_hook(
        lambda m, i, o: dtypes.__setitem__('voxel convs', o.dtype))
    imgs, samples = build_samples(1, torch.Generator().manual_seed(7))
    before = [p.detach().clone() for p in model.parameters()]
    log_vars = model.train_step(
        dict(inputs=dict(img=list(imgs)), data_samples=samples), optim_wrapper)
    # the 3D convs stay float32 on the CPU: oneDNN's bfloat16 Conv3d
    # backward corrupts the heap on the paper's volumes (torch 2.13)
    assert dtypes == {
        'backbone': torch.bfloat16,
        'plane-sweep grid': torch.float32,
        'voxels': torch.float32,
        '3D path': torch.float32,
        'voxel convs': torch.float32
    }
    for name, value in log_vars.items():
        assert torch.isfinite(torch.as_tensor(value)).all(), name
    assert 'loss_photometric' in log_vars and 'loss_depth' in log_vars
    moved = [not torch.equal(a, b) for a, b in zip(before, model.parameters())]
    assert sum(moved) > len(moved) // 2
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_bad_dtype_raises():
    """Catches float16 autocast on the CPU (unsupported) passing silently."""
    layer = torch.nn.Linear(2, 2)
    wrapper = OPTIM_WRAPPERS.build(
        dict(
            type='AutocastOptimWrapper',
            dtype='float16',
            optimizer=torch.optim.SGD(layer.parameters(), lr=0.1)))
    with pytest.raises(ValueError, match='bfloat16 only'):
        with wrapper.optim_context(layer):
            pass
    with pytest.raises(ValueError, match="'bfloat16' or 'float16'"):
        OPTIM_WRAPPERS.build(
            dict(
                type='AutocastOptimWrapper',
                dtype='int8',
                optimizer=torch.optim.SGD(layer.parameters(), lr=0.1)))
