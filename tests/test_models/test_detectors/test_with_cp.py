"""Activation checkpointing (``DfMDetector(with_cp=True)``) recomputes the
heavy stages in the backward pass without changing what is computed."""
import copy

import pytest
import torch
from frozen_reference import build_model, build_samples

from dfm.models.activation_checkpoint import maybe_checkpoint


def _gradients(with_cp: bool, variant: str) -> dict:
    model = build_model(variant)
    if with_cp:
        # the same weights in the checkpointed model
        cfg_model = copy.deepcopy(model)
        cfg_model.with_cp = True
        for module in cfg_model.modules():
            if hasattr(module, 'with_cp') and module is not cfg_model:
                module.with_cp = True
        model = cfg_model
    model.train()
    imgs, samples = build_samples(2 if variant == 'fused_two_prev' else 1,
                                  torch.Generator().manual_seed(7))
    data = model.data_preprocessor(
        dict(inputs=dict(img=list(imgs)), data_samples=samples), True)
    losses = model.loss(data['inputs'], data['data_samples'])
    total, _ = model.parse_losses(losses)
    total.backward()
    return {
        name: param.grad.clone()
        for name, param in model.named_parameters() if param.grad is not None
    }


@pytest.mark.numerics
def test_checkpointed_gradients_equal_plain_ones():
    """Catches a checkpointed stage that computes something else, drops a
    gradient (e.g. a non-reentrant segment whose inputs need no grad) or
    leaves a parameter out: every parameter's gradient equals the plain
    model's. The recomputation runs the same float32 kernels on the same
    shapes, so only summation order inside a kernel could differ: rtol 1e-5
    is 100x float32's epsilon."""
    for variant in ('fused_two_prev', 'pose_free'):
        plain = _gradients(False, variant)
        checkpointed = _gradients(True, variant)
        assert sorted(plain) == sorted(checkpointed)
        for name, grad in plain.items():
            torch.testing.assert_close(
                checkpointed[name], grad, rtol=1e-5, atol=1e-8, msg=name)


def test_every_heavy_stage_is_checkpointed():
    """Catches the detector's switch not reaching a part: with
    ``with_cp=True`` the backbone blocks, both aggregation paths, the depth
    head and the BEV hourglass are checkpointed (the detector itself
    checkpoints the neck, the fusion and the lifting)."""
    from frozen_reference import TINY_CONFIG
    from mmdet3d.registry import MODELS
    from mmengine.config import Config

    cfg = Config.fromfile(str(TINY_CONFIG))
    model = MODELS.build(dict(cfg.model, with_cp=True))
    parts = [
        model.backbone.layer1[0], model.aggregation.mono_path,
        model.aggregation.stereo_path, model.depth_head, model.bev_backbone
    ]
    assert all(part.with_cp for part in parts)
    assert model.with_cp


def test_maybe_checkpoint_frees_the_segment_activations():
    """Catches a checkpoint that still keeps the segment's intermediates:
    the autograd graph of a checkpointed segment saves its input only."""
    layer = torch.nn.Sequential(
        torch.nn.Linear(8, 8), torch.nn.ReLU(), torch.nn.Linear(8, 8))
    x = torch.randn(4, 8, requires_grad=True)
    saved = []
    with torch.autograd.graph.saved_tensors_hooks(
            lambda t: saved.append(t.shape) or t, lambda t: t):
        maybe_checkpoint(layer, x, enabled=True).sum()
    plain = []
    with torch.autograd.graph.saved_tensors_hooks(
            lambda t: plain.append(t.shape) or t, lambda t: t):
        maybe_checkpoint(layer, x, enabled=False).sum()
    assert len(saved) < len(plain)
    with torch.no_grad():  # no recording: the plain call
        out = maybe_checkpoint(layer, x, enabled=True)
    assert not out.requires_grad
