"""Benchmark DfM: inference latency and peak memory per stage, training
step time and peak memory, and data pipeline throughput.

Usage::

    python tools/benchmark.py [--configs CFG ...] [--device cpu] \\
        [--repeats 3] [--warmup 1] [--shape 320 1248] [--threads N] \\
        [--skip-train] [--skip-pipeline] [--pipeline-samples 20] \\
        [--train-variants fp32 cp bf16 cp+bf16] [--kitti-sample DIR] \\
        [--sequence] [--model-size]

    # the model-size report alone (parameters and FLOPs per stage)
    python tools/benchmark.py --model-size --skip-inference --skip-train \\
        --skip-pipeline --threads 1

Defaults: the paper config (``configs/dfm/dfm_r34_8xb1-60e_kitti-3class.py``)
and the lean config, one preceding frame, the paper's input (KITTI bottom
crop: 320 x 1248 after padding), randomly initialized weights (timing does
not depend on them, except that NMS has few boxes above the score
threshold).

Every measurement runs in a fresh subprocess, so its peak memory is its own.

- Inference (``model.test_step``, batch 1, median over ``--repeats`` runs
  after ``--warmup``), per stage, from forward hooks on the detector's
  sub-modules and wrappers of its methods set from outside (the detector is
  not changed): ``backbone`` (backbone + neck on all frames), ``cost
  volume`` (warping the preceding features to every depth and averaging
  the valid frames, ``TemporalCostVolume.warp``), ``3D aggregation``
  (dual-path 3D aggregation, fusion, depth head), ``lifting`` (the
  semantic x depth volume and its sampling into the voxel grid), ``BEV +
  head`` (``voxel_to_bev``, BEV hourglass, anchor head), ``post-processing``
  (NMS, the depth map, the fusion weight map) and ``other`` (the rest:
  input normalization, geometry).
- Training (``DfMDetector.loss``, backward, AdamW step with the config's
  gradient clipping) on a synthetic sample of the same shape: random
  texture frames, 6 car boxes, a 5 % sparse depth map. Forward stages as
  above.
- Training variants (``--train-variants``, each its own column, with its
  step-time and peak-memory ratio to ``fp32`` of the same config measured
  in the same invocation): ``fp32``, ``cp`` (activation checkpointing,
  ``model.with_cp=True``), ``bf16`` (``AutocastOptimWrapper``: bfloat16
  autocast, float32 islands), ``cp+bf16``, ``imitation`` (with a random
  LiDAR teacher) and ``contiguous-3d`` (the 3D convolutions in the default
  memory layout instead of channels-last, ``model.conv3d_channels_last=
  False``). The tiny CPU configs ``study`` and ``release`` are measured at
  their input size with ``--shape 160 621``.
- Memory: on CPU the peak resident set size (``VmHWM``, reset through
  ``/proc/self/clear_refs`` at the start of each stage / run; where that is
  not possible, ``ru_maxrss``, the process's peak so far); on CUDA
  ``torch.cuda.max_memory_allocated`` (reset likewise). Both are absolute
  (they include the model and, on CPU, the Python process).
- Sequence inference (``--sequence``): time and FLOPs per frame of a
  video, each frame with its ``--num-prev`` predecessors, uncached
  (``model.test_step``: the backbone + neck on all frames) and with the
  feature cache of ``DfMInferencer(feature_cache=...)``
  (``FrameFeatureCache`` and ``predict(..., keep_frame_feats=True)``: the
  backbone + neck on the current frame only, the preceding frames'
  features from the cache). Time: the median over ``--repeats`` frames
  after ``--warmup`` frames (at least ``--num-prev``, which fill the
  cache), per stage as above, the two paths alternating frame by frame in
  one worker. FLOPs per stage: one frame per path under
  ``torch.utils.flop_counter.FlopCounterMode``, by the module hierarchy:
  ``backbone`` (backbone, neck), ``3D aggregation`` (aggregation, fusion,
  depth head), ``lifting`` (voxel lifting), ``BEV + head`` (voxel_to_bev,
  BEV hourglass, anchor head) and ``other`` (the pose head, the detector's
  own ops). The cost volume's warp is bilinear sampling, which
  FlopCounterMode does not count (its few matmuls are in ``other``). The
  cached / uncached ratios of both follow the table.
- Model size (``--model-size``): parameters per stage of each config
  (built by mmdet3d's ``MODELS``) next to the authors' KITTI model, and
  the config's FLOPs per stage of one inference forward
  (``model.test_step``, batch 1, the current frame and ``--num-prev``
  preceding ones) under ``FlopCounterMode``. Stages and the authors'
  parameter counts: ``dfm.compat.official_layout`` (their counts are
  derived from their module definitions: their release needs mmcv 1.x /
  mmdet 2.x, and its LiDAR teacher CUDA ops, so none of its modules can be
  built, nor its FLOPs counted, here). A module's FLOPs go to the stage of
  the longest module path listed for it (``neck.sem_pyramid``: the 2D
  auxiliary head, not the neck).
- Data pipeline: samples/s of the config's training pipeline (flip,
  resize, crop, pad, LiDAR depth map; 2 frames at KITTI size) on a KITTI
  tree built in a temporary folder around the real shared sample
  (``--kitti-sample``), or on a synthetic full-resolution tree when the
  sample is absent; per-transform medians.

The paper reports 0.32 s per frame and 0.012 s for the cost volume on a GPU.
"""
import argparse
import copy
import json
import os
import os.path as osp
import pickle
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Callable, Dict, List, Optional

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
CONFIGS = {
    'paper': REPO / 'configs' / 'dfm' / 'dfm_r34_8xb1-60e_kitti-3class.py',
    'lean': REPO / 'configs' / 'dfm' / 'dfm_r34_1xb1-60e_kitti-3class-lean.py',
    # the tiny CPU configs of the synthetic study and the released model
    # (benchmark them at their input size: --shape 160 621)
    'study':
    REPO / 'configs' / 'dfm' / 'dfm_tiny_1xb2-240i_synthetic-study.py',
    'release': REPO / 'configs' / 'dfm' / 'dfm_tiny_synthetic-release.py',
}
DEFAULT_SAMPLE = REPO.parent / 'shared' / 'data' / 'kitti_temporal_sample'
STAGES = ('backbone', 'cost volume', '3D aggregation', 'lifting', 'BEV + head',
          'post-processing', 'other')
