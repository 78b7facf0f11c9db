"""The KITTI configs follow the paper's recipe (README "Faithfulness to the
paper"): each architecture row of the table, on the models the configs
build."""
from pathlib import Path

import pytest
from mmdet3d.registry import MODELS
from mmengine.config import Config
from mmengine.registry import init_default_scope

import dfm  # noqa: F401  (registers the DfM modules)

CONFIG_DIR = Path(__file__).resolve().parents[2] / 'configs' / 'dfm'
KITTI = [
    'dfm_r34_8xb1-60e_kitti-3class',
    'dfm_r34_8xb1-60e_kitti-3class-pose-free',
    'dfm_r34_8xb1-60e_kitti-3class-refine',
    'dfm_r34_1xb1-60e_kitti-3class-lean',
    'dfm_r34_1xb1-60e_kitti-3class-lean-cp-fp16',
]


@pytest.mark.parametrize('name', KITTI)
def test_kitti_model_rows(name):
    """Matching on the full-resolution map (the volume at stride 4), fusion
    of 1-channel depth-logit volumes with ``phi`` from 2D to D channels and
    no depth-head convolution, the semantic lifting with the fine detached
    distribution at full resolution."""
    init_default_scope('mmdet3d')
    cfg = Config.fromfile(str(CONFIG_DIR / f'{name}.py'))
    model = MODELS.build(cfg.model)
    bins = model.depth_bins
    assert model.cost_volume.stride == 4 == bins.stride
    assert model.cost_volume.source_stride == 1
    assert model.match_key == 'geo_full'
    fusion = model.fusion
    assert fusion.volumes == 'logits' and fusion.fusion_type == 'point_wise'
    assert fusion.phi.in_channels == 2 * bins.num_coarse_bins
    assert fusion.phi.out_channels == bins.num_coarse_bins
    assert fusion.mono_head[-1].out_channels == 1
    assert fusion.stereo_head[-1].out_channels == 1
    assert model.depth_head.conv is None
    assert model.semantic_depth == 'fine_detached'
    assert model.depth_head.out_stride == 1
