"""The authors' KITTI checkpoint layout (dfm.compat.official_layout) against
this project's paper config built with mmdet3d's MODELS: the parts whose
structure is the same have the same names and shapes, the counts are the
derivation's, the groups and stages cover every key, and the synthesized
state dict has the layout's shapes."""
from collections import Counter
from math import prod
from pathlib import Path

import pytest
import torch
from mmdet3d.registry import MODELS
from mmengine.config import Config
from mmengine.registry import init_default_scope

from dfm.compat import (OFFICIAL_GROUPS, STAGES, official_group,
                        official_parameter_numels, official_state_dict_shapes,
                        parameters_by_stage, stage_of,
                        synthesize_official_state_dict)

PAPER_CONFIG = (
    Path(__file__).resolve().parents[2] / 'configs' / 'dfm' /
    'dfm_r34_8xb1-60e_kitti-3class.py')


@pytest.fixture(scope='module')
def paper_cfg() -> Config:
    cfg = Config.fromfile(str(PAPER_CONFIG))
    # random weights: the ImageNet initialization would download ResNet-34
    cfg.model.backbone.init_cfg = None
    return cfg


@pytest.fixture(scope='module')
def paper_model(paper_cfg):
    init_default_scope('mmdet3d')
    return MODELS.build(paper_cfg.model)


@pytest.fixture(scope='module')
def layout():
    return official_state_dict_shapes()


def _shapes(module, prefix: str = '') -> dict:
    return {
        prefix + name: tuple(value.shape)
        for name, value in module.state_dict().items()
    }


def _params(layout, group=None) -> int:
    return sum(
        prod(shape) for name, (shape, kind) in layout.items()
        if kind == 'param' and (
            group is None or official_group(name) == group))


def test_backbone_keys_equal_ours(paper_cfg, layout):
    init_default_scope('mmdet3d')
    ours = _shapes(MODELS.build(paper_cfg.model.backbone), 'backbone.')
    theirs = {
        name: shape
        for name, (shape, _) in layout.items() if name.startswith('backbone.')
    }
    assert len(theirs) == 204
    assert theirs == ours


def test_shared_structures_equal_ours(paper_model, layout):
    """Modules with the same structure: the 3D head's towers and
    predictors (same names), the fusion's phi, the semantic pyramid."""
    ours = _shapes(paper_model)
    theirs = {name: shape for name, (shape, _) in layout.items()}
    head = paper_model.bbox_head
    anchors = head.prior_generator.num_base_anchors
    assert anchors == 3 * 2  # 3 sizes x 2 rotations
    expected = {
        'conv_cls': (anchors * head.num_classes, 64, 3, 3),
        'conv_reg': (anchors * head.box_code_size, 64, 3, 3),
        'conv_dir_cls': (anchors * 2, 64, 1, 1),
    }
    assert [shape[0] for shape in expected.values()] == [18, 42, 12]
    for predictor, shape in expected.items():
        assert theirs[f'bbox_head_3d.{predictor}.weight'] == shape
        assert ours[f'bbox_head.{predictor}.weight'] == shape
        assert theirs[f'bbox_head_3d.{predictor}.bias'] == shape[:1]
    towers = {
        name[len('bbox_head_3d.'):]: shape
        for name, shape in theirs.items()
        if name.startswith('bbox_head_3d.') and '_convs.' in name
    }
    assert len(towers) == 12
    assert towers == {
        name[len('bbox_head.'):]: shape
        for name, shape in ours.items()
        if name.startswith('bbox_head.') and '_convs.' in name
    }
    num_bins = paper_model.depth_bins.num_coarse_bins
    assert theirs['backbone_stereo.aggregate_cost.weight'] == (
        num_bins, 2 * num_bins, 1, 1) == (72, 144, 1, 1)
    assert ours['fusion.phi.weight'] == (72, 144, 1, 1)
    assert {
        name[len('neck_2d.'):]: shape
        for name, shape in theirs.items() if name.startswith('neck_2d.')
    } == {
        name[len('neck.sem_pyramid.'):]: shape
        for name, shape in ours.items() if name.startswith('neck.sem_pyramid.')
    }


def test_groups_partition_the_keys(layout):
    groups = Counter(official_group(name) for name in layout)
    assert groups == dict(inference=349, auxiliary_2d=47, training_only=115)
    # each top-level module in exactly one group
    tops = {name.split('.')[0] for name in layout}
    listed = [m for modules in OFFICIAL_GROUPS.values() for m in modules]
    assert len(listed) == len(set(listed))
    assert tops == set(listed)
    with pytest.raises(ValueError, match='depth_head.x'):
        official_group('depth_head.x')


def test_totals_pinned_to_the_derivation(layout):
    # the figures of the derivation from the authors' module definitions
    # (their checkpoint is not available to compare with)
    assert len(layout) == 511
    assert _params(layout) == 9_411_949
    assert _params(layout, 'inference') == 7_395_176
    assert _params(layout, 'auxiliary_2d') == 491_925
    assert _params(layout, 'training_only') == 1_524_848
    assert sum(
        prod(shape) for shape, kind in layout.values()
        if kind == 'buffer') == 10_904


def test_stages_cover_both_models(paper_model, layout):
    theirs = parameters_by_stage(official_parameter_numels(), 'official')
    ours = parameters_by_stage(
        ((name, p.numel()) for name, p in paper_model.named_parameters()),
        'ours')
    assert list(theirs) == list(ours) == [stage.name for stage in STAGES]
    assert sum(theirs.values()) == _params(layout)
    assert sum(ours.values()) == sum(p.numel()
                                     for p in paper_model.parameters())
    assert sum(theirs[s.name] for s in STAGES
               if s.inference) == _params(layout, 'inference')
    # same structure, same counts
    for stage in ('backbone', '3D head'):
        assert ours[stage] == theirs[stage] > 0
    # neck: their SPP branches are GN-normalized (2 x 32 affine) where ours
    # have a 32-bias conv, 4 branches
    assert theirs['neck'] - ours['neck'] == 4 * 32
    assert ours['LiDAR teacher + imitation'] == 0
    assert theirs['ego-motion head'] == ours['ego-motion head'] == 0
    # our semantic pyramid is an auxiliary, not a neck, parameter
    assert stage_of('neck.sem_pyramid.fpn_convs.0.conv.weight',
                    'ours') == '2D auxiliary head'
    assert stage_of('neck.sem_head.0.conv.weight', 'ours') == 'neck'
    with pytest.raises(ValueError, match='no stage'):
        stage_of('lidar_model.x', 'ours')
    with pytest.raises(ValueError, match='side'):
        stage_of('backbone.conv1.weight', 'theirs')


def test_synthesized_state_dict(layout):
    state = synthesize_official_state_dict(seed=3)
    assert list(state) == list(layout)
    for name, value in state.items():
        assert tuple(value.shape) == layout[name][0], name
        if name.endswith('num_batches_tracked'):
            assert value.dtype == torch.int64
        else:
            assert value.dtype == torch.float32
        if name.endswith('running_var') or name.startswith('norm_imitation'):
            assert (value > 0).all(), name
    again = synthesize_official_state_dict(seed=3)
    other = synthesize_official_state_dict(seed=4)
    name = 'backbone_stereo.aggregate_cost.weight'
    assert torch.equal(state[name], again[name])
    assert not torch.equal(state[name], other[name])
