"""``DfMInferencer``: DfM on your own frames, without dataset info files.

An mmengine ``BaseInferencer`` registered in mmdet3d's ``INFERENCERS`` as
``'DfMInferencer'`` (alias ``'det3d-dfm'``)::

    from dfm.apis import DfMInferencer
    inferencer = DfMInferencer('configs/dfm/dfm_r34_8xb1-60e_kitti-3class.py',
                               'epoch_60.pth', device='cpu')
    result = inferencer(
        dict(img='cur.png', prev_imgs=['prev.png'], cam2img=P2,
             cur2prev=cur2prev),
        out_dir='outputs', pred_score_thr=0.3)

An input is a dict (or a list of them):

- ``img``: the current image, a file path or an ``(H, W, 3)`` BGR array
  (mmcv/cv2 order, as mmdet's inferencers take arrays);
- ``prev_imgs``: the preceding image(s) (N >= 1 paths or arrays, of the
  current image's size); empty or absent: the static-camera fallback of the
  dataset (the current image stands in with the identity motion,
  ``static_camera=True``);
- ``cam2img``: 3x3, 3x4 or 4x4 intrinsics of the camera (all frames), or a
  list of N + 1 of them (current first);
- ``cur2prev``: ``(4, 4)`` or ``(N, 4, 4)`` current camera -> preceding
  camera (``projects/DfM/docs/conventions.md``). Required by models that
  use the ego-motion; pose-free models (a ``pose_head`` in ``'pose_free'``
  mode) and ``mode='mono_only'`` models take none: their preceding frames
  get the identity placeholder with ``pose_valid=False``, as the dataset
  gives them with ``require_pose=False``;
- optional ``frame_offsets`` (N ints, metadata), ``name`` (output file
  stem; default: the image file stem, else a running index) and
  ``gt_bboxes_3d`` (camera boxes, ``CameraInstance3DBoxes`` or ``(M, 7)``:
  drawn in green on the image and in the bird's-eye view, each prediction
  matched to them), ``lidar_points`` (``(P, 3+)`` LiDAR points of the
  current frame) with ``lidar2cam`` (``(4, 4)`` LiDAR -> camera, e.g. KITTI's
  ``R0_rect @ Tr_velo_to_cam``): drawn in the bird's-eye view, and the
  depth-error picture against them.

The test pipeline is the config's test pipeline geometry (its bottom crop,
padding and fixed resizes, so the model sees what it saw in training) with
the loading of LiDAR and annotations removed and ``DfMInferencerLoader`` in
place of ``LoadMultiFrameImages``. Configs without a test dataloader (model
only, e.g. ``dfm_tiny_synthetic.py``) get no crop and a padding to 32.

Outputs under ``out_dir`` (per input ``NAME``): ``preds/NAME.json``
(:func:`dfm.apis.outputs.prediction_to_dict`), ``kitti/NAME.txt`` (KITTI
result lines, :func:`dfm.apis.outputs.kitti_result_lines`) and
``vis/NAME_{boxes,bev,depth,error,fusion}.png`` (``DfMLocalVisualizer.render``;
``error`` with LiDAR) and the per-frame panel of them ``vis/NAME_panel.jpg``
(``DfMLocalVisualizer.render_panel``). With ground truth or LiDAR the JSON
also holds the matching and the depth error
(:func:`dfm.apis.outputs.evaluation_to_dict`).
The ``.txt`` and ``.json`` hold every detection the model returns (its
``test_cfg.score_thr`` and NMS apply); ``pred_score_thr`` only selects the
boxes drawn.
"""
import inspect
import logging
import os.path as osp
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Union

import cv2
import mmcv
import mmengine
import numpy as np
import torch
from mmcv.transforms import BaseTransform
from mmdet3d.registry import INFERENCERS, MODELS, TRANSFORMS
from mmdet3d.structures import CameraInstance3DBoxes
from mmengine.dataset import Compose, pseudo_collate
from mmengine.infer.infer import BaseInferencer, ModelType
from mmengine.logging import print_log
from mmengine.model.utils import revert_sync_batchnorm
from mmengine.registry import init_default_scope
from mmengine.runner.checkpoint import _load_checkpoint
from mmengine.visualization import Visualizer
from rich.progress import track

