"""Every config of configs/dfm loads, builds its model, pipelines and
evaluators, and the variants differ from their base as their names say."""
from pathlib import Path

import pytest
from mmcv.transforms import Compose
from mmdet3d.registry import METRICS, MODELS
from mmengine.config import Config
from mmengine.registry import init_default_scope

import dfm  # noqa: F401  (registers the DfM modules)

CONFIG_DIR = Path(__file__).resolve().parents[2] / 'configs' / 'dfm'
CONFIGS = sorted(CONFIG_DIR.glob('*.py'))
STUDY = 'dfm_tiny_1xb2-240i_synthetic-study'


def load(name: str) -> Config:
    return Config.fromfile(str(CONFIG_DIR / f'{name}.py'))


def test_configs_found():
    assert len(CONFIGS) >= 13


def with_random_teacher(cfg: Config, tmp_path: Path) -> Config:
    """A config with LiDAR imitation gets a checkpoint of its teacher with
    random weights (the trained one is a training run's output)."""
    if not cfg.model.get('imitation'):
        return cfg
    from mmengine.runner import save_checkpoint

    teacher = MODELS.build(Config.fromfile(cfg.model.imitation.teacher).model)
    path = tmp_path / 'teacher.pth'
    save_checkpoint(dict(state_dict=teacher.state_dict()), str(path))
    cfg.model.imitation.teacher_checkpoint = str(path)
    return cfg


@pytest.mark.parametrize('path', CONFIGS, ids=lambda p: p.stem)
def test_config_builds(path, tmp_path):
    init_default_scope('mmdet3d')
    cfg = with_random_teacher(Config.fromfile(str(path)), tmp_path)
    model = MODELS.build(cfg.model)
    assert model.bbox_head is not None
    if 'train_dataloader' not in cfg:
        return  # a model-only file
    for split in ('train', 'val', 'test'):
        Compose(cfg[f'{split}_dataloader'].dataset.pipeline)
    for metric in cfg.test_evaluator:
        METRICS.build(metric)


def pipeline_noise(cfg: Config, split: str) -> list:
    return [
        t for t in cfg[f'{split}_dataloader'].dataset.pipeline
        if t['type'] == 'PerturbCur2Prev'
    ]


def test_study_variants():
    init_default_scope('mmdet3d')
    base = load(STUDY)
    metric_types = [m['type'] for m in base.test_evaluator]
    assert metric_types == [
        'KittiMetric', 'DfMDepthMetric', 'DfMFusionWeightMetric'
    ]
    for variant, fusion in (('mono-only', dict(mode='mono_only')),
                            ('stereo-only', dict(mode='stereo_only')),
                            ('shared', dict(fusion_type='shared')),
                            ('group-wise', dict(fusion_type='group_wise'))):
        cfg = load(f'{STUDY}-{variant}')
        for key, value in fusion.items():
            assert cfg.model.fusion[key] == value, variant
        # everything else is the base's
        cfg.model.fusion = base.model.fusion
        assert cfg.model == base.model, variant
        assert cfg.train_cfg == base.train_cfg, variant
    noisy = load(f'{STUDY}-noisy-pose')
    assert noisy.model == base.model
    assert not pipeline_noise(noisy, 'train')
    assert [t['seed'] for t in pipeline_noise(noisy, 'test')] == [0]
    refine = load(f'{STUDY}-refine')
    assert refine.model.pose_head['mode'] == 'refine'
    assert [t['seed'] for t in pipeline_noise(refine, 'train')] == [None]
    assert [t['seed'] for t in pipeline_noise(refine, 'test')] == [0]
    free = load(f'{STUDY}-pose-free')
    assert free.model.pose_head['mode'] == 'pose_free'
    assert not pipeline_noise(free, 'test')
    supervised = load(f'{STUDY}-pose-free-supervised')
    assert supervised.model.pose_head['loss_pose'] == dict(
        translation_weight=1.0, rotation_weight=1.0)
    supervised.model.pose_head.loss_pose = None
    assert supervised.model == free.model
    for cfg in (refine, free):
        assert cfg.test_evaluator[-1]['type'] == 'DfMPoseMetric'


@pytest.mark.parametrize('name', [
    'dfm_tiny_1xb2-24e_synthetic', 'dfm_tiny_1xb1-2iter_synthetic-quick',
    STUDY, f'{STUDY}-refine'
])
def test_synthetic_configs_are_seeded(name):
    """The quickstart, quick and study configs set no seed, so the README's
    figures could not be reproduced (0.32 vs 0.03 AP); each (the study's
    deepest variant included) must carry the documented seed 0, not
    deterministic (CPU kernels differ across machines anyway)."""
    assert load(name).randomness == dict(seed=0, deterministic=False)
