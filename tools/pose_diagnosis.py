"""Why pose-free DfM's learned pose fails, and how well the geometric
estimator does (issue 23). Every experiment fixes the depth (rendered for
the synthetic pairs, LiDAR for the shared real pair) and prints a table
(``--json``: one JSON document instead).

Subcommands:

- ``landscape``: the photometric loss (and its autograd slope along the
  scan) on 1D scans: along the true motion from the identity (``s = 0``
  identity, ``s = 1`` the truth), translation along z, rotation about y
  and about x around the truth; and at the issue's final pose (~107 deg).
- ``free``: a free 6-DoF pose (rotation vector, translation) optimized by
  Adam from the identity, and from a start ``f`` of the way from the truth
  to the identity, with each loss variant of :data:`VARIANTS`; the
  smoothness term's gradient on the pose.
- ``head``: ``PoseFreeHead`` (the tiny model's size) on fixed backbone
  features (random or released backbone), overfit on 1 and on 8 pairs with
  Adam, as configured and with the candidate fixes.
- ``estimator``: :func:`dfm.geometry.estimate_cur2prev_geometric` against
  the exact synthetic poses, refining a noisy given pose, and on the real
  pair with LiDAR and with the released model's predicted depth.
- ``detector``: the released detector's own inputs at the release
  resolution (its depth, its backbone's features): the loss along each
  translation axis from the identity, and a fresh head fitted with the
  photometric loss and with the L1 pose loss
  (``tools/pose_diagnosis_detector.py``).
- ``geometric``: the geometric estimator's variants on the released model's
  pass-1 depth and its spread (``tools/pose_diagnosis_geometric.py``).

Usage::

    python tools/pose_diagnosis.py landscape [--pairs 1] [--json]
    python tools/pose_diagnosis.py free [--steps 150]
    python tools/pose_diagnosis.py head [--features random|released]
    python tools/pose_diagnosis.py estimator [--pairs 8]
    python tools/pose_diagnosis.py detector [--data-root DIR] [--steps 300]
        [--detector-train-samples N]
    python tools/pose_diagnosis.py geometric [--data-root DIR]
        [--geometric-samples 40]
"""
import argparse
import json
import math
import sys
import time
from typing import List, Optional, Sequence

import numpy as np
import torch
from pose_diagnosis_data import (VARIANTS, backbone_features, errors,
                                 loss_levels, real_loss_pair, real_raw_pair,
                                 rigid_from_vector, synthetic_raw_pairs,
                                 to_loss_pair, vector_from_rigid)

from dfm.geometry import pose_matrix, quaternion_to_matrix
from dfm.models.pose.photometric import edge_aware_smoothness
from dfm.models.pose.pose_head import PoseFreeHead


def _pairs(args, scale: Optional[float] = None) -> List[dict]:
    raws = synthetic_raw_pairs(args.seed, args.pairs, scale or args.scale)
    pairs = [to_loss_pair(raw) for raw in raws]
    if not args.no_real:
        real = real_raw_pair()
        if real is None:
            print('real pair not found, skipped', file=sys.stderr)
        else:
            pairs.append(real_loss_pair(real, args.scale))
    return pairs


# --- landscape ------------------------------------------------------------


def _scan_pose(truth: torch.Tensor, kind: str,
               offset: torch.Tensor) -> torch.Tensor:
    """The pose at ``offset`` (0-dim, differentiable) of a scan."""
    if kind == 'motion':
        rotvec, trans = vector_from_rigid(truth)
        return rigid_from_vector(rotvec * offset, trans * offset)
    index = dict(tz=5, ry=1, rx=0)[kind]
    unit = torch.zeros(6, dtype=torch.float64)
    unit[index] = 1. if kind == 'tz' else math.pi / 180
    vec = unit * offset
    return rigid_from_vector(vec[:3], vec[3:]) @ truth


SCANS = dict(
    motion=(-0.5, 0., 0.25, 0.5, 0.75, 0.9, 1., 1.1, 1.25, 1.5),
    tz=(-2., -1., -0.5, -0.2, -0.05, 0., 0.05, 0.2, 0.5, 1., 2.),
    ry=(-90., -30., -10., -3., -1., -0.3, 0., 0.3, 1., 3., 10., 30., 90.),
    rx=(-30., -10., -3., -1., -0.3, 0., 0.3, 1., 3., 10., 30.))
