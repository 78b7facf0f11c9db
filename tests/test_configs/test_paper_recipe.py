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
IMITATION = 'dfm_r34_8xb1-60e_kitti-3class-imitation'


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


def test_kitti_imitation_config():
    """The paper's full recipe: the imitation of the KITTI teacher's BEV
    (64 channels) and reduced volume (32 channels) features, channel-wise
    scaled, inside the boxes, weight 1.0 each; the teacher on the student's
    grid; the LiDAR points packed for it in training only."""
    cfg = Config.fromfile(str(CONFIG_DIR / f'{IMITATION}.py'))
    imitation = cfg.model.imitation
    pairs = {pair['name']: pair for pair in imitation.pairs}
    assert set(pairs) == {'bev', 'volume'}
    assert (pairs['bev']['channels'], pairs['bev']['adapter']) == (64,
                                                                   'conv2d')
    assert (pairs['volume']['channels'],
            pairs['volume']['adapter']) == (32, 'conv3d')
    for pair in pairs.values():
        # FeatureImitation's defaults: the release's
        assert pair.get('normalize', 'cw_scale') == 'cw_scale'
        assert pair.get('mode', 'inbox') == 'inbox'
        assert pair.get('loss_weight', 1.0) == 1.0
    teacher = Config.fromfile(imitation.teacher).model
    assert teacher.point_cloud_range == cfg.model.voxel_lifting.\
        point_cloud_range
    assert teacher.voxel_size == cfg.model.voxel_lifting.voxel_size
    packs = {
        split: [
            t for t in cfg[f'{split}_dataloader'].dataset.pipeline
            if t['type'] == 'PackDfMInputs'
        ][0]['keys']
        for split in ('train', 'test')
    }
    assert 'points' in packs['train'] and 'points' not in packs['test']
