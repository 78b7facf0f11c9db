"""The synthetic study: the paper's ablation (mono / stereo / fused, Table 3
and the appendix's fusion alternatives), the pose table (exact, noisy,
refined and pose-free ego-motion) and the LiDAR-imitation pair (the teacher,
then the fused model without and with imitation), trained and evaluated on
one synthetic train/val split with the project's own tools, from one
command.

Usage::

    python tools/synthetic_study.py {ablation,pose,imitation,all} \
        [--work-dir work_dirs/synthetic_study] \
        [--data-root data/synthetic_kitti_study] [--jobs 2] [--threads 1] \
        [--max-iters 240] [--noise-rotation-deg 0.13] \
        [--noise-translation 0.05] [--retrain]

Steps, each skipped when its output exists (``--retrain`` redoes the
training):

1. Render the synthetic split when ``DATA_ROOT/kitti_infos_val.pkl`` is
   missing (``tools/make_synthetic_kitti.py`` with the settings below, then
   ``tools/create_data.py kitti``).
2. Train every needed config of ``configs/dfm/dfm_tiny_1xb2-240i_synthetic-
   study*.py`` with ``tools/train.py`` (``--jobs`` at once, ``--threads``
   intra-op threads each) into ``WORK_DIR/<config name>/``.
3. Evaluate each row with ``tools/test.py`` (KittiMetric, DfMDepthMetric,
   DfMFusionWeightMetric and, with a pose head, DfMPoseMetric) into
   ``WORK_DIR/<row>/test/``.
4. Print the tables (markdown) and write them to ``WORK_DIR/<study>.md``
   and the raw metrics to ``WORK_DIR/<study>.json``.

The fused point-wise model is shared by the studies (it is the "exact
pose" row of the pose table, and is evaluated again with the noisy poses,
and the "without imitation" row). The imitation study trains the LiDAR
teacher (``configs/dfm-teacher/...-study.py``, its own fixed schedule,
not changed by ``--max-iters``) before the student that imitates it.
"""
import argparse
import glob
import json
import os
import os.path as osp
import subprocess
import sys
import time
from functools import lru_cache
from typing import Dict, List, Optional, Sequence

import numpy as np
from mmengine.config import Config

REPO = osp.dirname(osp.dirname(osp.abspath(__file__)))
CONFIG_DIR = osp.join(REPO, 'configs', 'dfm')
STUDY = 'dfm_tiny_1xb2-240i_synthetic-study'
#: the imitation study's LiDAR teacher (a config name with a folder is
#: relative to configs/, one without to configs/dfm/)
TEACHER = 'dfm-teacher/second-teacher-tiny_1xb2-720i_synthetic-study'

# the study split (tools/make_synthetic_kitti.py arguments)
RENDER_ARGS = dict(
    num_train=120,
    num_val=40,
    seed=7,
    image_scale=0.5,
    max_object_depth=25,
    static_camera_fraction=0.25)

# row name -> (training config, evaluation config, factor on the pose error
# of the evaluation)
ABLATION_ROWS = {
    'mono only': (f'{STUDY}-mono-only', f'{STUDY}-mono-only', 1),
    'stereo only': (f'{STUDY}-stereo-only', f'{STUDY}-stereo-only', 1),
    'fused, point-wise': (STUDY, STUDY, 1),
    'fused, shared conv': (f'{STUDY}-shared', f'{STUDY}-shared', 1),
    'fused, group-wise': (f'{STUDY}-group-wise', f'{STUDY}-group-wise', 1),
}

IMITATION_ROWS = {
    'LiDAR teacher (exact LiDAR input)': (TEACHER, TEACHER, 1),
    'fused, without imitation': (STUDY, STUDY, 1),
    'fused, with imitation': (f'{STUDY}-imitation', f'{STUDY}-imitation', 1),
}