from ..datasets.transforms import PackDfMInputs
from ..visualization import DfMLocalVisualizer
from .inputs import as_cam2img, as_cur2prev
from .outputs import evaluation_to_dict, kitti_result_lines, prediction_to_dict

#: Test-pipeline transforms kept (the image geometry the model was trained
#: with); their randomness is checked.
GEOMETRY_TRANSFORMS = ('MultiFrameRandomResize', 'MultiFrameBottomCrop',
                       'MultiFramePad')
#: Test-pipeline transforms replaced or removed: the loading of the frames,
#: LiDAR and annotations (and LiDAR-derived maps), and the packing.
LOADING_TRANSFORMS = ('LoadMultiFrameImages', 'LoadPointsFromFile',
                      'LoadAnnotations3D', 'KeyMapper', 'PointsToDepthMap',
                      'PackDfMInputs')
#: Geometry of configs without a test pipeline.
DEFAULT_GEOMETRY = (dict(type='MultiFramePad', size_divisor=32), )
#: Metainfo packed for inference: PackDfMInputs' keys, the output name and
#: the intrinsics of the original (not augmented) frames.
INFER_META_KEYS = tuple(
    inspect.signature(
        PackDfMInputs.__init__).parameters['meta_keys'].default) + (
            'sample_name', 'ori_cam2img')
#: Width (pixels) of the image tiles of the per-frame panels, and their
#: JPEG quality.
PANEL_TILE_WIDTH = 640
PANEL_JPEG_QUALITY = 90
#: How far outside the image the principal point may lie before it is
#: reported as suspicious (fraction of the image size).
PRINCIPAL_POINT_MARGIN = 0.25

InputType = Union[str, np.ndarray]


def check_image_file(path: Union[str, Path], what: str) -> None:
    """Fail early, in one line, on an image path that cannot be an image.

    Args:
        path (str | Path): The image file.
        what (str): Which image it is, for the message (e.g. ``'current'``).

    Raises:
        FileNotFoundError: ``path`` is not a file.
        ValueError: the file is empty (``mmcv.imread`` would raise a
            ``cv2.error`` deep inside OpenCV instead).
    """
    if not osp.isfile(path):
        raise FileNotFoundError(f'{what} image not found: {path}')
    if osp.getsize(path) == 0:
        raise ValueError(f'{what} image {path} is empty (0 bytes); expected '
                         'a PNG or JPEG file')


def _load_image(image: InputType, what: str) -> np.ndarray:
    if isinstance(image, (str, Path)):
        path = str(image)
        check_image_file(path, what)
        try:
            array = mmcv.imread(path, flag='color')
        except cv2.error:
            array = None
        if array is None:
            raise ValueError(f'{what} image {path} could not be decoded; '
                             'expected a PNG or JPEG file')
        return array
    if not isinstance(image, np.ndarray) or image.ndim != 3 or \
            image.shape[2] != 3:
        raise ValueError(f'{what} image: expected a file path or an (H, W, 3)'
                         ' BGR array, got '
                         f'{getattr(image, "shape", type(image).__name__)}')
    return image


def _describe(image: InputType) -> str:
    return str(image) if isinstance(image, (str, Path)) else 'array'


def check_principal_point(cam2img: np.ndarray, img_hw: tuple,
                          name: str) -> None:
    """Warn when the principal point lies far outside the image (the
    intrinsics are likely those of another image size)."""
    height, width = img_hw
    cx, cy = cam2img[0, 2] / cam2img[2, 2], cam2img[1, 2] / cam2img[2, 2]
    margin_x = PRINCIPAL_POINT_MARGIN * width
    margin_y = PRINCIPAL_POINT_MARGIN * height
    if not (-margin_x <= cx <= width + margin_x
            and -margin_y <= cy <= height + margin_y):
        print_log(
            f'{name}: principal point ({cx:.1f}, {cy:.1f}) lies far outside '
            f'the {width}x{height} image: are the intrinsics those of this '
            'image size?',
            logger='current',
            level=logging.WARNING)