PAPER_GPU = {'total': 0.32, 'cost volume': 0.012}
#: FLOP stages of the sequence measurement: the detector's children counted
FLOP_STAGES = {
    'backbone': ('backbone', 'neck'),
    '3D aggregation': ('aggregation', 'fusion', 'depth_head'),
    'lifting': ('voxel_lifting', ),
    'BEV + head': ('voxel_to_bev', 'bev_backbone', 'bbox_head'),
}
RESULT_TAG = 'BENCHMARK_RESULT '
#: training variants: activation checkpointing and bfloat16 autocast
TRAIN_VARIANTS = {
    'fp32': dict(with_cp=False, bf16=False),
    'cp': dict(with_cp=True, bf16=False),
    'bf16': dict(with_cp=False, bf16=True),
    'cp+bf16': dict(with_cp=True, bf16=True),
    'imitation': dict(with_cp=False, bf16=False, imitation=True),
    # the 3D convolutions in the default layout instead of channels-last
    # (dfm.models.memory_format): the step before that change
    'contiguous-3d': dict(with_cp=False, bf16=False, channels_last=False),
}
#: the LiDAR teacher of the ``imitation`` variant: the KITTI teacher with
#: random weights, its sparse encoder (CUDA only in mmcv 2.1) replaced on the
#: CPU by the dense one with the same function, on 0.1 m input voxels and
#: one stride less in y and x (the config's 0.05 m would need ~11 GB of
#: dense activations)
TEACHER_CONFIG = (
    REPO / 'configs' / 'dfm-teacher' /
    'second-teacher_8xb6-80e_kitti-3class.py')
CPU_TEACHER_VOXEL = [0.1, 0.1, 0.1]
#: The paper's optimizer, for configs without a schedule (model only)
PAPER_OPTIM_WRAPPER = dict(
    type='OptimWrapper',
    optimizer=dict(
        type='AdamW', lr=1e-3, betas=(0.9, 0.999), weight_decay=1e-4),
    clip_grad=dict(max_norm=35, norm_type=2))
# KITTI P2 (training/calib/000008) with the 55 top rows cropped (375 -> 320)
P2_CROPPED = [[7.215377e+02, 0.0, 6.095593e+02, 4.485728e+01],
              [0.0, 7.215377e+02, 1.728540e+02 - 55.0, 2.163791e-01],
              [0.0, 0.0, 1.0, 2.745884e-03], [0.0, 0.0, 0.0, 1.0]]

# -- memory ----------------------------------------------------------------


def _status_mb(field: str) -> float:
    with open('/proc/self/status') as status:
        for line in status:
            if line.startswith(field + ':'):
                return int(line.split()[1]) / 1024.0
    raise KeyError(field)


class PeakMemory:
    """Peak memory (MB) since the last :meth:`reset`: CPU resident set size
    or CUDA allocated memory."""

    def __init__(self, device: torch.device) -> None:
        self.cuda = device.type == 'cuda'
        self.method = 'cuda max_memory_allocated' if self.cuda else 'VmHWM'
        if not self.cuda:
            try:
                self.reset()
            except OSError:
                self.method = 'ru_maxrss'

    def reset(self) -> None:
        if self.cuda:
            torch.cuda.reset_peak_memory_stats()
        elif self.method == 'VmHWM':
            with open('/proc/self/clear_refs', 'w') as refs:
                refs.write('5')

    def peak_mb(self) -> float:
        if self.cuda:
            return torch.cuda.max_memory_allocated() / 2**20
        if self.method == 'VmHWM':
            return _status_mb('VmHWM')
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# -- stage profiling -------------------------------------------------------


class StageProfiler:
    """Time and peak memory of the detector's stages (see the module
    docstring), from hooks and method wrappers installed from outside."""

    def __init__(self, model, device: torch.device) -> None:
        self.device = device
        self.memory = PeakMemory(device)
        self.times: Dict[str, float] = {}
        self.peaks: Dict[str, float] = {}
        self.total_peak = 0.0
        self._open: Dict[str, float] = {}
        self._install(model)

    def sync(self) -> None:
        if self.device.type == 'cuda':
            torch.cuda.synchronize(self.device)

    def _fold_peak(self) -> float:
        """The peak since the last reset, kept in the run's total."""
        peak = self.memory.peak_mb()
        self.total_peak = max(self.total_peak, peak)
        return peak

    def start(self, stage: str) -> None:
        self.sync()
        self._fold_peak()
        self.memory.reset()
        self._open[stage] = time.perf_counter()

    def stop(self, stage: str) -> None:
        self.sync()
        elapsed = time.perf_counter() - self._open.pop(stage)
        self.times[stage] = self.times.get(stage, 0.0) + elapsed
        self.peaks[stage] = max(self.peaks.get(stage, 0.0), self._fold_peak())

    def _wrap(self, owner, name: str, stage: str) -> None:
        method = getattr(owner, name)

        def timed(*args, **kwargs):
            self.start(stage)
            out = method(*args, **kwargs)
            self.stop(stage)
            return out

        setattr(owner, name, timed)

    def _install(self, model) -> None:
        # activation checkpointing re-runs forwards inside the backward
        # pass: that time belongs to 'backward', the hooks stay quiet

        def pre(stage, after: Optional[str] = None):

            def hook(module, args):
                if 'backward' in self._open:
                    return
                if after in self._open:
                    self.stop(after)
                self.start(stage)

            return hook

        def post(stage, then: Optional[str] = None):

            def hook(module, args, output):
                if 'backward' in self._open:
                    return
                self.stop(stage)
                if then is not None:
                    self.start(then)

            return hook

        model.backbone.register_forward_pre_hook(pre('backbone'))
        model.neck.register_forward_hook(post('backbone'))
        if model.cost_volume is not None:
            # the warp and the average over the preceding frames; the
            # volumes are consumed in factored form, never materialized
            self._wrap(model.cost_volume, 'warp', 'cost volume')
        model.aggregation.register_forward_pre_hook(pre('3D aggregation'))
        model.depth_head.register_forward_hook(
            post('3D aggregation', then='lifting'))
        # the voxel lifting runs once (semantic_depth='coarse') or twice
        # ('fine_detached': the fine distribution, then the geometry
        # volume): the lifting stage ends where the BEV stage begins
        model.voxel_to_bev.register_forward_pre_hook(
            pre('BEV + head', after='lifting'))
        model.bbox_head.register_forward_hook(post('BEV + head'))
        for owner, name in ((model.bbox_head, 'predict_by_feat'),
                            (model.depth_head, 'predict_depth_map'),
                            (model.fusion, 'weight_map')):
            self._wrap(owner, name, 'post-processing')

    def measure(self, run: Callable[[], None]) -> Dict[str, float]:
        """Run once; return the total time, its peak memory and the time
        and peak memory of each stage."""
        self.times, self.peaks, self.total_peak = {}, {}, 0.0
        self.sync()
        self.memory.reset()
        start = time.perf_counter()
        run()
        self.sync()
        total = time.perf_counter() - start
        peak = max(self.total_peak, self.memory.peak_mb())
        if self._open:
            raise RuntimeError(f'stages left open: {sorted(self._open)}')
        out = {'total': total, 'peak total': peak}
        for stage, seconds in self.times.items():
            out[stage] = seconds
            out[f'peak {stage}'] = self.peaks[stage]
        out['other'] = total - sum(self.times.values())
        return out


