"""The ``detector`` subcommand of ``tools/pose_diagnosis.py``: the pose head
inside the released detector, at the release resolution.

The val samples of a split (``--data-root``) whose camera moved >= 0.5 m go
through the release config's test pipeline and the released detector: its
depth map with the given pose, its backbone's last stage (the head's input)
for both frames. With those fixed:

- ``landscape``: the head's default photometric loss (L1, no auto-mask,
  4-level pyramid) of every sample together at the identity, at the
  identity plus a translation along each camera axis, and at the exact
  pose;
- ``fit``: a fresh ``PoseFreeHead`` (the release config's sizes) trained by
  AdamW (batch 2) on the first half of the samples, or with
  ``--detector-train-samples N`` on the first N moving-camera samples of
  the split's training set (the val samples all held out), with the
  photometric loss alone and with the L1 pose loss alone, for each
  ``--detector-scales`` translation scale; the median rotation error (deg)
  and translation error (fraction of the motion) on the fitted and the
  held-out samples at four points of the run;
- ``baseline``: the same errors of a constant prediction, the fitted
  samples' mean translation with no rotation: a head below it has learned
  nothing of each pair's motion.
"""
import time
from typing import Dict, List

import numpy as np
import torch
from mmengine.config import Config
from mmengine.dataset import pseudo_collate
from pose_diagnosis_data import CHECKPOINT, RELEASE_CONFIG, errors

from dfm.apis.checkpoint import build_inference_model
from dfm.models.pose import PoseFreeHead
from dfm.models.pose.photometric import denormalize_images, photometric_losses

#: samples whose camera moved less (a stopped car) are left out
MIN_MOTION_M = 0.5
#: metres along each camera axis (x right, y down, z forward)
STEPS_M = (-1., -0.3, 0.3, 1., 2.)


def detector_inputs(data_root: str,
                    count: int,
                    split: str = 'val') -> Dict[str, torch.Tensor]:
    """The first ``count`` moving-camera samples of a split (``'val'`` or
    ``'train'``, through the test pipeline) of ``data_root`` with the
    released detector's depth (given pose) and last-stage features.

    Returns:
        dict: ``x`` (S, 2, C, h, w), ``imgs`` (S, 2, 3, H, W) RGB in [0, 1],
        ``depth`` (S, H, W), ``cam2img`` (S, 2, 4, 4), ``img_shape``
        (S, 2), ``gt`` (S, 1, 4, 4) the split's cur2prev.
    """
    from mmdet3d.registry import DATASETS
    from mmdet3d.utils import register_all_modules
    register_all_modules()
    cfg = Config.fromfile(str(RELEASE_CONFIG))
    model = build_inference_model(cfg, str(CHECKPOINT), 'cpu')
    dataset_cfg = dict(
        cfg.val_dataloader.dataset,
        data_root=data_root + '/',
        ann_file=f'kitti_infos_{split}.pkl')
    dataset = DATASETS.build(dataset_cfg)
    picked = []
    for index in range(len(dataset)):
        sample = dataset[index]
        meta = sample['data_samples'].metainfo
        moved = np.linalg.norm(np.asarray(meta['cur2prev'])[0, :3, 3])
        if not meta.get('static_camera', False) and np.asarray(
                meta['pose_valid']).all() and moved >= MIN_MOTION_M:
            picked.append(sample)
        if len(picked) == count:
            break
    if len(picked) < count:
        raise ValueError(f'{data_root}: {len(picked)} {split} samples of a '
                         f'camera moving >= {MIN_MOTION_M} m, '
                         f'{count} asked for')
    data = model.data_preprocessor(pseudo_collate(picked), False)
    imgs = data['inputs']['imgs'][:, :2]
    with torch.no_grad():
        feats = model.extract_feat(data['inputs'], data['data_samples'],
                                   'given')
        depth = model.depth_head.predict_depth_map(feats.depth_logits,
                                                   feats.img_hw)
        last = torch.stack([model.backbone(imgs[:, f])[-1] for f in (0, 1)], 1)
    mean, std = (
        v.flatten().tolist()
        for v in (model.data_preprocessor.mean, model.data_preprocessor.std))
    geometry = feats.geometry
    return dict(
        x=last,
        imgs=denormalize_images(imgs, mean, std),
        depth=depth,
        cam2img=geometry.cam2img,
        img_shape=geometry.img_shape,
        gt=geometry.given_cur2prev)


def _loss(inputs: dict, cur2prev: torch.Tensor, cfg: dict) -> float:
    frames = torch.ones(cur2prev.shape[:2], dtype=torch.bool)
    return float(
        photometric_losses(
            inputs['imgs'],
            inputs['depth'],
            inputs['cam2img'],
            cur2prev,
            frames,
            cfg,
            img_shape=inputs['img_shape'])['loss_photometric'])


def landscape_rows(inputs: dict) -> dict:
    cfg = dict(PoseFreeHead().loss_photometric_cfg, smooth_weight=0.)
    eye = torch.eye(4, dtype=torch.float64).expand_as(inputs['gt'])
    rows = {}
    for axis, name in enumerate('xyz'):
        losses = []
        for step in STEPS_M:
            pose = eye.clone()
            pose[..., axis, 3] = step
            losses.append(_loss(inputs, pose, cfg))
        rows[name] = losses
    return dict(
        steps_m=list(STEPS_M),
        identity=_loss(inputs, eye, cfg),
        exact=_loss(inputs, inputs['gt'], cfg),
        axes=rows)


