"""The ``estimator`` subcommand of ``tools/pose_diagnosis.py``: the accuracy
of :func:`dfm.geometry.estimate_cur2prev_geometric`.

- Synthetic val pairs rendered at the released data's scale (0.5) with
  their exact depth: PnP alone, PnP + direct alignment, and a given pose
  with the 10x KITTI-sized error of the study (1.3 deg / 0.5 m,
  ``random_rigid_error``, seeded per pair) refined photometrically alone
  and by the estimator with it as a second start.
- The real pair against the PnP re-estimate at full resolution: with its
  LiDAR depth (the refinement from PnP and from the stored pose), and at
  half resolution (the released model's input scale, its bottom crop) with
  the LiDAR depth and with the released model's predicted depth, predicted
  once without a pose (no preceding image: the static fallback) and once
  with the stored pose.
"""
import contextlib
import sys
import time
from typing import Dict, List

import cv2
import numpy as np
from pose_diagnosis_data import (CHECKPOINT, RELEASE_CONFIG, errors,
                                 real_raw_pair, synthetic_raw_pairs)

from dfm.datasets.transforms.pose_noise import random_rigid_error
from dfm.geometry import (estimate_cur2prev_geometric, lidar_depth_map,
                          lift_pixel_matrix, resize_matrix, rotation_angle_deg)

#: the study's 10x noise (``PerturbCur2Prev`` at 10x 0.13 deg / 5 cm)
NOISE_DEG, NOISE_M = 1.3, 0.5


def _motion(pose: np.ndarray) -> Dict[str, float]:
    return dict(
        motion_rot_deg=float(rotation_angle_deg(pose)),
        motion_trans_m=float(np.linalg.norm(pose[:3, 3])))


def _errs(pose: np.ndarray, ref: np.ndarray) -> List[float]:
    return list(errors(pose, ref))


def synthetic_rows(seed: int, count: int) -> List[dict]:
    rows = []
    for index, raw in enumerate(synthetic_raw_pairs(seed, count, 0.5, 'val')):
        truth = raw['cur2prev']
        rng = np.random.default_rng([seed, index])
        given = random_rigid_error(rng, 1, NOISE_DEG, NOISE_M)[0] @ truth
        tic = time.time()
        pose, info = estimate_cur2prev_geometric(
            raw['img_cur'],
            raw['img_prev'],
            raw['depth'],
            raw['cam2img'],
            init_cur2prev=given)
        cands = info['candidates']
        rows.append(
            dict(
                name=raw['name'],
                **_motion(truth),
                pnp=_errs(cands['pnp']['start'], truth),
                geometric=_errs(cands['pnp']['cur2prev'], truth),
                given=_errs(given, truth),
                given_refined=_errs(cands['init']['cur2prev'], truth),
                geometric_with_given=_errs(pose, truth),
                source=info['source'],
                seconds=time.time() - tic))
    return rows


def _model_depth(raw: dict, img_cur: np.ndarray, img_prev: np.ndarray,
                 cam2img: np.ndarray, with_pose: bool):
    """The released model's depth map and its input ``cam2img`` (the test
    pipeline's bottom crop) on a BGR-ordered half-resolution pair."""
    from dfm.apis import DfMInferencer
    item = dict(img=img_cur[..., ::-1].copy(), cam2img=cam2img)
    if with_pose:
        item.update(
            prev_imgs=[img_prev[..., ::-1].copy()], cur2prev=raw['stored'])
    # the model's loading messages go to stderr: stdout may be --json
    with contextlib.redirect_stdout(sys.stderr):
        inferencer = DfMInferencer(
            str(RELEASE_CONFIG), str(CHECKPOINT), device='cpu')
        pred = inferencer(item, return_datasamples=True)['predictions'][0]
    return (pred.pred_depth_map.cpu().numpy().astype(np.float64),
            np.asarray(pred.metainfo['cam2img'][0], dtype=np.float64))