# -- inputs ----------------------------------------------------------------


def _frames(shape, num_frames: int, seed: int = 0) -> List[np.ndarray]:
    """Random BGR textures, each preceding frame shifted by 2 pixels."""
    import cv2
    rng = np.random.default_rng(seed)
    height, width = shape
    noise = rng.random((height, width + 2 * num_frames, 3), np.float32)
    texture = cv2.GaussianBlur(noise, (0, 0), 2.0)
    texture = np.round(texture / texture.max() * 255).astype(np.uint8)
    return [
        np.ascontiguousarray(texture[:, 2 * i:2 * i + width])
        for i in range(num_frames)
    ]


def _forward_pose() -> np.ndarray:
    """The current camera 1 m ahead of the preceding one, 0.5 deg yaw."""
    yaw = np.deg2rad(0.5)
    pose = np.eye(4)
    pose[0, 0] = pose[2, 2] = np.cos(yaw)
    pose[0, 2], pose[2, 0] = np.sin(yaw), -np.sin(yaw)
    pose[:3, 3] = (0.02, 0.0, 1.0)
    return pose


def _results(shape, num_prev: int) -> dict:
    """Multi-frame results keys (docs/conventions.md) of random frames."""
    frames = _frames(shape, num_prev + 1)
    return dict(
        img=frames,
        img_shape=tuple(shape),
        ori_shape=tuple(shape),
        img_aug_mat=[np.eye(3) for _ in frames],
        flip=False,
        cam2img=[np.array(P2_CROPPED) for _ in frames],
        cur2prev=np.stack([_forward_pose()] * num_prev),
        pose_valid=np.ones(num_prev, bool),
        static_camera=False,
        frame_offsets=list(range(1, num_prev + 1)))


def _train_results(shape, num_prev: int) -> dict:
    """:func:`_results` with 6 car boxes, a 5 % sparse depth map and the
    foreground mask of the boxes' image extent."""
    from mmdet3d.structures import CameraInstance3DBoxes

    from dfm.apis import image_boxes
    from dfm.datasets.transforms import boxes_to_mask

    results = _results(shape, num_prev)
    rng = np.random.default_rng(1)
    boxes = np.array(
        [[x, 1.65, z, 3.9, 1.56, 1.6, yaw]
         for x, z, yaw in zip((-4, 3, -1, 5, -6,
                               2), (6, 12, 18, 25, 32,
                                    40), rng.uniform(-np.pi, np.pi, 6))])
    boxes_3d = CameraInstance3DBoxes(boxes.astype(np.float32))
    boxes_2d, _ = image_boxes(boxes_3d, P2_CROPPED, tuple(shape))
    depth = np.zeros(shape, np.float32)
    sparse = rng.random(shape) < 0.05
    depth[sparse] = rng.uniform(2.0, 59.6, int(sparse.sum()))
    results.update(
        gt_bboxes_3d=boxes_3d,
        gt_labels_3d=np.full(6, 2, np.int64),
        depth_map=depth,
        fg_mask=boxes_to_mask(boxes_2d, tuple(shape)))
    return results


def _lidar_points(num_points: int = 20000) -> dict:
    """``points`` (LiDAR frame: x forward, y left, z up; uniform in the
    BEV range, on a ground at -1.73 m and on the 6 car boxes' height band)
    and the matching ``lidar2cam`` (a pure axis rotation) for the teacher."""
    from mmdet3d.structures import LiDARPoints

    rng = np.random.default_rng(2)
    xyz = np.stack([
        rng.uniform(2.0, 59.6, num_points),
        rng.uniform(-30.4, 30.4, num_points),
        rng.choice([-1.73, -1.0, -0.3], num_points)
    ], 1)
    points = np.concatenate([xyz, rng.random((num_points, 1))], 1)
    lidar2cam = np.array(
        [[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]],
        dtype=np.float64)
    return dict(
        points=LiDARPoints(points.astype(np.float32), points_dim=4),
        lidar2cam=lidar2cam)


