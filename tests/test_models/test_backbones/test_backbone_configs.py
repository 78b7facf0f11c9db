"""The backbone of the configs: the KITTI configs start from torchvision's
ImageNet ResNet-34, the synthetic ones train from scratch, and all use the
paper's blocks without final ReLU."""
from pathlib import Path

import pytest
from mmengine.config import Config

REPO = Path(__file__).resolve().parents[3]
CONFIGS = REPO / 'configs'
PAPER_CONFIG = CONFIGS / 'dfm' / 'dfm_r34_8xb1-60e_kitti-3class.py'
# the configs trained on KITTI (the official-weights config only runs the
# authors' converted checkpoint: no initialization)
KITTI_CONFIGS = sorted(
    p for p in (CONFIGS / 'dfm').glob('*kitti*.py')
    if not p.stem.endswith('-official-weights'))
SYNTHETIC_CONFIGS = [
    CONFIGS / '_base_' / 'models' / 'dfm_tiny_synthetic.py', *sorted(
        (CONFIGS / 'dfm').glob('dfm_tiny_*.py'))
]


def _backbone(path: Path) -> dict:
    return Config.fromfile(str(path)).model.backbone


def test_config_lists():
    assert PAPER_CONFIG in KITTI_CONFIGS
    names = {p.name for p in KITTI_CONFIGS}
    assert {
        'dfm_r34_1xb1-60e_kitti-3class-lean.py',
        'dfm_r34_8xb1-60e_kitti-3class-pose-free.py',
        'dfm_r34_8xb1-60e_kitti-3class-refine.py'
    } <= names
    assert CONFIGS / 'dfm' / 'dfm_tiny_1xb2-24e_synthetic.py' in (
        SYNTHETIC_CONFIGS)


@pytest.mark.parametrize('path', KITTI_CONFIGS, ids=lambda p: p.name)
def test_kitti_configs_load_imagenet_resnet34(path):
    backbone = _backbone(path)
    assert backbone.type == 'DfMResNet' and backbone.depth == 34
    assert backbone.init_cfg == dict(
        type='Pretrained', checkpoint='torchvision://resnet34')
    assert backbone.block_with_final_relu is False
    assert tuple(backbone.stage_channels) == (64, 128, 128, 128)


@pytest.mark.parametrize('path', SYNTHETIC_CONFIGS, ids=lambda p: p.name)
def test_synthetic_configs_train_from_scratch(path):
    backbone = _backbone(path)
    assert backbone.get('init_cfg') is None
    assert backbone.block_with_final_relu is False
