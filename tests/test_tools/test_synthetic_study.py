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


def test_seeds_get_their_own_runs_and_options():
    args = study.parse_args([
        'claims', '--seeds', '3', '5', '--work-dir', 'wd', '--max-iters', '60'
    ])
    runs = study.seed_runs(args)
    assert [(r.seed, r.work_dir) for r in runs] == [(3, 'wd/seed3'),
                                                    (5, 'wd/seed5')]
    cfg = overridden(runs[1], study.STUDY)
    assert cfg.randomness.seed == 5
    assert study.checkpoint_path(runs[0], study.STUDY) == \
        f'wd/seed3/{study.STUDY}/iter_60.pth'
    assert study.seed_runs(study.parse_args(['claims']))[0].seed is None
    for bad in (['claims', '--seeds', '1',
                 '1'], ['claims', '--large-noise-scale', '1']):
        with pytest.raises(SystemExit):
            study.parse_args(bad)
    rows = study.claims_rows(10)
    assert list(rows) == [
        'mono only', 'stereo only', 'fused, point-wise', 'noisy pose x10',
        'noisy pose x10, refined', 'pose-free'
    ]
    assert rows['noisy pose x10, refined'] == (f'{study.STUDY}-refine',
                                               f'{study.STUDY}-refine', 10)


def test_seeds_aggregate_to_mean_and_std():
    per_seed = [{
        'a': {
            'x': 1.0,
            'y': float('nan'),
            'name': 'text'
        }
    }, {
        'a': {
            'x': 3.0,
            'y': 2.0,
            'name': 'text'
        }
    }]
    out = study.aggregate(per_seed)
    assert out['a']['x'] == (2.0, 1.0)
    assert out['a']['y'] == (2.0, 0.0)  # the nan seed is left out
    assert 'name' not in out['a']
    assert study.aggregate(per_seed[:1]) is per_seed[0]
    assert study._fmt((2.0, 1.0)) == '2.00 ± 1.00'


def test_claims_checks_compare_against_the_targets():
    kitti = study.KITTI
    car = f'{kitti}Car_3D_AP40_moderate_loose'
    fw = 'fusion_weight/'
    metrics = {
        'mono only': {
            car: (10.0, 1.0)
        },
        'stereo only': {
            car: (19.0, 2.0)
        },
        'fused, point-wise': {
            car: (20.0, 0.5),
            f'{fw}static_cam_mean': (0.4, 0.0),
            f'{fw}moving_cam_mean': (0.6, 0.0),
            f'{fw}static_obj_mean': (0.6, 0.0),
            f'{fw}moving_obj_mean': (0.5, 0.0)
        },
        'noisy pose x10, refined': {
            'pose/trans_err_mean': (0.1, 0.0),
            'pose/given_trans_err_mean': (0.5, 0.0),
            'pose/rot_err_mean': (0.9, 0.0),
            'pose/given_rot_err_mean': (1.3, 0.0)
        },
        'pose-free': {
            car: (17.0, 1.0),
            'pose/trans_err_ratio': (0.05, 0.0),
            'pose/rot_err_mean': (0.7, 0.0)
        }
    }
    lines = study.claims_checks(metrics, 10).splitlines()[2:]
    verdicts = [line.rsplit('|', 2)[1].strip() for line in lines]
    # mono: +10 > 1 met; stereo: +1 < std 2 not met; static weight 0.2 below
    # moving met; moving objects 0.1 below static met; t ratio 5 % met;
    # rotation 0.7 deg not met; AP 0.85x met; refine t 0.2x but R 0.69x
    assert verdicts == [
        'met', 'not met', 'met', 'met', 'met', 'not met', 'met', 'not met'
    ]
    assert '+10.00 vs std 1.00' in lines[0]