def _errors(head: PoseFreeHead, inputs: dict) -> List[float]:
    """Median rotation error (deg) and translation error / motion."""
    with torch.no_grad():
        pose = head.decode(head(inputs['x'][:, 0], inputs['x'][:, 1:]))[:, 0]
    return _pose_errors(pose, inputs['gt'][:, 0])


def _pose_errors(pose: torch.Tensor, gt: torch.Tensor) -> List[float]:
    """Median rotation error (deg) and translation error / motion of
    ``(S, 4, 4)`` poses against ``(S, 4, 4)`` targets."""
    rot, trans = zip(*(errors(p, g) for p, g in zip(pose, gt)))
    # the translation median as torch takes it (the lower middle value)
    fraction = torch.tensor(trans) / gt[:, :3, 3].norm(dim=-1).clamp(min=1e-6)
    return [float(np.median(rot)), float(fraction.median())]


def fit_head(train: dict, held_out: dict, loss: str, translation_scale: float,
             steps: int, lr: float) -> dict:
    torch.manual_seed(0)
    losses = dict(loss_photometric=None, loss_pose=dict()) \
        if loss == 'l1 pose' else dict(loss_photometric=dict())
    head = PoseFreeHead(
        in_channels=train['x'].shape[2],
        squeeze_channels=64,
        mid_channels=64,
        translation_scale=translation_scale,
        **losses)
    optim = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=1e-4)
    count = len(train['x'])
    history, tic = [], time.time()
    for step in range(1, steps + 1):
        idx = torch.randperm(count)[:2]
        out = head.loss_by_feat(
            head(train['x'][idx, 0], train['x'][idx, 1:]),
            imgs=train['imgs'][idx],
            depth=train['depth'][idx],
            cam2img=train['cam2img'][idx],
            img_shape=train['img_shape'][idx],
            gt_cur2prev=train['gt'][idx])
        optim.zero_grad()
        sum(v for k, v in out.items() if k != 'loss_smooth').backward()
        optim.step()
        if step % max(steps // 4, 1) == 0 or step == steps:
            history.append(
                dict(
                    step=step,
                    train=_errors(head, train),
                    held_out=_errors(head, held_out)))
    return dict(history=history, seconds=time.time() - tic)


def mean_baseline(train: dict, held_out: dict) -> dict:
    """Errors of the constant prediction: ``train``'s mean translation, the
    identity rotation."""
    mean = torch.eye(4, dtype=torch.float64)
    mean[:3, 3] = train['gt'][:, 0, :3, 3].mean(0)
    return {
        name: _pose_errors(mean.expand_as(part['gt'][:, 0]), part['gt'][:, 0])
        for name, part in (('train', train), ('held_out', held_out))
    }


def detector(args) -> dict:
    torch.manual_seed(0)
    inputs = detector_inputs(args.data_root, args.detector_samples)
    if args.detector_train_samples:
        train = detector_inputs(args.data_root, args.detector_train_samples,
                                'train')
        held_out = inputs
    else:
        half = args.detector_samples // 2
        train = {k: v[:half] for k, v in inputs.items()}
        held_out = {k: v[half:] for k, v in inputs.items()}
    fits = {}
    for loss in ('photometric', 'l1 pose'):
        for scale in args.detector_scales:
            fits[f'{loss}, {scale:g} m per raw unit'] = fit_head(
                train, held_out, loss, scale, args.steps, args.lr)
    motion = inputs['gt'][:, 0, :3, 3].norm(dim=-1)
    return dict(
        samples=len(inputs['x']),
        fitted_samples=len(train['x']),
        baseline=mean_baseline(train, held_out),
        image_hw=inputs['img_shape'][0].tolist(),
        motion_median_m=float(motion.median()),
        landscape=landscape_rows(inputs),
        fits=fits)


def print_detector(out: dict) -> None:
    scan = out['landscape']
    print(f"{out['samples']} moving-camera val samples at "
          f"{out['image_hw'][1]}x{out['image_hw'][0]} (median motion "
          f"{out['motion_median_m']:.2f} m), the released model's depth")
    print('photometric loss (head default) at the identity + t along an '
          'axis, t in m: ' + ', '.join(f'{s:+g}' for s in scan['steps_m']))
    print(f"  identity {scan['identity']:.4f}, exact pose "
          f"{scan['exact']:.4f}")
    for axis, losses in scan['axes'].items():
        print(f'  {axis}: ' + '  '.join(f'{v:.4f}' for v in losses))
    print(f"fresh head fitted on {out['fitted_samples']} samples / held "
          'out: median rot deg / trans fraction of the motion')
    base = out['baseline']
    print(f"  {'constant: mean translation, no rotation':32s} "
          f"{base['train'][0]:.2f}/{base['train'][1]:.0%} "
          f"{base['held_out'][0]:.2f}/{base['held_out'][1]:.0%}")
    for name, res in out['fits'].items():
        cells = '  '.join(
            f"[{h['step']}] {h['train'][0]:.2f}/{h['train'][1]:.0%} "
            f"{h['held_out'][0]:.2f}/{h['held_out'][1]:.0%}"
            for h in res['history'])
        print(f"  {name:32s} {cells}  ({res['seconds']:.0f} s)")