def _padded(shape) -> tuple:
    """``shape`` rounded up to multiples of 32 (the backbone's stride)."""
    return tuple(-(-int(v) // 32) * 32 for v in shape)


def _batch(results: dict, keys: List[str]):
    """One sample packed (padded to 32 unless it already is) and
    collated."""
    from mmengine.dataset import Compose, pseudo_collate
    transforms = [dict(type='PackDfMInputs', keys=keys)]
    if tuple(results['img'][0].shape[:2]) != _padded(results['img_shape']):
        transforms.insert(0, dict(type='MultiFramePad', size_divisor=32))
    return pseudo_collate([Compose(transforms)(results)])


def _random_teacher(device: torch.device, work_dir: str,
                    student: dict) -> dict:
    """``DfMDetector``'s ``imitation`` with the teacher of
    :data:`TEACHER_CONFIG` on the student's grid (``student``: the model
    config; random weights, saved under ``work_dir``)."""
    from mmdet3d.registry import MODELS
    from mmengine.config import Config
    from mmengine.registry import init_default_scope
    from mmengine.runner import save_checkpoint

    init_default_scope('mmdet3d')
    teacher = Config.fromfile(str(TEACHER_CONFIG)).model
    voxel_size = list(student.voxel_lifting.voxel_size)
    teacher.update(
        voxel_size=voxel_size,
        height_pool=student.voxel_to_bev.height_stride,
        bev_backbone=student.bev_backbone,
        bbox_head=student.bbox_head)
    if device.type == 'cpu':
        teacher.middle_encoder.type = 'DfMDenseVoxelEncoder'
        teacher.voxel_layer.voxel_size = CPU_TEACHER_VOXEL
        # from 0.1 m input voxels: stride 2 once (0.2 m) or twice (0.4 m)
        # in z, y and x
        twice = voxel_size[0] > 2 * CPU_TEACHER_VOXEL[0] + 1e-6
        teacher.middle_encoder.encoder_strides = (1, 2, 2 if twice else 1)
    path = osp.join(work_dir, 'teacher.pth')
    save_checkpoint(dict(state_dict=MODELS.build(teacher).state_dict()), path)
    return dict(
        teacher=teacher,
        teacher_checkpoint=path,
        pairs=[
            dict(
                name='bev',
                channels=student.bev_backbone.channels,
                adapter='conv2d'),
            dict(
                name='volume',
                channels=student.voxel_to_bev.mid_channels,
                adapter='conv3d')
        ])


def _build_model(config: str,
                 device: torch.device,
                 with_cp: bool = False,
                 imitation: Optional[dict] = None,
                 channels_last: bool = True):
    from mmdet3d.registry import MODELS
    from mmengine.config import Config
    from mmengine.registry import init_default_scope

    init_default_scope('mmdet3d')
    cfg = Config.fromfile(config)
    cfg.model.with_cp = with_cp
    cfg.model.conv3d_channels_last = channels_last
    if imitation is not None:
        cfg.model.imitation = imitation
    # random weights are enough to benchmark: no ImageNet download
    cfg.model.backbone.init_cfg = None
    torch.manual_seed(0)
    model = MODELS.build(cfg.model)
    # mmengine's initialization (its log goes to the worker's stdout): the
    # heads' prior-probability bias keeps random scores below the test
    # score threshold, as most anchors of a trained model are
    model.init_weights()
    return cfg, model.to(device)


def _median(runs: List[Dict[str, float]]) -> Dict[str, float]:
    keys = sorted({k for run in runs for k in run})
    return {
        k: statistics.median(run.get(k, 0.0) for run in runs)
        for k in keys
    }


# -- workers ---------------------------------------------------------------


def infer_worker(spec: dict) -> dict:
    device = torch.device(spec['device'])
    cfg, model = _build_model(spec['config'], device)
    model.eval()
    data = _batch(_results(spec['shape'], spec['num_prev']), ['img'])
    profiler = StageProfiler(model, device)
    rss_model = PeakMemory(device).peak_mb()

    def run():
        with torch.no_grad():
            model.test_step(copy.copy(data))

    for _ in range(spec['warmup']):
        profiler.measure(run)
    runs = [profiler.measure(run) for _ in range(spec['repeats'])]
    return dict(
        threads=torch.get_num_threads(),
        median=_median(runs),
        runs=[r['total'] for r in runs],
        memory_method=profiler.memory.method,
        memory_before=rss_model,
        params=sum(p.numel() for p in model.parameters()))


def _sequence_batches(shape, num_prev: int, num_steps: int) -> List[dict]:
    """Collated samples of a video of random-texture frames (2 px of motion
    per frame): step ``t``'s current frame is frame ``t + num_prev``, its
    preceding frames the ``num_prev`` before it, latest first."""
    frames = _frames(shape, num_steps + num_prev)[::-1]
    batches = []
    for step in range(num_steps):
        results = _results(shape, num_prev)
        results['img'] = [
            frames[step + num_prev - k] for k in range(num_prev + 1)
        ]
        batches.append(_batch(results, ['img']))
    return batches


def _flops_per_stage(
        model,
        run: Callable[[], None],
        stages: Dict[str, tuple] = FLOP_STAGES) -> Dict[str, float]:
    """FLOPs of one ``run`` per stage of ``stages`` (stage -> module paths
    in the detector; the FLOPs of a module go to the stage of the longest
    listed path it lies under), by the module hierarchy of
    ``FlopCounterMode``, and ``other`` and ``total``."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        run()
    counts = {
        name: float(sum(ops.values()))
        for name, ops in counter.get_flop_counts().items()
    }
    root = type(model).__name__
    paths = {path: stage for stage, mods in stages.items() for path in mods}

    def inclusive(path: str) -> float:
        return counts.get(f'{root}.{path}', 0.0)

    flops = dict.fromkeys(stages, 0.0)
    for path, stage in paths.items():
        nested = [q for q in paths if q.startswith(path + '.')]
        # the nearest listed sub-modules count for their own stages
        nearest = [
            q for q in nested
            if not any(q.startswith(r + '.') for r in nested)
        ]
        flops[stage] += inclusive(path) - sum(inclusive(q) for q in nearest)
    flops['total'] = counts.get('Global', 0.0)
    flops['other'] = flops['total'] - sum(flops[stage] for stage in stages)
    return flops


def sequence_worker(spec: dict) -> dict:
    """Time and FLOPs per frame of a video, uncached and with the feature
    cache (module docstring)."""
    from dfm.apis import FrameFeatureCache

    device = torch.device(spec['device'])
    cfg, model = _build_model(spec['config'], device)
    model.eval()
    num_prev = spec['num_prev']
    warmup = max(spec['warmup'], num_prev)
    num_steps = warmup + spec['repeats'] + 1
    profiler = StageProfiler(model, device)
    cache = FrameFeatureCache(num_prev)

    def key(frame: int) -> tuple:
        return f'frame {frame}', 0, 0

    def uncached(batch: dict, step: int) -> None:
        model.test_step(copy.copy(batch))

    def cached(batch: dict, step: int) -> None:
        data = model.data_preprocessor(copy.copy(batch), False)
        inputs = data['inputs']
        input_hw = tuple(inputs['imgs'].shape[-2:])
        prev = cache.lookup(
            [[key(step + num_prev - k) for k in range(1, num_prev + 1)]],
            input_hw)
        if prev is None and step >= num_prev:
            raise RuntimeError(f'sequence step {step}: feature cache miss')
        if prev is not None:
            inputs = dict(inputs, prev_frame_feats=prev)
        preds = model(
            inputs,
            data['data_samples'],
            mode='predict',
            keep_frame_feats=True)
        cache.store(key(step + num_prev), preds[0].frame_feats, input_hw)

    # the two paths alternate frame by frame, so a drift in the machine's
    # load affects both alike
    paths = dict(uncached=uncached, cached=cached)
    batches = {
        name: _sequence_batches(spec['shape'], num_prev, num_steps)
        for name in paths
    }
    runs: Dict[str, list] = {name: [] for name in paths}
    with torch.no_grad():
        for step in range(num_steps - 1):
            for name, step_fn in paths.items():
                batch = batches[name][step]
                record = profiler.measure(lambda: step_fn(batch, step))
                if step >= warmup:
                    runs[name].append(record)
        out = dict(threads=torch.get_num_threads())
        for name, step_fn in paths.items():
            out[name] = dict(
                median=_median(runs[name]),
                runs=[r['total'] for r in runs[name]],
                flops=_flops_per_stage(
                    model, lambda: step_fn(batches[name][-1], num_steps - 1)))
    out['memory_method'] = profiler.memory.method
    return out


def _has_module(model, path: str) -> bool:
    for name in path.split('.'):
        model = getattr(model, name, None)
        if model is None:
            return False
    return True


def model_size_worker(spec: dict) -> dict:
    """Parameters per stage of the config and of the authors' model, and
    the config's FLOPs per stage of one inference forward (module
    docstring)."""
    from dfm.compat import (STAGES, official_parameter_numels,
                            parameters_by_stage)

    device = torch.device(spec['device'])
    _, model = _build_model(spec['config'], device)
    model.eval()
    data = _batch(_results(spec['shape'], spec['num_prev']), ['img'])

    def run():
        with torch.no_grad():
            model.test_step(copy.copy(data))

    return dict(
        threads=torch.get_num_threads(),
        params=parameters_by_stage(
            ((name, p.numel()) for name, p in model.named_parameters()),
            'ours'),
        official=parameters_by_stage(official_parameter_numels(), 'official'),
        present=[
            stage.name for stage in STAGES if any(
                _has_module(model, path) for path in stage.ours)
        ],
        inference_stages=[stage.name for stage in STAGES if stage.inference],
        official_stages=[stage.name for stage in STAGES if stage.official],
        flops=_flops_per_stage(model, run,
                               {stage.name: stage.ours
                                for stage in STAGES}))


def train_worker(spec: dict) -> dict:
    from mmengine.config import Config
    from mmengine.optim import build_optim_wrapper

    device = torch.device(spec['device'])
    with tempfile.TemporaryDirectory() as work_dir:
        imitation = _random_teacher(
            device, work_dir,
            Config.fromfile(
                spec['config']).model) if spec.get('imitation') else None
        cfg, model = _build_model(spec['config'], device, spec['with_cp'],
                                  imitation, spec.get('channels_last', True))
    model.train()
    optim_cfg = copy.deepcopy(cfg.get('optim_wrapper', PAPER_OPTIM_WRAPPER))
    if spec['bf16']:
        optim_cfg.update(type='AutocastOptimWrapper', dtype='bfloat16')
    optim_wrapper = build_optim_wrapper(model, optim_cfg)
    keys = ['img', 'gt_bboxes_3d', 'gt_labels_3d', 'depth_map', 'fg_mask']
    results = _train_results(_padded(spec['shape']), spec['num_prev'])
    if spec.get('imitation'):
        keys.append('points')
        results.update(_lidar_points())
    # the depth map is a post-augmentation key: the sample is made at the
    # padded size
    batch = _batch(results, keys)
    profiler = StageProfiler(model, device)
    phases: Dict[str, float] = {}

    def run():
        phases.clear()
        start = time.perf_counter()
        data = model.data_preprocessor(copy.copy(batch), True)
        with optim_wrapper.optim_context(model):
            losses = model(**data, mode='loss')
        loss, _ = model.parse_losses(losses)
        profiler.sync()
        phases['forward'] = time.perf_counter() - start
        profiler.start('backward')
        optim_wrapper.backward(loss)
        profiler.stop('backward')
        profiler.start('optimizer')
        optim_wrapper.step()
        optim_wrapper.zero_grad()
        profiler.stop('optimizer')

    runs = []
    for _ in range(spec['warmup'] + spec['repeats']):
        record = profiler.measure(run)
        record.update({f'phase {k}': v for k, v in phases.items()})
        runs.append(record)
    runs = runs[spec['warmup']:]
    return dict(
        threads=torch.get_num_threads(),
        median=_median(runs),
        runs=[r['total'] for r in runs],
        memory_method=profiler.memory.method)


def _kitti_tree(sample_dir: Path, root: Path) -> None:
    """A KITTI tree around the real sample (sample 000008, the 3rd preceding
    frame, calib, labels, LiDAR, raw pose and mapping)."""
    from dfm.datasets.converters.kitti_io import format_calib, format_label

    with open(sample_dir / 'kitti_000008_infos.pkl', 'rb') as f:
        info = pickle.load(f)[0]
    base = root / 'training'
    for sub in ('image_2', 'prev_2', 'velodyne', 'calib', 'label_2'):
        (base / sub).mkdir(parents=True)
    shutil.copy(sample_dir / '000008.png', base / 'image_2' / '000008.png')
    shutil.copy(sample_dir / '000008_03.png',
                base / 'prev_2' / '000008_03.png')
    shutil.copy(sample_dir / 'kitti_000008.bin',
                base / 'velodyne' / '000008.bin')
    (base / 'calib' / '000008.txt').write_text(format_calib(info['calib']))
    (base / 'label_2' / '000008.txt').write_text(format_label(info['annos']))
    (root / 'ImageSets').mkdir()
    (root / 'ImageSets' / 'train.txt').write_text('000008\n')
    (root / 'ImageSets' / 'val.txt').write_text('')
    shutil.copytree(sample_dir / 'devkit', root / 'devkit')
    drive = root / 'raw' / '2011_09_26_drive_0064_sync'
    drive.mkdir(parents=True)
    shutil.copy(sample_dir / 'raw' / drive.name / 'pose.txt',
                drive / 'pose.txt')


def pipeline_worker(spec: dict) -> dict:
    from mmdet3d.registry import DATASETS
    from mmengine.config import Config
    from mmengine.registry import init_default_scope

    from dfm.datasets.converters import create_kitti_temporal_infos

    init_default_scope('mmdet3d')
    cfg = Config.fromfile(spec['config'])
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / 'kitti'
        sample = Path(spec['kitti_sample'])
        if (sample / '000008.png').is_file():
            _kitti_tree(sample, root)
            source = f'real KITTI sample 000008 ({sample})'
        else:
            from dfm.synthetic import SyntheticConfig, make_synthetic_kitti
            make_synthetic_kitti(
                str(root),
                num_train=2,
                num_val=0,
                seed=0,
                config=SyntheticConfig(image_scale=1.0),
                workers=1,
                progress=False)
            source = 'synthetic full-resolution tree (2 samples)'
        create_kitti_temporal_infos(root, show_progress=False)
        dataset_cfg = copy.deepcopy(cfg.train_dataloader.dataset)
        dataset_cfg.update(
            data_root=str(root) + '/', ann_file='kitti_infos_train.pkl')
        dataset = DATASETS.build(dataset_cfg)
        per_transform: Dict[str, List[float]] = defaultdict(list)

        def timed(transform):
            name = type(transform).__name__

            def call(results):
                start = time.perf_counter()
                out = transform(results)
                per_transform[name].append(time.perf_counter() - start)
                return out

            return call

        dataset.pipeline.transforms = [
            timed(t) for t in dataset.pipeline.transforms
        ]
        for i in range(spec['warmup']):
            dataset[i % len(dataset)]
        per_transform.clear()
        shapes = set()
        start = time.perf_counter()
        for i in range(spec['samples']):
            packed = dataset[i % len(dataset)]
            shapes.add(tuple(packed['inputs']['img'].shape))
        elapsed = time.perf_counter() - start
    return dict(
        samples_per_s=spec['samples'] / elapsed,
        samples=spec['samples'],
        source=source,
        input_shapes=sorted(shapes),
        transforms={
            k: statistics.median(v)
            for k, v in per_transform.items()
        })


WORKERS = dict(
    infer=infer_worker,
    train=train_worker,
    pipeline=pipeline_worker,
    sequence=sequence_worker,
    model_size=model_size_worker)


def _run_worker(spec: dict) -> dict:
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()), '--worker',
        json.dumps(spec)
    ]
    proc = subprocess.run(
        cmd, cwd=REPO, capture_output=True, text=True, env=os.environ.copy())
    for line in proc.stdout.splitlines():
        if line.startswith(RESULT_TAG):
            return json.loads(line[len(RESULT_TAG):])
    raise RuntimeError(f'benchmark worker {spec["kind"]} on '
                       f'{spec.get("config")} failed (exit {proc.returncode}'
                       f'):\n{proc.stderr[-4000:]}')


# -- tables ----------------------------------------------------------------


def _table(title: str, header: List[str], rows: List[List[str]]) -> str:
    widths = [
        max(len(str(row[i])) for row in [header] + rows)
        for i in range(len(header))
    ]

    def line(cells):
        return '| ' + ' | '.join(
            str(c).ljust(w) if i == 0 else str(c).rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths))) + ' |'

    sep = '|' + '|'.join('-' * (w + 2) for w in widths) + '|'
    return '\n'.join([title, line(header), sep] + [line(r) for r in rows])


def _stage_rows(results: Dict[str, dict], stages):
    rows = []
    for stage in stages:
        row = [stage]
        for name, result in results.items():
            med = result['median']
            seconds = med.get(stage, 0.0)
            share = 100.0 * seconds / med['total']
            peak = med.get(f'peak {stage}')
            row += [
                f'{seconds:.3f}', f'{share:.1f} %',
                '-' if peak is None else f'{peak:.0f}'
            ]
        rows.append(row)
    row = ['total']
    for result in results.values():
        med = result['median']
        row += [f'{med["total"]:.3f}', '100.0 %', f'{med["peak total"]:.0f}']
    rows.append(row)
    return rows


def print_inference(results: Dict[str, dict], args, device_name: str):
    header = ['stage']
    for name in results:
        header += [f'{name} s', f'{name} share', f'{name} peak MB']
    header += ['paper GPU s', 'paper share']
    rows = _stage_rows(results, STAGES)
    for row in rows:
        paper = PAPER_GPU.get(row[0])
        row += (['-', '-'] if paper is None else
                [f'{paper:.3f}', f'{100 * paper / PAPER_GPU["total"]:.1f} %'])
    first = next(iter(results.values()))
    title = (f'Inference, batch 1, {args.num_prev + 1} frames of '
             f'{args.shape[0]}x{args.shape[1]}, {device_name}, '
             f'{first["threads"]} threads: median of {args.repeats} '
             f'runs after {args.warmup} warm-up; memory: '
             f'{first["memory_method"]} (peak during the stage / run)')
    print(_table(title, header, rows))
    for name, result in results.items():
        print(f'  {name}: {result["params"] / 1e6:.2f} M parameters, '
              f'{result["memory_before"]:.0f} MB before the first forward; '
              'runs (s): ' + ', '.join(f'{t:.3f}' for t in result['runs']))


def print_training(results: Dict[str, dict], args, device_name: str):
    header = ['part']
    for name in results:
        header += [f'{name} s', f'{name} share', f'{name} peak MB']
    forward_stages = [
        s for s in STAGES if s not in ('post-processing', 'other')
    ]
    rows = []
    for part in forward_stages + [
            'forward: losses, targets', 'forward', 'backward', 'optimizer',
            'total'
    ]:
        row = [part]
        for result in results.values():
            med = result['median']
            peak = med.get(f'peak {part}')
            if part == 'forward: losses, targets':
                seconds = med['phase forward'] - sum(
                    med.get(s, 0.0) for s in forward_stages)
            elif part == 'total':
                seconds, peak = med['total'], med['peak total']
            elif part == 'forward':
                seconds = med['phase forward']
            else:
                seconds = med.get(part, 0.0)
            row += [
                f'{seconds:.3f}', f'{100 * seconds / med["total"]:.1f} %',
                '-' if peak is None else f'{peak:.0f}'
            ]
        rows.append(row)
    first = next(iter(results.values()))
    title = (f'Training step (loss, backward, AdamW), batch 1, '
             f'{args.num_prev + 1} frames of {args.shape[0]}x{args.shape[1]},'
             f' {device_name}, {first["threads"]} threads: median of '
             f'{args.repeats} steps after {args.warmup} warm-up (each row '
             f'its own median); memory: {first["memory_method"]}')
    print(_table(title, header, rows))


def print_variant_ratios(results: Dict[str, dict], configs: Dict[str, str],
                         variants: List[str]) -> None:
    """Step time and peak memory of each variant relative to ``fp32`` of
    the same config (measured in this invocation)."""
    if 'fp32' not in variants:
        return
    for name in configs:
        base = results[f'{name} fp32']['median']
        for variant in variants:
            if variant == 'fp32':
                continue
            med = results[f'{name} {variant}']['median']
            print(f'  {name} {variant} / fp32: step time '
                  f'{med["total"] / base["total"]:.2f}x, peak memory '
                  f'{med["peak total"] / base["peak total"]:.2f}x '
                  f'({med["peak total"]:.0f} MB vs '
                  f'{base["peak total"]:.0f} MB)')


def print_sequence(results: Dict[str, dict], args, device_name: str) -> None:
    """Time and FLOPs per frame of each config, uncached and cached, per
    stage, and the cached / uncached ratios."""
    paths = ('uncached', 'cached')
    header = ['stage']
    for name in results:
        header += [f'{name} {p} s' for p in paths]
        header += [f'{name} {p} GFLOP' for p in paths]
    rows = []
    for stage in STAGES + ('total', ):
        row = [stage]
        for result in results.values():
            row += [
                f'{result[p]["median"].get(stage, 0.0):.3f}' for p in paths
            ]
            row += [
                '-' if stage not in result[p]['flops'] else
                f'{result[p]["flops"][stage] / 1e9:.1f}' for p in paths
            ]
        rows.append(row)
    first = next(iter(results.values()))
    title = (f'Sequence inference per frame, batch 1, each frame with '
             f'{args.num_prev} preceding, {args.shape[0]}x{args.shape[1]}, '
             f'{device_name}, {first["threads"]} threads: uncached '
             '(backbone + neck on all frames) vs feature cache (current frame '
             f'only); time: median of {args.repeats} frames after '
             f'{max(args.warmup, args.num_prev)} warm-up; FLOPs: one frame, '
             'FlopCounterMode (grid sampling not counted)')
    print(_table(title, header, rows))
    for name, result in results.items():
        uncached, cached = result['uncached'], result['cached']
        flops_u, flops_c = (uncached['flops']['total'],
                            cached['flops']['total'])
        time_u, time_c = (uncached['median']['total'],
                          cached['median']['total'])
        print(f'  {name} cached / uncached per frame: FLOPs '
              f'{flops_c / flops_u:.2f}x ({flops_c / 1e9:.1f} vs '
              f'{flops_u / 1e9:.1f} GFLOP), time {time_c / time_u:.2f}x '
              f'({time_c:.3f} s vs {time_u:.3f} s); backbone + neck '
              f'{100 * uncached["flops"]["backbone"] / flops_u:.0f} % of the '
              'uncached FLOPs')


def print_model_size(results: Dict[str, dict], args, device_name: str) -> None:
    """Parameters per stage of each config next to the authors', totals,
    and each config's FLOPs per stage of one inference forward."""
    first = next(iter(results.values()))
    official, official_stages = first['official'], first['official_stages']
    header = [
        'stage', *(f'{name} params' for name in results), 'authors params',
        *(f'{name} GFLOP' for name in results)
    ]

    def cells(stage: str, key: str) -> List[str]:
        """A row's cells of every config: parameters or GFLOP."""
        return [
            (f'{r[key][stage]:,}' if key == 'params' else
             f'{r[key][stage] / 1e9:.1f}') if stage in r['present'] else '-'
            for r in results.values()
        ]

    def at_inference(counts: Dict[str, int]) -> str:
        return f'{sum(counts[s] for s in first["inference_stages"]):,}'

    rows = []
    for stage in official:
        if stage in official_stages or any(stage in r['present']
                                           for r in results.values()):
            rows.append([
                stage, *cells(stage, 'params'),
                f'{official[stage]:,}' if stage in official_stages else '-',
                *cells(stage, 'flops')
            ])
    blank = [''] * (len(results) + 1)
    rows += [
        [
            'other (detector ops)', *blank,
            *(f'{r["flops"]["other"] / 1e9:.1f}' for r in results.values())
        ],
        [
            'total',
            *(f'{sum(r["params"].values()):,}' for r in results.values()),
            f'{sum(official.values()):,}', *(f'{r["flops"]["total"] / 1e9:.1f}'
                                             for r in results.values())
        ],
        [
            'stages run at inference',
            *(at_inference(r['params']) for r in results.values()),
            at_inference(official), *blank[1:]
        ],
    ]
    title = ('Model size: parameters per stage (each config built by '
             "MODELS; the authors' KITTI model: derived from their module "
             'definitions) and FLOPs of one inference forward (test_step, '
             f'batch 1, {args.num_prev + 1} frames of {args.shape[0]}x'
             f'{args.shape[1]}, {device_name}, {first["threads"]} threads, '
             'FlopCounterMode: grid sampling not counted)')
    print(_table(title, header, rows))
    print("  authors: parameter counts derived from their module definitions "
          '(dfm.compat.official_layout; their checkpoint is not available), '
          'buffers left out; their FLOPs cannot be counted here: their '
          'modules need mmcv 1.x / mmdet 2.x (and the LiDAR teacher CUDA '
          'sparse-convolution and voxelization ops), so none of them builds '
          'on this stack')
    print("  '-': no such stage in that model (the LiDAR teacher and the "
          "imitation layers serve only the authors' training; the 2D "
          'auxiliary head is trained but not run at inference: its FLOPs '
          'are those of the semantic pyramid the neck computes for it)')


def print_pipeline(result: dict) -> None:
    rows = [[name, f'{1000 * seconds:.1f}']
            for name, seconds in result['transforms'].items()]
    rows.append(['samples/s', f'{result["samples_per_s"]:.2f}'])
    title = (f'Data pipeline (training, full augmentation), '
             f'{result["samples"]} samples from the {result["source"]}, one '
             f'process; inputs {result["input_shapes"]}')
    print(_table(title, ['transform', 'median ms'], rows))


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description='DfM benchmarks',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__)
    parser.add_argument(
        '--configs',
        nargs='+',
        default=list(CONFIGS),
        help=f'config files or names {sorted(CONFIGS)}')
    parser.add_argument('--device', default='cpu')
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--warmup', type=int, default=1)
    parser.add_argument(
        '--shape',
        type=int,
        nargs=2,
        default=(320, 1248),
        metavar=('H', 'W'),
        help='input image size (the paper: 320 rows of KITTI, padded)')
    parser.add_argument('--num-prev', type=int, default=1)
    parser.add_argument(
        '--threads',
        type=int,
        help='torch intra-op threads (default: torch\'s)')
    parser.add_argument(
        '--train-variants',
        nargs='+',
        default=['fp32', 'cp'],
        choices=list(TRAIN_VARIANTS),
        help='training variants per config (default: fp32 cp)')
    parser.add_argument(
        '--sequence',
        action='store_true',
        help='also measure sequence inference per frame, uncached vs the '
        'feature cache (time and FLOPs per stage, ratios)')
    parser.add_argument(
        '--model-size',
        action='store_true',
        help="also report parameters per stage next to the authors' model "
        'and FLOPs per stage of one inference forward')
    parser.add_argument('--skip-inference', action='store_true')
    parser.add_argument('--skip-train', action='store_true')
    parser.add_argument('--skip-pipeline', action='store_true')
    parser.add_argument('--pipeline-samples', type=int, default=20)
    parser.add_argument(
        '--pipeline-config',
        default=str(CONFIGS['paper']),
        help='config whose training pipeline is measured')
    parser.add_argument(
        '--kitti-sample',
        default=str(DEFAULT_SAMPLE),
        help='folder of the real KITTI sample (README of shared/data)')
    parser.add_argument('--worker', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.warmup < 0 or args.num_prev < 1:
        parser.error('--repeats >= 1, --warmup >= 0, --num-prev >= 1')
    if min(args.shape) < 32:
        parser.error(f'--shape must be at least 32 x 32, got {args.shape}')
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker is not None:
        import dfm  # noqa: F401  (registers the DfM modules)
        spec = json.loads(args.worker)
        if spec.get('threads') is not None:
            torch.set_num_threads(spec['threads'])
        result = WORKERS[spec['kind']](spec)
        print(RESULT_TAG + json.dumps(result))
        return 0
    configs = {
        name if name in CONFIGS else Path(name).stem:
        str(CONFIGS.get(name, name))
        for name in args.configs
    }
    device = torch.device(args.device)
    device_name = (
        torch.cuda.get_device_name(device) if device.type == 'cuda' else 'CPU')
    base = dict(
        threads=args.threads,
        device=args.device,
        shape=list(args.shape),
        num_prev=args.num_prev,
        warmup=args.warmup,
        repeats=args.repeats)
    if not args.skip_inference:
        results = {
            name: _run_worker(dict(base, kind='infer', config=path))
            for name, path in configs.items()
        }
        print_inference(results, args, device_name)
        print()
    if args.sequence:
        results = {
            name: _run_worker(dict(base, kind='sequence', config=path))
            for name, path in configs.items()
        }
        print_sequence(results, args, device_name)
        print()
    if args.model_size:
        results = {
            name: _run_worker(dict(base, kind='model_size', config=path))
            for name, path in configs.items()
        }
        print_model_size(results, args, device_name)
        print()
    if not args.skip_train:
        results = {
            f'{name} {variant}':
            _run_worker(
                dict(
                    base, kind='train', config=path,
                    **TRAIN_VARIANTS[variant]))
            for name, path in configs.items()
            for variant in args.train_variants
        }
        print_training(results, args, device_name)
        print_variant_ratios(results, configs, args.train_variants)
        print()
    if not args.skip_pipeline:
        print_pipeline(
            _run_worker(
                dict(
                    kind='pipeline',
                    config=str(args.pipeline_config),
                    warmup=2,
                    samples=args.pipeline_samples,
                    kitti_sample=args.kitti_sample)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
