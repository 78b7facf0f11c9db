"""``tools/test.py CFG CKPT --show-dir DIR --task mono_det``: mmdet3d's
Det3DVisualizationHook with the runtime's visualizer draws every test sample
of the quick config (DfM multi-frame samples, bottom-cropped) into a PNG of
the original image, with the boxes where the KITTI-format results of
``KittiMetric`` project through the info file's P2."""
import copy
import subprocess
import sys
from pathlib import Path

import mmcv
import numpy as np
import pytest
import torch
from mmdet3d.registry import MODELS
from mmdet3d.structures import CameraInstance3DBoxes
from mmengine import load
from mmengine.config import Config
from mmengine.registry import init_default_scope

from dfm.geometry import project_points
from dfm.visualization import DfMLocalVisualizer

REPO_ROOT = Path(__file__).resolve().parents[2]
QUICK_CONFIG = (
    REPO_ROOT / 'configs' / 'dfm' / 'dfm_tiny_1xb1-2iter_synthetic-quick.py')
CLASSES = ['Pedestrian', 'Cyclist', 'Car']
#: bottom rows kept of the 75-row images: the boxes must be moved back
CROP_HEIGHT = 48
MAX_BOXES = 4


@pytest.fixture(scope='module')
def show_dir_run(synthetic_tree, tmp_path_factory) -> dict:
    """``tools/test.py --show-dir`` on a randomly initialized tiny model
    (every box kept: random heads score ~0.01), with KittiMetric's results
    written to ``results/pred_instances_3d.pkl``."""
    init_default_scope('mmdet3d')
    cfg = Config.fromfile(str(QUICK_CONFIG))
    torch.manual_seed(0)
    model = MODELS.build(copy.deepcopy(cfg.model))
    model.init_weights()
    tmp = tmp_path_factory.mktemp('show_dir')
    checkpoint = tmp / 'tiny.pth'
    torch.save(dict(state_dict=model.state_dict(), meta=dict()), checkpoint)
    pipeline = cfg.test_dataloader.dataset.pipeline
    crop = [t['type'] for t in pipeline].index('MultiFrameBottomCrop')
    work_dir = tmp / 'work_dir'
    cmd = [
        sys.executable,
        str(REPO_ROOT / 'tools' / 'test.py'),
        str(QUICK_CONFIG),
        str(checkpoint), '--work-dir',
        str(work_dir), '--show-dir', 'show', '--task', 'mono_det',
        '--score-thr', '0', '--cfg-options',
        f'test_dataloader.dataset.data_root={synthetic_tree}/',
        f'test_evaluator.0.ann_file={synthetic_tree}/kitti_infos_val.pkl',
        f'test_dataloader.dataset.pipeline.{crop}.crop_height={CROP_HEIGHT}',
        'model.test_cfg.score_thr=0', f'model.test_cfg.max_num={MAX_BOXES}',
        f'test_evaluator.0.pklfile_prefix={tmp / "results"}'
    ]
    proc = subprocess.run(
        cmd,
        cwd=REPO_ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        timeout=600)
    assert proc.returncode == 0, proc.stdout[-6000:]
    return dict(
        work_dir=work_dir,
        results=load(str(tmp / 'results' / 'pred_instances_3d.pkl')),
        infos=load(str(synthetic_tree / 'kitti_infos_val.pkl')),
        root=synthetic_tree)


def test_runtime_selects_the_dfm_visualizer():
    cfg = Config.fromfile(str(QUICK_CONFIG))
    assert cfg.visualizer.type == 'DfMLocalVisualizer'
    assert cfg.default_hooks.visualization.type == 'Det3DVisualizationHook'