LANDSCAPE_VARIANTS = ('ssim+l1', 'ssim+l1 no-automask', 'l1',
                      'ssim+l1 pyramid4')
#: the final raw quaternion of the issue's fine-tune (~107 deg)
ISSUE_QUATERNION = (0.91, -0.79, -0.78, -0.48)


def landscape(args) -> dict:
    out = {}
    for pair in _pairs(args):
        res = out[pair['name']] = {}
        for variant in LANDSCAPE_VARIANTS:
            levels = loss_levels(pair, VARIANTS[variant])
            rows = res[variant] = {}
            for kind, offsets in SCANS.items():
                rows[kind] = []
                for offset in offsets:
                    param = torch.tensor(
                        offset, dtype=torch.float64, requires_grad=True)
                    loss = levels(_scan_pose(pair['cur2prev'], kind, param))
                    loss.backward()
                    rows[kind].append([offset, loss.item(), param.grad.item()])
            far = torch.tensor(
                ISSUE_QUATERNION, dtype=torch.float64, requires_grad=True)
            pose = pose_matrix(
                quaternion_to_matrix(far), pair['cur2prev'][:3, 3])
            loss = levels(pose)
            loss.backward()
            eye = levels(torch.eye(4, dtype=torch.float64)).item()
            rows['issue_pose'] = dict(
                loss=loss.item(),
                grad_norm=far.grad.norm().item(),
                identity_loss=eye)
    return out


def print_landscape(out: dict) -> None:
    for name, variants in out.items():
        for variant, rows in variants.items():
            print(f'\n[{name}] {variant}: loss (slope d loss / d offset)')
            for kind in SCANS:
                cells = ' '.join(f'{o:g}:{v:.4f}({g:+.3g})'
                                 for o, v, g in rows[kind])
                print(f'  {kind:6s} {cells}')
            issue = rows['issue_pose']
            print(f"  issue pose: loss {issue['loss']:.4f} (identity "
                  f"{issue['identity_loss']:.4f}), |grad| "
                  f"{issue['grad_norm']:.2e}")


# --- free pose ------------------------------------------------------------


def optimize_free(levels, start: torch.Tensor, steps: int, lr_rot: float,
                  lr_trans: float) -> torch.Tensor:
    """Adam on ``[R(rotvec), t] @ start`` of the loss ``levels(pose)``."""
    rotvec = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    trans = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    optim = torch.optim.Adam(
        [dict(params=[rotvec], lr=lr_rot),
         dict(params=[trans], lr=lr_trans)])
    for _ in range(steps):
        loss = levels(rigid_from_vector(rotvec, trans) @ start)
        optim.zero_grad()
        loss.backward()
        optim.step()
    return (rigid_from_vector(rotvec, trans) @ start).detach()


FREE_VARIANTS = tuple(VARIANTS)
#: variants also started part of the way from the truth
FROM_NEAR = ('ssim+l1', 'l1', 'ssim+l1 pyramid4',
             'ssim+l1 no-automask pyramid4')


def free(args) -> dict:
    out = {}
    for pair in _pairs(args):
        truth = pair['cur2prev']
        # with the depth fixed the smoothness term is not a function of the
        # pose: it cannot steer it
        smooth = edge_aware_smoothness(pair['depth'][None], pair['cur'][None])
        res = dict(smoothness_pose_grad=float(smooth.requires_grad))
        starts = [1.0] + list(args.starts)
        for variant in FREE_VARIANTS:
            if 'band' in VARIANTS[variant] and pair['name'] == 'real':
                continue
            levels = loss_levels(pair, VARIANTS[variant])
            for frac in starts if variant in FROM_NEAR else starts[:1]:
                rotvec, trans = vector_from_rigid(truth)
                start = rigid_from_vector(rotvec * (1 - frac),
                                          trans * (1 - frac))
                tic = time.time()
                pose = optimize_free(levels, start, args.steps, args.lr_rot,
                                     args.lr_trans)
                rot, tra = errors(pose, truth)
                rot0, tra0 = errors(start, truth)
                res[f'{variant} @ f={frac:g}'] = dict(
                    start_rot_deg=rot0,
                    start_trans_m=tra0,
                    rot_deg=rot,
                    trans_m=tra,
                    loss=levels(pose).item(),
                    loss_truth=levels(truth).item(),
                    seconds=time.time() - tic)
        out[pair['name']] = res
    return out


