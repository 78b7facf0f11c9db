"""The ``geometric`` subcommand of ``tools/pose_diagnosis.py``: the geometric
pose estimator on the released model's own depth, stage by stage.

The val samples of a split (``--data-root``) go through the release
config's test pipeline and the released detector's pass 1 of
``pose_source='geometric'`` (the static fallback: the depth without motion
evidence, and the spread of its distribution). On those fixed inputs, per
variant of :func:`dfm.geometry.estimate_cur2prev_geometric`:

- ``pnp, every pixel``: PnP on the depth of every pixel (the first
  estimator);
- ``pnp, confident``: PnP on the pixels whose spread is below
  ``max_depth_rel_std`` of their depth;
- ``epipolar, confident, no check``: the epipolar estimate on those pixels,
  every refinement accepted;
- ``epipolar, confident``: the same with the refinement check (the
  ``GeometricPoseSource`` default).

Per variant, over the frames that moved >= 0.5 m: the median translation
error as a fraction of the frame's motion, the fraction of frames within
5 %, the median rotation error, and the frames that fell back. For PnP on
every pixel also the share of its inliers on unconfident pixels (where the
network is unsure of the depth the pose is scaled by).
"""
import logging
from typing import Dict, List

import numpy as np
import torch
from mmengine.config import Config
from mmengine.dataset import pseudo_collate
from mmengine.logging import MMLogger
from pose_diagnosis_data import CHECKPOINT, RELEASE_CONFIG, errors

from dfm.apis.checkpoint import build_inference_model
from dfm.geometry import estimate_cur2prev_geometric
from dfm.models.detectors.geometric_pose_source import (_shifted, _to_uint8,
                                                        confident_depth,
                                                        default_features_cfg,
                                                        image_region,
                                                        static_fallback)

#: frames that moved less (a stopped car) have no relative error
MIN_MOTION_M = 0.5
#: the pixels a variant trusts, its estimator and refinement check
VARIANTS = {
    'pnp, every pixel':
    dict(confident=False, features='pnp', ratio=0.),
    'pnp, confident':
    dict(confident=True, features='pnp', ratio=0.95),
    'epipolar, confident, no check':
    dict(confident=True, features='epipolar', ratio=0.),
    'epipolar, confident':
    dict(confident=True, features='epipolar', ratio=0.95),
}


def pass_one_inputs(data_root: str, count: int,
                    max_rel_std: float) -> List[dict]:
    """Per moving-camera val sample: the cropped uint8 pair, the pass-1
    depth at every pixel and at the confident ones
    (:func:`confident_depth`, as ``GeometricPoseSource`` masks it), the
    shifted projections and the exact pose."""
    from mmdet3d.registry import DATASETS
    from mmdet3d.utils import register_all_modules
    register_all_modules()
    cfg = Config.fromfile(str(RELEASE_CONFIG))
    model = build_inference_model(cfg, str(CHECKPOINT), 'cpu')
    dataset = DATASETS.build(
        dict(cfg.val_dataloader.dataset, data_root=data_root + '/'))
    out = []
    for index in range(len(dataset)):
        if len(out) == count:
            break
        sample = dataset[index]
        meta = sample['data_samples'].metainfo
        exact = np.asarray(meta['cur2prev'], dtype=np.float64)[0]
        if meta.get('static_camera', False) or not np.asarray(
                meta['pose_valid']).all() or np.linalg.norm(
                    exact[:3, 3]) < MIN_MOTION_M:
            continue
        data = model.data_preprocessor(pseudo_collate([sample]), False)
        imgs = data['inputs']['imgs']
        with torch.no_grad():
            frames, _, geometry = model._frames_and_pose(
                data['inputs'], data['data_samples'], 'given')
            depth, spread = model._depth_and_spread(
                *static_fallback(frames, model.match_key, geometry),
                tuple(imgs.shape[-2:]))
            confident = confident_depth(depth, spread, max_rel_std)
        top, left, bottom, right = image_region(
            data['data_samples'][0].metainfo, depth.shape[1:])
        crop = (slice(top, bottom), slice(left, right))
        uint8 = _to_uint8(
            imgs[0, :2],
            (model.data_preprocessor.mean, model.data_preprocessor.std))
        cam2img = geometry.cam2img[0].numpy()
        out.append(
            dict(
                img_cur=np.ascontiguousarray(uint8[0].numpy()[crop]),
                img_prev=np.ascontiguousarray(uint8[1].numpy()[crop]),
                depth=depth[0].double().numpy()[crop],
                depth_confident=confident[0].double().numpy()[crop],
                cam2img=_shifted(cam2img[0], top, left),
                cam2img_prev=_shifted(cam2img[1], top, left),
                exact=exact))
    return out