def pose_rows(large_noise_scale: float) -> Dict[str, tuple]:
    """The pose table's rows; ``large_noise_scale`` adds the noisy rows
    again with that many times the pose error at test time."""
    rows = {
        'exact pose': (STUDY, STUDY, 1),
        'noisy pose': (STUDY, f'{STUDY}-noisy-pose', 1),
        'noisy pose, refined': (f'{STUDY}-refine', f'{STUDY}-refine', 1),
    }
    if large_noise_scale != 1:
        scale = f'{large_noise_scale:g}'
        rows[f'noisy pose x{scale}'] = (STUDY, f'{STUDY}-noisy-pose',
                                        large_noise_scale)
        rows[f'noisy pose x{scale}, refined'] = (f'{STUDY}-refine',
                                                 f'{STUDY}-refine',
                                                 large_noise_scale)
    rows['pose-free'] = (f'{STUDY}-pose-free', f'{STUDY}-pose-free', 1)
    rows['pose-free, pose-supervised training'] = (
        f'{STUDY}-pose-free-supervised', f'{STUDY}-pose-free-supervised', 1)
    return rows


def claims_rows(large_noise_scale: float) -> Dict[str, tuple]:
    """The rows that test the paper's claims (issue #15's seeded study):
    the three depth pathways, the pose refinement on the large pose error
    (``large_noise_scale`` must not be 1) and the pose-free model."""
    scale = f'{large_noise_scale:g}'
    pose = pose_rows(large_noise_scale)
    rows = {
        name: ABLATION_ROWS[name]
        for name in ('mono only', 'stereo only', 'fused, point-wise')
    }
    for name in (f'noisy pose x{scale}', f'noisy pose x{scale}, refined',
                 'pose-free'):
        rows[name] = pose[name]
    return rows


KITTI = 'Kitti metric/pred_instances_3d/KITTI/'
DIFFICULTIES = ('easy', 'moderate', 'hard')
DEPTH_COLUMNS = ('median_err', 'err>0.2m', 'err>0.4m', 'err>0.8m', 'err>1.6m')


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description='Train and evaluate the DfM ablation and pose study on '
        'synthetic KITTI-format data',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument(
        'study', choices=['ablation', 'pose', 'imitation', 'claims', 'all'])
    parser.add_argument('--work-dir', default='work_dirs/synthetic_study')
    parser.add_argument('--data-root', default='data/synthetic_kitti_study')
    parser.add_argument(
        '--jobs', type=int, default=2, help='trainings run at once')
    parser.add_argument(
        '--threads',
        type=int,
        default=1,
        help='intra-op threads of each training / evaluation')
    parser.add_argument(
        '--max-iters',
        type=int,
        default=None,
        help='training iterations (default: the configs\' 240; the lr drops '
        'at 5/6 of them)')
    parser.add_argument(
        '--noise-rotation-deg',
        type=float,
        default=None,
        help='pose error of the noisy rows (default: the configs\' 0.13)')
    parser.add_argument(
        '--noise-translation',
        type=float,
        default=None,
        help='pose error of the noisy rows, metres (default: the configs\' '
        '0.05)')
    parser.add_argument(
        '--large-noise-scale',
        type=float,
        default=10,
        help='the pose table also evaluates the noisy rows with this many '
        'times the pose error (1: not)')
    parser.add_argument(
        '--seeds',
        type=int,
        nargs='+',
        default=None,
        help='train and evaluate every row once per seed (randomness.seed: '
        'weights, frame selection, augmentation) into WORK_DIR/seed<k>/; the '
        'tables give mean +- std over the seeds (default: the configs\' '
        'seed 0, in WORK_DIR)')
    parser.add_argument(
        '--retrain',
        action='store_true',
        help='train again even where a checkpoint exists')
    args = parser.parse_args(argv)
    if args.jobs < 1 or args.threads < 1:
        parser.error('--jobs and --threads must be >= 1')
    if args.max_iters is not None and args.max_iters < 6:
        parser.error('--max-iters must be >= 6')
    if not args.large_noise_scale > 0:
        parser.error('--large-noise-scale must be > 0')
    if args.study == 'claims' and args.large_noise_scale == 1:
        parser.error('the claims study refines the large pose error: '
                     '--large-noise-scale must not be 1')
    if args.seeds is not None and len(set(args.seeds)) != len(args.seeds):
        parser.error(f'--seeds must differ, got {args.seeds}')
    args.seed = None
    return args