@TRANSFORMS.register_module()
class DfMInferencerLoader(BaseTransform):
    """Load a normalized ``DfMInferencer`` input into the multi-frame
    results keys of ``projects/DfM/docs/conventions.md``.

    Required keys: ``img`` and ``prev_imgs`` (paths or ``(H, W, 3)`` BGR
    arrays), ``cam2img`` (N + 1 ``(4, 4)``), ``cur2prev`` ``(N, 4, 4)``,
    ``pose_valid`` ``(N,)``, ``static_camera``, ``frame_offsets``,
    ``sample_name``.

    Added keys: ``img`` (list of N + 1 arrays, current first), ``img_path``
    and ``prev_img_paths`` (for file inputs), ``img_shape``, ``ori_shape``,
    ``img_aug_mat`` (identities), ``flip`` (False) and ``ori_cam2img`` (the
    intrinsics before the augmentation transforms).
    """

    def transform(self, results: dict) -> dict:
        """Load the frames.

        Raises:
            FileNotFoundError: an image file does not exist.
            ValueError: an image cannot be decoded, is not 3-channel, or its
                size differs from the current image's (both named).
        """
        current = _load_image(results['img'], 'current')
        frames = [current]
        for i, prev in enumerate(results['prev_imgs']):
            image = _load_image(prev, f'preceding frame {i}')
            if image.shape[:2] != current.shape[:2]:
                raise ValueError(
                    f'preceding frame {i} ({_describe(prev)}) has size '
                    f'{image.shape[:2]} (H, W), but the current image '
                    f'({_describe(results["img"])}) has {current.shape[:2]}:'
                    ' all frames must come from one camera at one '
                    'resolution')
            frames.append(image)
        check_principal_point(results['cam2img'][0], current.shape[:2],
                              f'{results["sample_name"]}: cam2img')
        out = dict(
            img=frames,
            img_shape=current.shape[:2],
            ori_shape=current.shape[:2],
            img_aug_mat=[np.eye(3) for _ in frames],
            flip=False,
            cam2img=[
                np.array(m, dtype=np.float64) for m in results['cam2img']
            ],
            ori_cam2img=[
                np.array(m, dtype=np.float64) for m in results['cam2img']
            ],
            cur2prev=np.array(results['cur2prev'], dtype=np.float64),
            pose_valid=np.array(results['pose_valid'], dtype=bool),
            static_camera=bool(results['static_camera']),
            frame_offsets=list(results['frame_offsets']),
            sample_name=results['sample_name'])
        if isinstance(results['img'], (str, Path)):
            out['img_path'] = str(results['img'])
        if all(isinstance(p, (str, Path)) for p in results['prev_imgs']):
            out['prev_img_paths'] = [str(p) for p in results['prev_imgs']]
        return out


def _find_pipeline(dataset_cfg) -> Optional[list]:
    """The pipeline of a dataset config, through dataset wrappers."""
    while dataset_cfg is not None:
        if 'pipeline' in dataset_cfg:
            return list(dataset_cfg['pipeline'])
        dataset_cfg = dataset_cfg.get('dataset')
    return None


def pipeline_geometry(cfg: mmengine.Config) -> List[dict]:
    """The image-geometry transforms of a config's test pipeline.

    Returns:
        The kept transform configs (see :data:`GEOMETRY_TRANSFORMS`), or
        :data:`DEFAULT_GEOMETRY` when the config has no test pipeline.

    Raises:
        ValueError: the pipeline has a transform the inferencer cannot run
            on raw frames, or a random geometric transform (inference must
            be deterministic and in the input's own camera frame).
    """
    dataloader = cfg.get('test_dataloader')
    pipeline = None if dataloader is None else _find_pipeline(
        dataloader.get('dataset'))
    if pipeline is None:
        return [dict(t) for t in DEFAULT_GEOMETRY]
    kept = []
    for transform in pipeline:
        kind = transform['type']
        if kind in LOADING_TRANSFORMS:
            continue
        if kind == 'MultiFrameRandomFlip' and transform.get('prob', 0.5) == 0:
            continue
        if kind == 'MultiFrameRandomResize':
            low, high = transform.get('scale_range', (0.95, 1.05))
            if low != high:
                raise ValueError(
                    'test pipeline: MultiFrameRandomResize with scale_range '
                    f'({low}, {high}) is random; inference needs a fixed '
                    'scale (low == high)')
        if kind not in GEOMETRY_TRANSFORMS:
            raise ValueError(
                f'test pipeline: {kind} cannot run in DfMInferencer (it keeps'
                f' {", ".join(GEOMETRY_TRANSFORMS)} and replaces '
                f'{", ".join(LOADING_TRANSFORMS)})')
        kept.append(dict(transform))
    return kept