def test_show_dir_draws_boxes_on_original_images(show_dir_run):
    infos = show_dir_run['infos']['data_list']
    shows = list(show_dir_run['work_dir'].glob('*/show'))
    assert len(shows) == 1
    pngs = sorted(p.name for p in shows[0].glob('*.png'))
    assert pngs == sorted(
        Path(info['images']['CAM2']['img_path']).name for info in infos)
    # results carry the sample's position in the info file's data_list
    by_position = {
        int(r['sample_idx'][0]): r
        for r in show_dir_run['results'] if len(r['sample_idx'])
    }
    visualizer = DfMLocalVisualizer(name='test_show_dir_reference')
    for position, info in enumerate(infos):
        name = Path(info['images']['CAM2']['img_path']).name
        original = mmcv.imread(
            str(show_dir_run['root'] / 'training' / 'image_2' / name),
            channel_order='rgb')
        picture = mmcv.imread(str(shows[0] / name), channel_order='rgb')
        assert picture.shape == original.shape  # the original geometry
        # the reference: KittiMetric's boxes (camera frame of the original
        # image, those that overlap it) projected with the info's P2
        result = by_position.get(position)
        assert result is not None and len(result['name']) > 0
        boxes = CameraInstance3DBoxes(
            torch.tensor(
                np.concatenate([
                    result['location'], result['dimensions'],
                    result['rotation_y'][:, None]
                ], 1),
                dtype=torch.float32))
        labels = np.array([CLASSES.index(n) for n in result['name']])
        p2 = np.asarray(info['images']['CAM2']['cam2img'])
        references = []
        # shift 0: the reference; shift -(H - crop): the metainfo's
        # cam2img[0] (the cropped image's) used on the original image,
        # which the picture must not be
        for shift in (0, CROP_HEIGHT - original.shape[0]):
            cam2img = p2.copy()
            cam2img[1] += shift * cam2img[2]
            visualizer.set_image(original)
            visualizer.draw_camera_boxes_3d(boxes, cam2img, labels,
                                            result['score'], CLASSES)
            references.append(visualizer.get_image())
        visualizer.set_image(original)
        background = visualizer.get_image()
        reference, crop_frame = references
        boxes_pixels = np.any(reference != background, axis=2)
        assert boxes_pixels.sum() > 100, name
        mismatch = np.any(picture != reference, axis=2)
        assert mismatch.sum() < 0.01 * boxes_pixels.sum(), name
        assert np.any(crop_frame != reference, axis=2).sum() > \
            0.5 * boxes_pixels.sum(), name


def test_show_dir_writes_a_panel_per_sample(show_dir_run):
    """Beside each picture, ``NAME_panel.jpg``: the boxes with the
    ground truth (green, from the sample's ``eval_ann_info``, where the
    info's P2 projects it), the depth, the error against the LiDAR depth
    map and the fusion weight."""
    shows = list(show_dir_run['work_dir'].glob('*/show'))
    infos = show_dir_run['infos']['data_list']
    corners_checked = 0
    for info in infos:
        stem = Path(info['images']['CAM2']['img_path']).stem
        panel = mmcv.imread(
            str(shows[0] / f'{stem}_panel.jpg'), channel_order='rgb')
        assert panel is not None, stem
        tile_h = int(round(640 * 75 / 248))
        strip_h = int(round(640 / 30))
        assert panel.shape[0] == 2 * (tile_h + strip_h)
        tiles = [
            panel[strip_h:strip_h + tile_h, :640],
            panel[2 * strip_h + tile_h:, :640]
        ]
        # the error tile is coloured (the grey "no LiDAR" tile is not)
        spread = tiles[1].max(-1).astype(int) - tiles[1].min(-1)
        assert (spread > 40).sum() > 100, stem
        green = np.abs(tiles[0].astype(int) - (60, 220, 60)).sum(-1) < 90
        # the ground-truth corners (in front, inside the image) are green
        # where P2 projects them, scaled to the tile
        gt = [
            inst['bbox_3d'] for inst in info['instances']
            if inst['bbox_label_3d'] >= 0
        ]
        if not gt:
            continue
        corners = CameraInstance3DBoxes(torch.tensor(
            gt, dtype=torch.float32)).corners.reshape(-1, 3)
        uv, depth = project_points(
            corners.double(),
            torch.as_tensor(np.asarray(info['images']['CAM2']['cam2img'])))
        uv, depth = uv.numpy(), depth.numpy()
        inside = (depth > 0.5) & (uv >= 0).all(1) & (uv[:, 0] <= 247) & (
            uv[:, 1] <= 74)
        tile_uv = (uv[inside] + 0.5) * (640 / 248) - 0.5
        near = [
            green[max(int(v) - 3, 0):int(v) + 4,
                  max(int(u) - 3, 0):int(u) + 4].any() for u, v in tile_uv
        ]
        assert not near or np.mean(near) > 0.7, (stem, near)
        corners_checked += len(near)
    assert corners_checked >= 8