def seed_runs(args: argparse.Namespace) -> List[argparse.Namespace]:
    """One namespace per seed (its own ``work_dir`` and ``seed``), or
    ``[args]`` without ``--seeds``."""
    if args.seeds is None:
        return [args]
    return [
        argparse.Namespace(**dict(
            vars(args),
            work_dir=osp.join(args.work_dir, f'seed{seed}'),
            seed=seed)) for seed in args.seeds
    ]


def _run(cmd: List[str], log_file: str, threads: int) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    log = open(log_file, 'w')
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    proc.log_file = log
    return proc


def _wait(procs: Dict[str, subprocess.Popen], what: str) -> None:
    for name, proc in procs.items():
        code = proc.wait()
        proc.log_file.close()
        if code != 0:
            raise RuntimeError(f'{what} {name} failed (exit {code}); see its '
                               f'log: {proc.log_file.name}')


def render_data(args: argparse.Namespace) -> None:
    """Step 1: the synthetic split, when it is missing."""
    if osp.exists(osp.join(args.data_root, 'kitti_infos_val.pkl')):
        return
    os.makedirs(args.work_dir, exist_ok=True)
    cmd = [
        sys.executable, 'tools/make_synthetic_kitti.py', '--out-dir',
        args.data_root, '--workers',
        str(args.jobs * args.threads)
    ]
    for key, value in RENDER_ARGS.items():
        cmd += [f'--{key.replace("_", "-")}', str(value)]
    for step, command in (('render', cmd), ('convert', [
            sys.executable, 'tools/create_data.py', 'kitti', '--root-path',
            args.data_root, '--no-progress'
    ])):
        proc = _run(command, osp.join(args.work_dir, f'{step}.log'),
                    args.threads)
        _wait({args.data_root: proc}, step)


def config_file(config: str) -> str:
    """The file of a study config name (see :data:`TEACHER`)."""
    if '/' in config:
        return osp.join(REPO, 'configs', config + '.py')
    return osp.join(CONFIG_DIR, config + '.py')


@lru_cache(maxsize=None)
def load_config(config: str) -> Config:
    """A study config by name, parsed once (read-only here)."""
    return Config.fromfile(config_file(config))


def data_options(args: argparse.Namespace,
                 config: str,
                 test_noise_scale: float = 1) -> List[str]:
    """``--cfg-options`` pointing a study config at ``--data-root`` and at
    the requested schedule and pose noise (times ``test_noise_scale`` in
    the val/test pipelines)."""
    root = args.data_root.rstrip('/') + '/'
    ann = root + 'kitti_infos_val.pkl'
    opts = [
        f'train_dataloader.dataset.data_root={root}',
        f'val_dataloader.dataset.data_root={root}',
        f'test_dataloader.dataset.data_root={root}',
        f'val_evaluator.0.ann_file={ann}', f'test_evaluator.0.ann_file={ann}'
    ]
    cfg = load_config(config)
    for i, metric in enumerate(cfg.test_evaluator):
        if metric['type'] == 'DfMFusionWeightMetric':
            for split in ('val', 'test'):
                opts += [
                    f'{split}_evaluator.{i}.ann_file={ann}',
                    f'{split}_evaluator.{i}.moving_flags_file='
                    f'{root}synthetic_kitti.json'
                ]
    if cfg.model.get('imitation'):
        opts.append('model.imitation.teacher_checkpoint=' +
                    checkpoint_path(args, TEACHER))
    if args.seed is not None:
        opts.append(f'randomness.seed={args.seed}')
    if args.max_iters is not None and config != TEACHER:
        opts += [
            f'train_cfg.max_iters={args.max_iters}',
            f'train_cfg.val_interval={args.max_iters}',
            f'param_scheduler.0.end={args.max_iters}',
            f'param_scheduler.0.milestones=[{args.max_iters * 5 // 6}]',
            f'default_hooks.checkpoint.interval={args.max_iters}'
        ]
    for split in ('train', 'val', 'test'):
        pipeline = cfg[f'{split}_dataloader'].dataset.pipeline
        for i, step in enumerate(pipeline):
            if step['type'] != 'PerturbCur2Prev':
                continue
            prefix = f'{split}_dataloader.dataset.pipeline.{i}'
            scale = 1 if split == 'train' else test_noise_scale
            for key, value in (('rotation_deg', args.noise_rotation_deg),
                               ('translation', args.noise_translation)):
                if value is not None or scale != 1:
                    value = step[key] if value is None else value
                    opts.append(f'{prefix}.{key}={value * scale:g}')
    return opts


