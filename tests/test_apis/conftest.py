"""Fixtures of the inference API tests: the tiny config, a randomly
initialized checkpoint of it, and small textured frames with KITTI-like
intrinsics (P2 at 1/5 scale)."""
import copy
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from mmdet3d.registry import MODELS
from mmengine.config import Config
from mmengine.registry import init_default_scope

import dfm  # noqa: F401  (registers the DfM modules)

REPO = Path(__file__).resolve().parents[2]
TINY_CONFIG = REPO / 'configs' / '_base_' / 'models' / 'dfm_tiny_synthetic.py'
CLASSES = ['Pedestrian', 'Cyclist', 'Car']
FRAME_HW = (75, 248)
#: KITTI P2 (training/calib/000008) scaled by 0.2 (half-pixel aligned)
SMALL_P2 = np.array([[144.30754, 0.0, 121.81186, 8.971456],
                     [0.0, 144.30754, 34.4708, 0.04327582],
                     [0.0, 0.0, 1.0, 0.002745884], [0.0, 0.0, 0.0, 1.0]])


@pytest.fixture(autouse=True)
def mmdet3d_scope():
    """mmdet3d's registry scope, as configs set it."""
    init_default_scope('mmdet3d')


@pytest.fixture(scope='session')
def tiny_cfg() -> Config:
    """The tiny config; its random head scores (~0.01) all pass the score
    threshold, so predictions have boxes."""
    cfg = Config.fromfile(str(TINY_CONFIG))
    cfg.model.test_cfg.score_thr = 0.0
    return cfg


@pytest.fixture(scope='session')
def tiny_checkpoint(tiny_cfg, tmp_path_factory) -> Path:
    """A randomly initialized tiny model saved as an mmengine checkpoint
    with its class names."""
    init_default_scope('mmdet3d')
    torch.manual_seed(0)
    model = MODELS.build(copy.deepcopy(tiny_cfg.model))
    model.init_weights()
    path = tmp_path_factory.mktemp('checkpoint') / 'tiny.pth'
    torch.save(
        dict(
            state_dict=model.state_dict(),
            meta=dict(dataset_meta=dict(classes=CLASSES))), path)
    return path


def textured_frame(seed: int, shift: int = 0) -> np.ndarray:
    """A ``FRAME_HW`` BGR texture (smooth random blobs), shifted left by
    ``shift`` pixels to mimic motion."""
    rng = np.random.default_rng(seed)
    height, width = FRAME_HW
    noise = rng.random((height, width + shift, 3)).astype(np.float32)
    smooth = cv2.GaussianBlur(noise, (0, 0), 2.0)
    smooth = (smooth - smooth.min()) / (smooth.max() - smooth.min())
    return np.round(smooth[:, shift:shift + width] * 255).astype(np.uint8)


@pytest.fixture(scope='session')
def frame_files(tmp_path_factory) -> dict:
    """``cur`` and ``prev`` PNG files of a small textured pair, and
    ``other_size`` (a preceding frame of another size)."""
    root = tmp_path_factory.mktemp('frames')
    files = {}
    for name, image in (('cur', textured_frame(0, 3)), ('prev',
                                                        textured_frame(0)),
                        ('other_size', textured_frame(1)[:, :200])):
        files[name] = root / f'{name}.png'
        cv2.imwrite(str(files[name]), image)
    return files


@pytest.fixture(scope='session')
def small_p2() -> np.ndarray:
    return SMALL_P2.copy()


@pytest.fixture(scope='session')
def make_frame():
    """``make_frame(seed, shift=0)``: see :func:`textured_frame`."""
    return textured_frame


@pytest.fixture
def forward_motion() -> np.ndarray:
    """``cur2prev`` of a camera 1 m ahead of the preceding one."""
    pose = np.eye(4)
    pose[2, 3] = 1.0
    return pose