def print_free(out: dict) -> None:
    for name, res in out.items():
        print(f'\n[{name}] free pose, Adam: start -> final error '
              '(rot deg / trans m), final loss (loss at the truth)')
        for key, row in res.items():
            if key == 'smoothness_pose_grad':
                print(f'  smoothness term has a pose gradient: {bool(row)}')
                continue
            print(f"  {key:32s} {row['start_rot_deg']:6.2f} / "
                  f"{row['start_trans_m']:5.2f} -> {row['rot_deg']:6.3f} / "
                  f"{row['trans_m']:6.3f}   {row['loss']:.4f} "
                  f"({row['loss_truth']:.4f})  {row['seconds']:.0f} s")


# --- head -----------------------------------------------------------------

#: (rotation_scale, translation_scale: metres per raw unit, loss variant);
#: the first five are the heads before the fix (one output_scale for both)
HEAD_VARIANTS = {
    'one scale 0.1 (before the fix)': (0.1, 0.1, 'ssim+l1'),
    'monodepth2 scale 0.01': (0.01, 0.01, 'ssim+l1'),
    'scale 0.1, no auto-mask': (0.1, 0.1, 'ssim+l1 no-automask'),
    'scale 0.1, no auto-mask, pyramid4':
    (0.1, 0.1, 'ssim+l1 no-automask pyramid4'),
    'rot 0.01 / trans 0.1 m, pyramid4': (0.01, 0.1, 'ssim+l1 pyramid4'),
    'rot 0.01 / trans 0.1 m, no auto-mask': (0.01, 0.1, 'ssim+l1 no-automask'),
    'rot 0.01 / trans 0.1 m, no auto-mask, pyramid4':
    (0.01, 0.1, 'ssim+l1 no-automask pyramid4'),
    'rot 0.01 / trans 0.1 m, L1, no auto-mask, pyramid4 (the default)':
    (0.01, 0.1, 'l1 no-automask pyramid4'),
}


def overfit_head(pairs: Sequence[dict], feats: torch.Tensor, variant: tuple,
                 steps: int, lr: float, seed: int) -> List[dict]:
    """Adam on a fresh head's weights; the pose errors every 50 steps."""
    rotation_scale, translation_scale, loss_name = variant
    torch.manual_seed(seed)
    head = PoseFreeHead(
        in_channels=feats.shape[2],
        squeeze_channels=64,
        mid_channels=64,
        rotation_scale=rotation_scale,
        translation_scale=translation_scale)
    levels = [loss_levels(pair, VARIANTS[loss_name]) for pair in pairs]
    optim = torch.optim.Adam(head.parameters(), lr=lr)
    history = []

    def poses():
        raw = head(feats[:, 0], feats[:, 1:])
        return pose_matrix(
            quaternion_to_matrix(raw['rotation'][:, 0].double()),
            raw['translation'][:, 0].double())

    for step in range(steps + 1):
        pred = poses()
        loss = sum(fn(pose) for fn, pose in zip(levels, pred)) / len(pairs)
        if step % 50 == 0 or step == steps:
            errs = np.array([
                errors(p.detach(), pair['cur2prev'])
                for p, pair in zip(pred, pairs)
            ])
            history.append(
                dict(
                    step=step,
                    loss=loss.item(),
                    rot_deg=float(np.median(errs[:, 0])),
                    trans_m=float(np.median(errs[:, 1])),
                    trans_frac=float(
                        np.median(errs[:, 1] / [
                            pair['cur2prev'][:3, 3].norm().item()
                            for pair in pairs
                        ]))))
        if step < steps:
            optim.zero_grad()
            loss.backward()
            optim.step()
    return history


def head(args) -> dict:
    pairs = [
        to_loss_pair(raw, downsample=args.head_downsample) for raw in
        synthetic_raw_pairs(args.seed, max(args.head_pairs), args.scale)
    ]
    feats = backbone_features(pairs, args.features, args.seed)
    out = {}
    for count in args.head_pairs:
        for name in args.head_variants or HEAD_VARIANTS:
            variant = HEAD_VARIANTS[name]
            tic = time.time()
            out[f'{count} pairs, {name}'] = dict(
                history=overfit_head(pairs[:count], feats[:count], variant,
                                     args.steps, args.lr, args.seed),
                seconds=time.time() - tic)
    return out