def checkpoint_path(args: argparse.Namespace, config: str) -> str:
    """The last checkpoint of a study config's training (the teacher keeps
    its own schedule)."""
    iters = (None if config == TEACHER else
             args.max_iters) or load_config(config).train_cfg.max_iters
    return osp.join(args.work_dir, config, f'iter_{iters}.pth')


def train(runs: Sequence[argparse.Namespace], configs: Sequence[str]) -> None:
    """Step 2: ``tools/train.py`` for every config of every run (seed)
    without a checkpoint, ``--jobs`` at once. The trainings skip their own
    validation: step 3 evaluates every row."""
    args = runs[0]
    todo = [(run, c) for run in runs for c in dict.fromkeys(configs)
            if args.retrain or not osp.exists(checkpoint_path(run, c))]
    running: Dict[str, subprocess.Popen] = {}
    while todo or running:
        while todo and len(running) < args.jobs:
            run, config = todo.pop(0)
            os.makedirs(run.work_dir, exist_ok=True)
            iters = (None if config == TEACHER else run.max_iters) or \
                load_config(config).train_cfg.max_iters
            cmd = [
                sys.executable, 'tools/train.py',
                config_file(config), '--work-dir',
                osp.join(run.work_dir, config), '--cfg-options',
                *data_options(run, config), f'train_cfg.val_begin={iters + 1}'
            ]
            log = osp.join(run.work_dir, f'{config}.train.log')
            os.makedirs(osp.dirname(log), exist_ok=True)
            running[log] = _run(cmd, log, args.threads)
        finished = {c: p for c, p in running.items() if p.poll() is not None}
        _wait(finished, 'training')
        for log in finished:
            del running[log]
        time.sleep(5)


def eval_dir(args: argparse.Namespace, train_config: str, test_config: str,
             noise_scale: float) -> str:
    """Where the evaluation of ``train_config``'s checkpoint with
    ``test_config`` goes (rows sharing both and the noise share it)."""
    name = train_config if train_config == test_config else \
        f'{train_config}__{test_config}'
    name = name.replace('/', '__')
    if noise_scale != 1:
        name += f'__noise_x{noise_scale:g}'
    return osp.join(args.work_dir, 'eval', name)


def evaluate(args: argparse.Namespace, rows: Dict[str,
                                                  tuple]) -> Dict[str, dict]:
    """Step 3: ``tools/test.py`` of every row; its metrics. A row's earlier
    result is reused when it ran the same command after the checkpoint was
    written."""
    metrics = {}
    for row, (train_config, test_config, noise_scale) in rows.items():
        out = eval_dir(args, train_config, test_config, noise_scale)
        checkpoint = checkpoint_path(args, train_config)
        cmd = [
            sys.executable, 'tools/test.py',
            config_file(test_config), checkpoint, '--work-dir', out,
            '--cfg-options', *data_options(args, test_config, noise_scale)
        ]
        command_file = osp.join(out, 'command.json')
        done = sorted(glob.glob(osp.join(out, '2*', '2*.json')))
        if not (done and osp.exists(command_file)
                and osp.getmtime(done[-1]) > osp.getmtime(checkpoint)
                and _read_json(command_file) == cmd):
            os.makedirs(out, exist_ok=True)
            proc = _run(cmd, osp.join(out, 'test.log'), args.threads)
            _wait({row: proc}, 'evaluation')
            with open(command_file, 'w') as f:
                json.dump(cmd, f)
            done = sorted(glob.glob(osp.join(out, '2*', '2*.json')))
        metrics[row] = _read_json(done[-1])
    return metrics


def _read_json(path: str):
    with open(path) as f:
        return json.load(f)


def _fmt(value, digits: int = 2) -> str:
    if value is None:
        return '-'
    if isinstance(value, tuple):
        mean, std = value
        return f'{mean:.{digits}f} ± {std:.{digits}f}'
    return f'{value:.{digits}f}'