def _unconfident_inlier_share(pair: dict) -> float:
    """Share of PnP's inliers (every pixel's depth) on unconfident pixels;
    nan when PnP fails."""
    pose, info = estimate_cur2prev_geometric(
        pair['img_cur'],
        pair['img_prev'],
        pair['depth'],
        pair['cam2img'],
        pair['cam2img_prev'],
        refine=False,
        on_failure='identity',
        features_cfg=default_features_cfg('pnp'))
    if info['features'] is None:
        return float('nan')
    uv = info['features']['uv_cur'][info['features']['inliers']]
    cols, rows = (
        np.clip(
            np.round(uv[:, i]).astype(int), 0, pair['depth'].shape[1 - i] - 1)
        for i in (0, 1))
    return float((pair['depth_confident'][rows, cols] == 0).mean())


def variant_rows(pairs: List[dict]) -> Dict[str, dict]:
    rows = {}
    for name, var in VARIANTS.items():
        rel, rot, fallback = [], [], 0
        for pair in pairs:
            pose, info = estimate_cur2prev_geometric(
                pair['img_cur'],
                pair['img_prev'],
                pair['depth_confident' if var['confident'] else 'depth'],
                pair['cam2img'],
                pair['cam2img_prev'],
                on_failure='identity',
                features=var['features'],
                features_cfg=default_features_cfg(var['features']),
                refine_min_inlier_ratio=var['ratio'])
            r_err, t_err = errors(pose, pair['exact'])
            rel.append(t_err / np.linalg.norm(pair['exact'][:3, 3]))
            rot.append(r_err)
            fallback += info['source'] == 'fallback'
        rows[name] = dict(
            trans_rel_median=float(np.median(rel)),
            within_5_percent=float(np.mean(np.asarray(rel) <= 0.05)),
            rot_median_deg=float(np.median(rot)),
            fallback=int(fallback))
    return rows


def geometric(args) -> dict:
    MMLogger.get_current_instance().setLevel(logging.ERROR)
    pairs = pass_one_inputs(args.data_root, args.geometric_samples,
                            args.max_depth_rel_std)
    share = [_unconfident_inlier_share(p) for p in pairs]
    return dict(
        frames=len(pairs),
        max_depth_rel_std=args.max_depth_rel_std,
        motion_median_m=float(
            np.median([np.linalg.norm(p['exact'][:3, 3]) for p in pairs])),
        pnp_unconfident_inlier_share=float(np.nanmedian(share)),
        variants=variant_rows(pairs))


def print_geometric(out: dict) -> None:
    print(f"{out['frames']} val frames that moved >= {MIN_MOTION_M} m "
          f"(median {out['motion_median_m']:.2f} m), the released model's "
          'pass-1 depth; confident: spread < '
          f"{out['max_depth_rel_std']:g} x depth")
    print("PnP on every pixel: median share of its inliers on unconfident "
          f"pixels {out['pnp_unconfident_inlier_share']:.0%}")
    print('variant: median t err / motion, frames within 5 %, median R err, '
          'fallbacks')
    for name, row in out['variants'].items():
        print(f"  {name:32s} {row['trans_rel_median']:6.1%}  "
              f"{row['within_5_percent']:4.0%}  "
              f"{row['rot_median_deg']:.3f} deg  {row['fallback']}")