def print_head(out: dict) -> None:
    print('\nPoseFreeHead overfit: median error (rot deg / trans m / trans '
          'fraction of the motion) at steps 0, 50, ...')
    for name, res in out.items():
        cells = '  '.join(f"{h['rot_deg']:.2f}/{h['trans_m']:.2f}/"
                          f"{h['trans_frac']:.0%}" for h in res['history'])
        print(f"  {name:45s} {cells}  ({res['seconds']:.0f} s)")


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.split('\n\n')[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument(
        'command',
        choices=('landscape', 'free', 'head', 'estimator', 'detector',
                 'geometric'))
    parser.add_argument('--seed', type=int, default=99)
    parser.add_argument('--pairs', type=int, default=1, help='synthetic pairs')
    parser.add_argument(
        '--scale', type=float, default=0.25, help='render scale')
    parser.add_argument('--no-real', action='store_true')
    parser.add_argument('--steps', type=int, default=150)
    parser.add_argument('--lr-rot', type=float, default=2e-3)
    parser.add_argument('--lr-trans', type=float, default=3e-2)
    parser.add_argument('--starts', type=float, nargs='*', default=(0.25, 0.5))
    parser.add_argument(
        '--features', choices=('random', 'released'), default='random')
    parser.add_argument('--head-pairs', type=int, nargs='+', default=(1, 8))
    parser.add_argument('--head-downsample', type=int, default=1)
    parser.add_argument(
        '--head-variants',
        nargs='+',
        choices=tuple(HEAD_VARIANTS),
        help='default: all of HEAD_VARIANTS')
    parser.add_argument('--lr', type=float, default=1e-3)
    parser.add_argument(
        '--estimator-pairs',
        type=int,
        default=8,
        help='synthetic val pairs of the estimator')
    parser.add_argument(
        '--data-root',
        default='data/synthetic_kitti_release',
        help='detector: a split of the released data (tools/create_data.py)')
    parser.add_argument(
        '--detector-samples',
        type=int,
        default=24,
        help='detector: moving-camera val samples (half trained on)')
    parser.add_argument(
        '--detector-train-samples',
        type=int,
        default=0,
        help='detector: fit the head on this many moving-camera training '
        'samples and hold out every val sample (default 0: fit on half of '
        'the val samples)')
    parser.add_argument(
        '--detector-scales',
        type=float,
        nargs='+',
        default=(0.1, 1.0),
        help='detector: translation scales (m per raw unit) of the head fit')
    parser.add_argument(
        '--geometric-samples',
        type=int,
        default=40,
        help='geometric: moving-camera val samples at most')
    parser.add_argument(
        '--max-depth-rel-std',
        type=float,
        default=0.2,
        help='geometric: a pixel is confident when its depth spread is '
        'below this fraction of its depth')
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    if args.pairs < 0 or args.steps < 0 or min(args.head_pairs) < 1:
        parser.error('--pairs, --steps must be >= 0, --head-pairs >= 1')
    if args.detector_samples < 2 or min(args.detector_scales) <= 0 or \
            args.detector_train_samples < 0 or args.geometric_samples < 1 \
            or not args.max_depth_rel_std > 0:
        parser.error('--detector-samples must be >= 2, --detector-scales > 0'
                     ', --detector-train-samples >= 0, --geometric-samples '
                     '>= 1, --max-depth-rel-std > 0')
    return args


def main(argv=None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(1)
    if args.command == 'estimator':
        from pose_diagnosis_estimator import estimator, print_estimator
        commands = dict(estimator=(estimator, print_estimator))
    elif args.command == 'detector':
        from pose_diagnosis_detector import detector, print_detector
        commands = dict(detector=(detector, print_detector))
    elif args.command == 'geometric':
        from pose_diagnosis_geometric import geometric, print_geometric
        commands = dict(geometric=(geometric, print_geometric))
    else:
        commands = dict(
            landscape=(landscape, print_landscape),
            free=(free, print_free),
            head=(head, print_head))
    run, show = commands[args.command]
    out = run(args)
    if args.json:
        json.dump(out, sys.stdout, indent=1)
        print()
    else:
        show(out)


if __name__ == '__main__':
    main()
