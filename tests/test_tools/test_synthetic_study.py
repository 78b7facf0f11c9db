"""tools/synthetic_study.py without training: its command-line checks, the
config overrides it passes to tools/train.py / tools/test.py (applied to
the real study configs) and its tables on known metrics."""
import importlib.util
from pathlib import Path

import pytest
from mmengine.config import Config, DictAction

REPO = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location(
    'dfm_tools_synthetic_study', REPO / 'tools' / 'synthetic_study.py')
study = importlib.util.module_from_spec(spec)
spec.loader.exec_module(study)


def overridden(args, config: str) -> Config:
    """The study config with the tool's ``--cfg-options`` applied, as
    tools/train.py applies them."""
    cfg = Config.fromfile(str(Path(study.CONFIG_DIR) / f'{config}.py'))
    options = {}
    for option in study.data_options(args, config):
        key, value = option.split('=', 1)
        options[key] = DictAction._parse_iterable(value)
    cfg.merge_from_dict(options)
    return cfg


def test_arguments_checked():
    for bad in (['nope'], ['all', '--jobs', '0'], ['pose', '--max-iters',
                                                   '2']):
        with pytest.raises(SystemExit):
            study.parse_args(bad)


def test_overrides_reach_the_configs():
    args = study.parse_args([
        'all', '--data-root', 'elsewhere/tree', '--max-iters', '60',
        '--noise-rotation-deg', '0.5', '--noise-translation', '0.2'
    ])
    cfg = overridden(args, f'{study.STUDY}-refine')
    assert cfg.train_dataloader.dataset.data_root == 'elsewhere/tree/'
    assert cfg.test_dataloader.dataset.data_root == 'elsewhere/tree/'
    assert cfg.train_cfg.max_iters == 60
    assert cfg.param_scheduler[0].milestones == [50]
    assert cfg.default_hooks.checkpoint.interval == 60
    for split in ('train', 'test'):
        noise = [
            t for t in cfg[f'{split}_dataloader'].dataset.pipeline
            if t['type'] == 'PerturbCur2Prev'
        ]
        assert [(t.rotation_deg, t.translation) for t in noise] == [(0.5, 0.2)]
    types = [m['type'] for m in cfg.test_evaluator]
    fusion = cfg.test_evaluator[types.index('DfMFusionWeightMetric')]
    assert fusion.ann_file == 'elsewhere/tree/kitti_infos_val.pkl'
    assert fusion.moving_flags_file == 'elsewhere/tree/synthetic_kitti.json'
    assert cfg.test_evaluator[0].ann_file == fusion.ann_file
    assert study.checkpoint_path(args, study.STUDY).endswith('iter_60.pth')
    default = study.parse_args(['pose'])
    assert study.checkpoint_path(default, study.STUDY).endswith('iter_240.pth')
    # without noise options the configs' own noise stays
    plain = overridden(default, f'{study.STUDY}-noisy-pose')
    noise = [
        t for t in plain.test_dataloader.dataset.pipeline
        if t['type'] == 'PerturbCur2Prev'
    ]
    assert (noise[0].rotation_deg, noise[0].translation) == (0.13, 0.05)


def test_large_noise_rows_scale_the_test_error_only():
    args = study.parse_args(['pose', '--large-noise-scale', '10'])
    rows = study.pose_rows(args.large_noise_scale)
    assert rows['noisy pose x10'] == (study.STUDY, f'{study.STUDY}-noisy-pose',
                                      10)
    assert rows['noisy pose x10, refined'][2] == 10
    assert list(study.pose_rows(1)) == [
        'exact pose', 'noisy pose', 'noisy pose, refined', 'pose-free',
        'pose-free, pose-supervised training'
    ]
    cfg = Config.fromfile(
        str(Path(study.CONFIG_DIR) / f'{study.STUDY}-refine.py'))
    cfg.merge_from_dict({
        key: DictAction._parse_iterable(value)
        for key, value in (
            o.split('=', 1)
            for o in study.data_options(args, f'{study.STUDY}-refine', 10))
    })
    for split, expected in (('train', (0.13, 0.05)), ('test', (1.3, 0.5))):
        noise = [
            t for t in cfg[f'{split}_dataloader'].dataset.pipeline
            if t['type'] == 'PerturbCur2Prev'
        ]
        assert (noise[0].rotation_deg, noise[0].translation) == expected
    assert study.eval_dir(args, 'a', 'b', 10).endswith('a__b__noise_x10')
    assert study.eval_dir(args, 'a', 'a', 1).endswith('eval/a')


def test_tables_show_the_metrics():
    kitti = study.KITTI
    metrics = {
        'a': {
            f'{kitti}Car_3D_AP40_moderate_strict': 12.345,
            f'{kitti}Car_BEV_AP40_easy_strict': 50.0,
            'depth/fg_median_err': 0.4321,
            'depth/all_err>0.8m': 33.33,
            'fusion_weight/static_cam_mean': 0.25,
            'fusion_weight/static_cam_num_pixels': 10,
            'pose/trans_err_mean': 0.0123,
        },
        'b': {}
    }
    table = study.detection_table(metrics).splitlines()
    assert table[0].startswith('| variant | 3D E | 3D M | 3D H | BEV E')
    assert table[2] == '| a | - | 12.35 | - | 50.00 | - | - |'
    assert table[3] == '| b | - | - | - | - | - | - |'
    depth = study.depth_table(metrics).splitlines()[2]
    assert depth.startswith('| a | 0.432 |') and '| 33.3 |' in depth
    fusion = study.fusion_table(metrics).splitlines()
    assert fusion[0] == '| variant | static_cam_mean |'
    assert fusion[2] == '| a | 0.250 |' and len(fusion) == 3
    pose = study.pose_table(metrics).splitlines()[2]
    assert pose.startswith('| a | - | - | 0.0123 | - | 12.35 |')