def load_fitting_checkpoint(model: torch.nn.Module, path: str) -> dict:
    """Load a checkpoint whose state dict must fit ``model`` exactly.

    Args:
        model: the model built from the config.
        path: checkpoint file (mmengine's, or a bare state dict).

    Returns:
        The loaded checkpoint dict.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: it cannot be read, or its parameters do not fit the
            model (missing or unexpected keys, or shape mismatches; a few
            are named).
    """
    if not osp.isfile(path):
        raise FileNotFoundError(f'checkpoint not found: {path}')
    try:
        checkpoint = _load_checkpoint(path, map_location='cpu')
    except Exception as err:  # torch/pickle raise many types
        raise ValueError(f'checkpoint {path} could not be read: '
                         f'{type(err).__name__}: {err}') from None
    if not isinstance(checkpoint, dict):
        raise ValueError(f'checkpoint {path}: expected a dict, got '
                         f'{type(checkpoint).__name__}')
    state = checkpoint.get('state_dict', checkpoint)
    state = {
        k[len('module.'):] if k.startswith('module.') else k: v
        for k, v in state.items()
    }
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    mismatched = [
        f'{k} (checkpoint {tuple(state[k].shape)}, model '
        f'{tuple(own[k].shape)})' for k in own
        if k in state and tuple(state[k].shape) != tuple(own[k].shape)
    ]
    problems = []
    for what, keys in (('missing from the checkpoint',
                        missing), ('unexpected in the checkpoint', unexpected),
                       ('with mismatched shapes', mismatched)):
        if keys:
            problems.append(f'{len(keys)} key(s) {what}, e.g. '
                            f'{", ".join(keys[:3])}')
    if problems:
        raise ValueError(f'checkpoint {path} does not fit the model of the '
                         f'config: {"; ".join(problems)}')
    model.load_state_dict(state, strict=True)
    return checkpoint