def aggregate(per_seed: Sequence[Dict[str, dict]]) -> Dict[str, dict]:
    """Rows' metrics over seeds: each numeric metric as ``(mean, std)``
    (population std, numpy's default; ``nan`` values are left out, a
    metric nan in every seed stays nan), or the single seed's metrics
    unchanged."""
    if len(per_seed) == 1:
        return per_seed[0]
    out = {}
    for row, first in per_seed[0].items():
        out[row] = {}
        for key, value in first.items():
            if not isinstance(value, (int, float)):
                continue
            values = np.array([m[row].get(key, np.nan) for m in per_seed],
                              dtype=np.float64)
            values = values[~np.isnan(values)]
            out[row][key] = (float(values.mean()),
                             float(values.std())) if values.size else (np.nan,
                                                                       np.nan)
    return out


def _mean(value) -> Optional[float]:
    return value[0] if isinstance(value, tuple) else value


def _std(value) -> float:
    return value[1] if isinstance(value, tuple) else 0.0


def claims_checks(metrics: Dict[str, dict], large_noise_scale: float) -> str:
    """The issue's targets for the seeded study, each with its measured
    value and whether it is met (on the means; the ablation's margin is
    against the larger seed std)."""
    scale = f'{large_noise_scale:g}'
    car = f'{KITTI}Car_3D_AP40_moderate_loose'
    fused, mono, stereo = (
        metrics[r] for r in ('fused, point-wise', 'mono only', 'stereo only'))
    lines = []
    for other_name, other in (('mono only', mono), ('stereo only', stereo)):
        margin = _mean(fused[car]) - _mean(other[car])
        spread = max(_std(fused[car]), _std(other[car]))
        lines.append([
            f'fused > {other_name} in Car 3D M (IoU 0.5) by more than the '
            'seed std', f'{margin:+.2f} vs std {spread:.2f}',
            'met' if margin > spread else 'not met'
        ])
    fw = 'fusion_weight/'
    static, moving = fused.get(f'{fw}static_cam_mean'), fused.get(
        f'{fw}moving_cam_mean')
    if static is not None and moving is not None:
        gap = _mean(moving) - _mean(static)
        lines.append([
            'stereo weight: static cameras >= 0.1 below moving cameras',
            f'{gap:.3f}', 'met' if gap >= 0.1 else 'not met'
        ])
        obj_gap = _mean(fused[f'{fw}static_obj_mean']) - _mean(
            fused[f'{fw}moving_obj_mean'])
        lines.append([
            'stereo weight: moving objects below static objects',
            f'{obj_gap:.3f}', 'met' if obj_gap > 0 else 'not met'
        ])
    free = metrics['pose-free']
    ratio = _mean(free.get('pose/trans_err_ratio'))
    rot = _mean(free.get('pose/rot_err_mean'))
    if ratio is not None and rot is not None:
        lines.append([
            'pose-free: translation error <= 10 % of the motion',
            f'{100 * ratio:.1f} %', 'met' if ratio <= 0.1 else 'not met'
        ])
        lines.append([
            'pose-free: rotation error <= 0.5 deg', f'{rot:.3f} deg',
            'met' if rot <= 0.5 else 'not met'
        ])
    ap_ratio = _mean(free[car]) / max(_mean(fused[car]), 1e-9)
    lines.append([
        "pose-free: Car 3D M (IoU 0.5) >= 0.8x the exact pose's",
        f'{ap_ratio:.2f}x', 'met' if ap_ratio >= 0.8 else 'not met'
    ])
    refined = metrics[f'noisy pose x{scale}, refined']
    used = _mean(refined.get('pose/trans_err_mean'))
    given = _mean(refined.get('pose/given_trans_err_mean'))
    used_rot = _mean(refined.get('pose/rot_err_mean'))
    given_rot = _mean(refined.get('pose/given_rot_err_mean'))
    if None not in (used, given, used_rot, given_rot):
        lines.append([
            f'refine (x{scale} pose error): refined error <= 0.5x the given',
            f't {used / given:.2f}x, R {used_rot / given_rot:.2f}x',
            'met' if max(used / given, used_rot /
                         given_rot) <= 0.5 else 'not met'
        ])
    return _table(['target', 'measured (mean over seeds)', ''], lines)