def real_rows() -> Dict[str, dict]:
    raw = real_raw_pair()
    if raw is None:
        print('real pair not found, skipped', file=sys.stderr)
        return {}
    ref, out = raw['cur2prev'], {}
    pose, info = estimate_cur2prev_geometric(
        raw['img_cur'],
        raw['img_prev'],
        raw['depth'],
        raw['cam2img'],
        init_cur2prev=raw['stored'])
    cands = info['candidates']
    out['full-res LiDAR'] = dict(
        stored=_errs(raw['stored'], ref),
        pnp=_errs(cands['pnp']['start'], ref),
        geometric=_errs(cands['pnp']['cur2prev'], ref),
        stored_refined=_errs(cands['init']['cur2prev'], ref),
        geometric_with_given=_errs(pose, ref),
        source=info['source'])
    full_hw = raw['img_cur'].shape[:2]
    half_hw = (round(full_hw[0] / 2), round(full_hw[1] / 2))
    cam2img = lift_pixel_matrix(resize_matrix(full_hw, half_hw)) \
        @ raw['cam2img']
    imgs = [
        cv2.resize(raw[k], half_hw[::-1], interpolation=cv2.INTER_AREA)
        for k in ('img_cur', 'img_prev')
    ]
    for with_pose in (False, True):
        depth, crop_cam2img = _model_depth(raw, *imgs, cam2img, with_pose)
        # the depth map covers the padded input (the pipeline's img_shape
        # is the padded size): keep the image's columns
        top = half_hw[0] - depth.shape[0]
        crop = [img[top:] for img in imgs]
        depth = depth[:, :half_hw[1]]
        lidar = lidar_depth_map(raw['points'], crop_cam2img @ raw['lidar2cam'],
                                depth.shape)
        for name, dep in (('LiDAR', lidar), ('model depth', depth)):
            key = f'half-res {name}' + (
                ', predicted with the stored pose'
                if with_pose and name != 'LiDAR' else
                ', predicted without a pose' if name != 'LiDAR' else '')
            if key in out:
                continue
            try:
                pose, info = estimate_cur2prev_geometric(
                    *crop, dep, crop_cam2img)
                out[key] = dict(
                    pnp=_errs(info['candidates']['pnp']['start'], ref),
                    geometric=_errs(pose, ref),
                    num_inliers=info['features']['num_inliers'])
            except ValueError as err:
                out[key] = dict(error=str(err))
    return out


def estimator(args) -> dict:
    return dict(
        synthetic=synthetic_rows(args.seed, args.estimator_pairs),
        real=real_rows())


def _fmt(err: List[float], motion: float = None) -> str:
    frac = '' if motion is None else f' ({err[1] / motion:.1%})'
    return f'{err[0]:.3f} deg / {err[1] * 100:.2f} cm{frac}'


def print_estimator(out: dict) -> None:
    rows = out['synthetic']
    keys = ('pnp', 'geometric', 'given', 'given_refined',
            'geometric_with_given')
    print('\nSynthetic val pairs, exact depth: error against the exact pose')
    for row in rows:
        print(f"  {row['name']} (motion {row['motion_rot_deg']:.2f} deg / "
              f"{row['motion_trans_m']:.2f} m, {row['seconds']:.0f} s)")
        for key in keys:
            print(f"    {key:22s} {_fmt(row[key], row['motion_trans_m'])}")
    if rows:
        print('  median over the pairs (translation as a fraction of the '
              'motion):')
        for key in keys:
            rot = np.median([r[key][0] for r in rows])
            frac = np.median([r[key][1] / r['motion_trans_m'] for r in rows])
            cm = np.median([r[key][1] for r in rows]) * 100
            print(f'    {key:22s} {rot:.3f} deg / {cm:.2f} cm ({frac:.1%})')
    print('\nReal pair: against the PnP re-estimate (full resolution, LiDAR)')
    for name, res in out['real'].items():
        print(f'  {name}')
        for key, val in res.items():
            text = _fmt(val) if isinstance(val, list) else val
            print(f'    {key:22s} {text}')