@INFERENCERS.register_module(name='det3d-dfm')
@INFERENCERS.register_module()
class DfMInferencer(BaseInferencer):
    """DfM inference on raw frames (inputs and outputs: module docstring).

    Args:
        model (str or Config): Config file or config.
        weights (str, optional): Checkpoint; None runs randomly initialized
            weights (with a warning).
        device (str, optional): e.g. ``'cpu'``, ``'cuda:0'``; None picks
            the available device.
        scope (str): Registry scope. Defaults to ``'mmdet3d'``.
        show_progress (bool): A progress bar over the batches.
        panel_tile_width (int): Width (pixels) of the image tiles of the
            per-frame panels (their size).
    """

    preprocess_kwargs: set = set()
    forward_kwargs: set = set()
    visualize_kwargs: set = {
        'return_vis', 'draw_pred', 'pred_score_thr', 'img_out_dir',
        'no_save_vis', 'return_panel'
    }
    postprocess_kwargs: set = {
        'print_result', 'pred_out_dir', 'return_datasample', 'no_save_pred'
    }

    def __init__(self,
                 model: Union[ModelType, str],
                 weights: Optional[str] = None,
                 device: Optional[str] = None,
                 scope: str = 'mmdet3d',
                 show_progress: bool = False,
                 panel_tile_width: int = PANEL_TILE_WIDTH) -> None:
        if model is None:
            raise ValueError('DfMInferencer needs the config (model=...): '
                             'the test geometry and the class names come '
                             'from it')
        self.num_predicted_frames = 0
        self.panel_tile_width = int(panel_tile_width)
        init_default_scope(scope)
        super().__init__(
            model=model,
            weights=weights,
            device=device,
            scope=scope,
            show_progress=show_progress)
        self.model = revert_sync_batchnorm(self.model)

    # -- model, pipeline, visualizer -------------------------------------

    def _init_model(self,
                    cfg: mmengine.Config,
                    weights: Optional[str],
                    device: str = 'cpu') -> torch.nn.Module:
        model = MODELS.build(cfg.model)
        meta = {}
        if weights is None:
            print_log(
                'DfMInferencer: no checkpoint given, the model runs with '
                'randomly initialized weights',
                logger='current',
                level=logging.WARNING)
            model.init_weights()
        else:
            meta = load_fitting_checkpoint(model, weights).get('meta', {})
        classes = (meta.get('dataset_meta') or {}).get('classes')
        if classes is None:
            classes = cfg.get('class_names')
        if classes is None:
            dataloader = cfg.get('test_dataloader') or {}
            classes = ((dataloader.get('dataset') or {}).get('metainfo')
                       or {}).get('classes')
        num_classes = model.bbox_head.num_classes
        if classes is None or len(classes) != num_classes:
            raise ValueError(
                f'DfMInferencer: the model predicts {num_classes} classes; '
                'their names must come from the checkpoint meta '
                '(dataset_meta.classes) or the config (class_names), got '
                f'{classes}')
        model.dataset_meta = dict(classes=list(classes))
        model.cfg = cfg
        model.to(device)
        model.eval()
        return model

    def _init_collate(self, cfg: mmengine.Config) -> Callable:
        # the multi-frame samples are collated as the DfM dataloaders do
        return pseudo_collate

    def _init_pipeline(self, cfg: mmengine.Config) -> Compose:
        return Compose([
            dict(type='DfMInferencerLoader'), *pipeline_geometry(cfg),
            dict(
                type='PackDfMInputs', keys=['img'], meta_keys=INFER_META_KEYS)
        ])

    def _init_visualizer(self, cfg: mmengine.Config) -> Visualizer:
        lifting = self.model.voxel_lifting
        bev_x_min, bev_y_min, _, bev_x_max, bev_y_max, _ = (
            lifting.point_cloud_range)
        # BEV frame (x forward, y left) -> camera x = -y, z = x
        bev_range = (-bev_y_max, -bev_y_min, 0.0, bev_x_max)
        name = f'dfm_inferencer_{id(self)}'
        return DfMLocalVisualizer(name=name, bev_range=bev_range)

    @property
    def pose_required(self) -> bool:
        """Whether the model reads the ego-motion ``cur2prev``: False for
        ``mode='mono_only'`` and for a ``pose_head`` in ``'pose_free'``
        mode."""
        if getattr(self.model, 'mode', 'fused') == 'mono_only':
            return False
        pose_head = getattr(self.model, 'pose_head', None)
        return getattr(pose_head, 'mode', None) != 'pose_free'

    @property
    def class_names(self) -> List[str]:
        return list(self.model.dataset_meta['classes'])

    # -- inputs -----------------------------------------------------------

    def _inputs_to_list(self, inputs: Union[dict, Sequence[dict]]) -> list:
        """Validate and normalize the inputs (see the module docstring).

        Raises:
            ValueError: a field is missing or malformed: bad calibration,
                bad or missing pose, or inconsistent frame counts.
        """
        if isinstance(inputs, dict):
            inputs = [inputs]
        if not isinstance(inputs, (list, tuple)) or not all(
                isinstance(x, dict) for x in inputs):
            raise ValueError('DfMInferencer: inputs must be a dict or a list '
                             'of dicts (img, prev_imgs, cam2img, cur2prev, '
                             '...)')
        return [
            self._normalize(item, self.num_predicted_frames + i)
            for i, item in enumerate(inputs)
        ]

    def _normalize(self, item: dict, index: int) -> dict:
        known = {
            'img', 'prev_imgs', 'cam2img', 'cur2prev', 'frame_offsets', 'name',
            'gt_bboxes_3d', 'lidar_points', 'lidar2cam'
        }
        unknown = set(item) - known
        if unknown:
            raise ValueError(f'input {index}: unknown field(s) '
                             f'{sorted(unknown)}; expected {sorted(known)}')
        for key in ('img', 'cam2img'):
            if item.get(key) is None:
                raise ValueError(f'input {index}: {key!r} is required')
        img = item['img']
        prev_imgs = item.get('prev_imgs')
        if prev_imgs is None:
            prev_imgs = []
        elif isinstance(prev_imgs, (str, Path, np.ndarray)):
            prev_imgs = [prev_imgs]
        prev_imgs = list(prev_imgs)
        static = len(prev_imgs) == 0
        cur2prev = item.get('cur2prev')
        if static:
            if cur2prev is not None:
                raise ValueError(f'input {index}: cur2prev given without a '
                                 'preceding image')
            print_log(
                f'input {index}: no preceding image, the current image '
                'stands in with the identity motion (static camera)',
                logger='current',
                level=logging.WARNING)
            prev_imgs = [img]
            cur2prev = np.eye(4)[None]
            pose_valid = np.ones(1, dtype=bool)
            offsets = [0]
        else:
            num_prev = len(prev_imgs)
            offsets = list(item.get('frame_offsets') or range(1, num_prev + 1))
            if len(offsets) != num_prev:
                raise ValueError(f'input {index}: {len(offsets)} '
                                 f'frame_offsets for {num_prev} preceding '
                                 'image(s)')
            if cur2prev is None:
                if self.pose_required:
                    raise ValueError(
                        f'input {index}: cur2prev (the ego-motion from the '
                        'current to each preceding camera) is required: the '
                        'model of this config warps the preceding frames '
                        'with it; give the pose, or use a pose-free config')
                cur2prev = np.tile(np.eye(4), (num_prev, 1, 1))
                pose_valid = np.zeros(num_prev, dtype=bool)
            else:
                cur2prev = as_cur2prev(cur2prev, num_prev,
                                       f'input {index}: cur2prev')
                pose_valid = np.ones(num_prev, dtype=bool)
        cam2img = self._cam2img_list(item['cam2img'],
                                     len(prev_imgs) + 1, index)
        name = item.get('name')
        if name is None:
            name = (
                Path(img).stem if isinstance(img,
                                             (str, Path)) else f'{index:06d}')
        gt = item.get('gt_bboxes_3d')
        if gt is not None and not isinstance(gt, CameraInstance3DBoxes):
            array = np.asarray(gt, dtype=np.float32)
            if array.ndim != 2 or array.shape[1] != 7:
                raise ValueError(f'input {index}: gt_bboxes_3d must be '
                                 'CameraInstance3DBoxes or (M, 7), got shape'
                                 f' {array.shape}')
            gt = CameraInstance3DBoxes(array)
        return dict(
            lidar_points_cam=self._lidar_points_cam(item, index),
            img=img,
            prev_imgs=prev_imgs,
            cam2img=cam2img,
            cur2prev=cur2prev,
            pose_valid=pose_valid,
            static_camera=static,
            frame_offsets=offsets,
            sample_name=str(name),
            gt_bboxes_3d=gt)

    @staticmethod
    def _lidar_points_cam(item: dict, index: int) -> Optional[np.ndarray]:
        """``(P, 3)`` camera-frame LiDAR points of an input, or None."""
        points, lidar2cam = item.get('lidar_points'), item.get('lidar2cam')
        if points is None and lidar2cam is None:
            return None
        if points is None or lidar2cam is None:
            raise ValueError(f'input {index}: lidar_points and lidar2cam go '
                             'together (the points are drawn in the camera '
                             'frame)')
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] < 3:
            raise ValueError(f'input {index}: lidar_points: expected (P, 3+),'
                             f' got shape {points.shape}')
        lidar2cam = np.asarray(lidar2cam, dtype=np.float64)
        if lidar2cam.shape != (4, 4) or not np.isfinite(lidar2cam).all():
            raise ValueError(f'input {index}: lidar2cam: expected a finite '
                             f'(4, 4) matrix, got shape {lidar2cam.shape}')
        xyz = points[np.isfinite(points[:, :3]).all(axis=1), :3]
        return xyz @ lidar2cam[:3, :3].T + lidar2cam[:3, 3]

    @staticmethod
    def _cam2img_list(value, num_frames: int, index: int) -> List[np.ndarray]:
        array = np.asarray(
            value, dtype=np.float64) if not isinstance(
                value, np.ndarray) else value.astype(np.float64)
        name = f'input {index}: cam2img'
        if array.ndim == 2:
            return [as_cam2img(array, name)] * num_frames
        if array.ndim != 3 or len(array) != num_frames:
            raise ValueError(f'{name}: expected one camera matrix or '
                             f'{num_frames} (one per frame), got shape '
                             f'{array.shape}')
        return [as_cam2img(m, f'{name}[{i}]') for i, m in enumerate(array)]

    # -- run ----------------------------------------------------------------

    def __call__(self,
                 inputs: Union[dict, Sequence[dict]],
                 batch_size: int = 1,
                 return_datasamples: bool = False,
                 out_dir: str = '',
                 **kwargs) -> dict:
        """Run the model on the inputs.

        Args:
            inputs: one input dict or a list (module docstring).
            batch_size: samples per forward pass.
            return_datasamples: return the ``Det3DDataSample`` predictions
                instead of dicts.
            out_dir: where to write ``preds/``, ``kitti/`` and ``vis/``;
                empty: nothing is written.
            **kwargs: ``pred_score_thr`` (boxes drawn), ``return_vis``,
                ``return_panel`` (the panel among the pictures returned),
                ``draw_pred``, ``no_save_vis``, ``no_save_pred``,
                ``print_result``.

        Returns:
            dict: ``predictions`` (one dict or data sample per input) and
            ``visualization`` (one dict of RGB pictures per input, when
            drawn).
        """
        kwargs['img_out_dir'] = out_dir
        kwargs['pred_out_dir'] = out_dir
        _, _, visualize_kwargs, postprocess_kwargs = self._dispatch_kwargs(
            **kwargs)
        ori_inputs = self._inputs_to_list(inputs)
        chunks = list(self._get_chunk_data(ori_inputs, batch_size))
        results = dict(predictions=[], visualization=[])
        for chunk in (track(chunks, description='Inference')
                      if self.show_progress else chunks):
            data = self.collate_fn([
                self.pipeline({
                    k: v
                    for k, v in item.items()
                    if k not in ('gt_bboxes_3d', 'lidar_points_cam')
                }) for item in chunk
            ])
            preds = self.forward(data)
            visualization = self.visualize(chunk, preds, **visualize_kwargs)
            evaluations = [
                self._evaluate(item, pred) for item, pred in zip(chunk, preds)
            ]
            out = self.postprocess(
                preds,
                visualization,
                return_datasamples,
                evaluations=evaluations,
                **postprocess_kwargs)
            results['predictions'].extend(out['predictions'])
            if out['visualization'] is not None:
                results['visualization'].extend(out['visualization'])
        self.num_predicted_frames += len(ori_inputs)
        return results

    def _evaluate(self, item: dict, pred) -> Optional[dict]:
        """The JSON fields of ``DfMLocalVisualizer.evaluate`` (all
        predictions) for an input with ground truth or LiDAR, else None."""
        gt, points = item.get('gt_bboxes_3d'), item.get('lidar_points_cam')
        if gt is None and points is None:
            return None
        stats = self.visualizer.evaluate(
            pred, np.asarray(pred.metainfo['ori_cam2img'][0]),
            tuple(pred.metainfo['ori_shape'][:2]), gt, points)
        return evaluation_to_dict(stats, None if gt is None else len(gt))

    def visualize(self,
                  inputs: List[dict],
                  preds: list,
                  return_vis: bool = False,
                  draw_pred: bool = True,
                  pred_score_thr: float = 0.3,
                  img_out_dir: str = '',
                  no_save_vis: bool = False,
                  return_panel: bool = False) -> Optional[List[Dict]]:
        """Draw the pictures of each prediction (see
        ``DfMLocalVisualizer.render``) and save them to
        ``img_out_dir/vis/NAME_KIND.png``, and their panel
        (``DfMLocalVisualizer.render_panel``) to
        ``img_out_dir/vis/NAME_panel.jpg``.

        Returns:
            One dict of RGB pictures per input (with the ``panel`` when
            ``return_panel``) when ``return_vis``, else None.
        """
        if no_save_vis:
            img_out_dir = ''
        if not draw_pred or (not img_out_dir and not return_vis):
            return None
        drawn = []
        for item, pred in zip(inputs, preds):
            image = _load_image(item['img'], 'current')[..., ::-1]
            cam2img = np.asarray(pred.metainfo['ori_cam2img'][0])
            pictures = self.visualizer.render(
                image,
                pred,
                self.class_names,
                cam2img,
                self.model.depth_head.depth_range,
                pred_score_thr=pred_score_thr,
                gt_bboxes_3d=item.get('gt_bboxes_3d'),
                fusion_stride=self.model.depth_head.feat_stride,
                lidar_points_cam=item.get('lidar_points_cam'))
            panel = self.visualizer.render_panel(pictures,
                                                 self.panel_tile_width)
            if img_out_dir:
                for kind, picture in pictures.items():
                    mmcv.imwrite(
                        picture[..., ::-1],
                        osp.join(img_out_dir, 'vis',
                                 f'{item["sample_name"]}_{kind}.png'))
                mmcv.imwrite(
                    panel[..., ::-1],
                    osp.join(img_out_dir, 'vis',
                             f'{item["sample_name"]}_panel.jpg'),
                    params=[cv2.IMWRITE_JPEG_QUALITY, PANEL_JPEG_QUALITY])
            if return_panel:
                pictures['panel'] = panel
            drawn.append(pictures)
        return drawn if return_vis else None

    def postprocess(
            self,
            preds: list,
            visualization: Optional[List[Dict]] = None,
            return_datasample: bool = False,
            print_result: bool = False,
            no_save_pred: bool = False,
            pred_out_dir: str = '',
            evaluations: Optional[List[Optional[dict]]] = None) -> dict:
        """Convert the predictions to dicts and write ``preds/NAME.json``
        and ``kitti/NAME.txt`` under ``pred_out_dir``.

        ``evaluations`` (one per prediction, or None) are added to the
        dicts as ``evaluation`` (:func:`dfm.apis.outputs.evaluation_to_dict`;
        None without ground truth and LiDAR).

        Returns:
            dict: ``predictions`` and ``visualization``.
        """
        if no_save_pred:
            pred_out_dir = ''
        predictions = []
        if evaluations is None:
            evaluations = [None] * len(preds)
        for pred, evaluation in zip(preds, evaluations):
            name = pred.metainfo['sample_name']
            hw = tuple(pred.metainfo['ori_shape'][:2])
            cam2img = np.asarray(pred.metainfo['ori_cam2img'][0])
            result = prediction_to_dict(
                pred,
                self.class_names,
                cam2img,
                hw,
                fusion_stride=self.model.depth_head.feat_stride)
            result['name'] = name
            result['evaluation'] = evaluation
            if pred_out_dir:
                mmengine.dump(result,
                              osp.join(pred_out_dir, 'preds', f'{name}.json'))
                instances = pred.pred_instances_3d
                lines = kitti_result_lines(
                    CameraInstance3DBoxes(
                        instances.bboxes_3d.tensor.detach().cpu()),
                    instances.scores_3d.cpu().numpy(),
                    instances.labels_3d.cpu().numpy(), self.class_names,
                    cam2img, hw)
                kitti_file = Path(pred_out_dir) / 'kitti' / f'{name}.txt'
                kitti_file.parent.mkdir(parents=True, exist_ok=True)
                kitti_file.write_text(''.join(line + '\n' for line in lines))
            if print_result:
                print_log(str(result), logger='current')
            predictions.append(pred if return_datasample else result)
        return dict(predictions=predictions, visualization=visualization)