def _table(header: Sequence[str], lines: Sequence[Sequence[str]]) -> str:
    out = [
        '| ' + ' | '.join(header) + ' |',
        '|' + '|'.join('---' for _ in header) + '|'
    ]
    out += ['| ' + ' | '.join(line) + ' |' for line in lines]
    return '\n'.join(out)


def detection_table(metrics: Dict[str, dict],
                    cls: str = 'Car',
                    iou: str = 'strict') -> str:
    header = ['variant'] + [
        f'{kind} {d[0].upper()}' for kind in ('3D', 'BEV')
        for d in DIFFICULTIES
    ]
    lines = [[row] + [
        _fmt(m.get(f'{KITTI}{cls}_{kind}_AP40_{d}_{iou}'))
        for kind in ('3D', 'BEV') for d in DIFFICULTIES
    ] for row, m in metrics.items()]
    return _table(header, lines)


def class_table(metrics: Dict[str, dict]) -> str:
    header = ['variant'] + [
        f'{cls} {kind} {iou}' for cls in ('Car', 'Pedestrian', 'Cyclist')
        for kind in ('3D', 'BEV') for iou in ('strict', 'loose')
    ]
    lines = [[row] + [
        _fmt(m.get(f'{KITTI}{cls}_{kind}_AP40_moderate_{iou}'))
        for cls in ('Car', 'Pedestrian', 'Cyclist') for kind in ('3D', 'BEV')
        for iou in ('strict', 'loose')
    ] for row, m in metrics.items()]
    return _table(header, lines)


def depth_table(metrics: Dict[str, dict]) -> str:
    header = ['variant'] + [
        f'{part} {col}' for part in ('fg', 'all') for col in DEPTH_COLUMNS
    ]
    lines = [[row] + [
        _fmt(m.get(f'depth/{part}_{col}'), 3 if col == 'median_err' else 1)
        for part in ('fg', 'all') for col in DEPTH_COLUMNS
    ] for row, m in metrics.items()]
    return _table(header, lines)


FUSION_COLUMNS = ('all', 'static_cam', 'moving_cam', 'objects', 'moving_obj',
                  'static_obj')


def fusion_table(metrics: Dict[str, dict]) -> str:
    keys = [
        f'fusion_weight/{col}_mean' for col in FUSION_COLUMNS
        if any(f'fusion_weight/{col}_mean' in m for m in metrics.values())
    ]
    lines = [[row] + [_fmt(m.get(k), 3) for k in keys]
             for row, m in metrics.items() if any(k in m for k in keys)]
    return _table(['variant'] + [k.split('/', 1)[1] for k in keys], lines)


def pose_table(metrics: Dict[str, dict]) -> str:
    header = [
        'setting', 'given t err (m)', 'given R err (deg)', 'used t err (m)',
        'used R err (deg)', 'Car 3D M', 'Car BEV M', 'Car 3D M loose',
        'Car BEV M loose', 'fg median depth err', 'all median depth err',
        'all >0.8 m %'
    ]
    lines = []
    for row, m in metrics.items():
        lines.append([
            row,
            _fmt(m.get('pose/given_trans_err_mean'), 4),
            _fmt(m.get('pose/given_rot_err_mean'), 3),
            _fmt(m.get('pose/trans_err_mean'), 4),
            _fmt(m.get('pose/rot_err_mean'), 3),
            _fmt(m.get(f'{KITTI}Car_3D_AP40_moderate_strict')),
            _fmt(m.get(f'{KITTI}Car_BEV_AP40_moderate_strict')),
            _fmt(m.get(f'{KITTI}Car_3D_AP40_moderate_loose')),
            _fmt(m.get(f'{KITTI}Car_BEV_AP40_moderate_loose')),
            _fmt(m.get('depth/fg_median_err'), 3),
            _fmt(m.get('depth/all_median_err'), 3),
            _fmt(m.get('depth/all_err>0.8m'), 1)
        ])
    return _table(header, lines)


def report(args: argparse.Namespace, study: str, metrics: Dict[str, dict],
           seconds: float) -> str:
    iters = args.max_iters or load_config(STUDY).train_cfg.max_iters
    seeds = 'seed 0' if args.seeds is None else \
        f'mean ± std over seeds {", ".join(map(str, args.seeds))}'
    head = (f'## {study} (synthetic split {args.data_root}: '
            f'{RENDER_ARGS["num_train"]} train / {RENDER_ARGS["num_val"]} '
            f'val samples; {iters} iterations of batch 2 per model; {seeds}; '
            f'{seconds / 60:.1f} min for this command)\n')
    parts = [head]
    if study == 'claims':
        parts += [
            'Targets:',
            claims_checks(metrics, args.large_noise_scale),
            'Car AP40, IoU 0.5 (loose):',
            detection_table(metrics,
                            iou='loose'), 'Car AP40, IoU 0.7 (strict):',
            detection_table(metrics),
            'Moderate AP40 per class (strict: 0.7 / 0.5 / 0.5 for Car / '
            'Ped / Cyc; loose: 0.5 / 0.25 / 0.25):',
            class_table(metrics),
            'Depth errors (median in m; % of pixels with error > t):',
            depth_table(metrics),
            'Mean stereo fusion weight (1 = matching, 0 = monocular):',
            fusion_table(metrics),
            'Pose errors (mean over val frames) against the exact pose:',
            pose_table(metrics)
        ]
    elif study == 'ablation':
        parts += [
            'Car AP40, IoU 0.7 (strict):',
            detection_table(metrics), 'Car AP40, IoU 0.5 (loose):',
            detection_table(metrics, iou='loose'),
            'Moderate AP40 per class (strict: 0.7 / 0.5 / 0.5 for Car / '
            'Ped / Cyc; loose: 0.5 / 0.25 / 0.25):',
            class_table(metrics),
            'Depth errors (median in m; % of pixels with error > t), '
            'foreground / all pixels with LiDAR:',
            depth_table(metrics),
            'Mean stereo fusion weight (1 = matching, 0 = monocular):',
            fusion_table(metrics)
        ]
    elif study == 'pose':
        parts += [
            'Pose errors (mean over val frames) against the exact pose, '
            'moderate Car AP40 and depth errors:',
            pose_table(metrics), 'Depth errors:',
            depth_table(metrics)
        ]
    else:
        teacher_iters = load_config(TEACHER).train_cfg.max_iters
        students = dict(list(metrics.items())[1:])
        parts += [
            f'The teacher: {teacher_iters} iterations of batch 2 on the '
            'exact LiDAR points. Car AP40, IoU 0.7 (strict):',
            detection_table(metrics), 'Car AP40, IoU 0.5 (loose):',
            detection_table(metrics, iou='loose'), 'Moderate AP40 per class:',
            class_table(metrics), 'Depth errors (the students):',
            depth_table(students)
        ]
    return '\n\n'.join(parts) + '\n'


def main(argv: Optional[Sequence[str]] = None) -> None:
    args = parse_args(argv)
    studies = ['ablation', 'pose', 'imitation'] \
        if args.study == 'all' else [args.study]
    start = time.time()
    render_data(args)
    rows = {
        'ablation': ABLATION_ROWS,
        'pose': pose_rows(args.large_noise_scale),
        'imitation': IMITATION_ROWS,
        'claims': claims_rows(args.large_noise_scale)
    }
    configs = [row[0] for s in studies for row in rows[s].values()]
    runs = seed_runs(args)
    if TEACHER in configs:
        # the student that imitates it loads its checkpoint when built
        train(runs, [TEACHER])
    train(runs, [c for c in configs if c != TEACHER])
    os.makedirs(args.work_dir, exist_ok=True)
    for study in studies:
        metrics = aggregate([evaluate(run, rows[study]) for run in runs])
        text = report(args, study, metrics, time.time() - start)
        with open(osp.join(args.work_dir, f'{study}.md'), 'w') as f:
            f.write(text)
        with open(osp.join(args.work_dir, f'{study}.json'), 'w') as f:
            json.dump(metrics, f, indent=1)
        print(text)
        print(f'written: {osp.join(args.work_dir, study)}.md / .json')


if __name__ == '__main__':
    main()
