"""DfMLocalVisualizer.add_datasample (the entry point of mmdet3d's
Det3DVisualizationHook) on DfM multi-frame data samples: boxes of the
augmented (flipped, cropped) sample drawn where they project on the original
image, mmdet3d's own path for ordinary samples, clear errors otherwise."""
import mmcv
import numpy as np
import pytest
import torch
from mmdet3d.structures import (CameraInstance3DBoxes, Det3DDataSample,
                                points_cam2img)
from mmengine.structures import InstanceData

from dfm.geometry import MIRROR_X, crop_matrix, flip_matrix, lift_pixel_matrix
from dfm.visualization import (DfMLocalVisualizer, class_palette,
                               original_image_projection)

P2 = np.array([[721.5377, 0.0, 609.5593, 44.85728],
               [0.0, 721.5377, 172.854, 0.2163791],
               [0.0, 0.0, 1.0, 0.002745884], [0.0, 0.0, 0.0, 1.0]])
CLASSES = ('Pedestrian', 'Cyclist', 'Car')
ORI_HW = (375, 1242)
CROP_ROWS = 320
# camera boxes (x, y bottom, z, l, h, w, ry): a car left of centre, a
# pedestrian right of it
BOXES = np.array([[-3.0, 1.65, 14.0, 4.0, 1.5, 1.7, 0.3],
                  [4.0, 1.65, 20.0, 0.8, 1.75, 0.6, -1.2]])


@pytest.fixture(scope='module')
def visualizer() -> DfMLocalVisualizer:
    vis = DfMLocalVisualizer(name='test_dfm_add_datasample')
    vis.dataset_meta = dict(classes=list(CLASSES))
    return vis


@pytest.fixture(scope='module')
def image() -> np.ndarray:
    """A uniform image (mmengine's canvas resamples an image by up to one
    pixel, so only a uniform one comes back unchanged where nothing is
    drawn)."""
    return np.full((*ORI_HW, 3), 40, dtype=np.uint8)


def dfm_sample(flip: bool, scores=(0.9, 0.2)) -> Det3DDataSample:
    """A two-frame DfM prediction as the test pipeline packs it: the
    bottom 320 rows kept, optionally flipped first; the boxes (and every
    cam2img) in the augmented, mirrored when flipped, camera frame."""
    aug = crop_matrix(0, ORI_HW[0] - CROP_ROWS)
    cam2img = lift_pixel_matrix(aug) @ P2
    boxes = CameraInstance3DBoxes(torch.tensor(BOXES, dtype=torch.float32))
    if flip:
        aug = aug @ flip_matrix(ORI_HW[1])
        cam2img = lift_pixel_matrix(aug) @ P2 @ MIRROR_X
        boxes.flip('horizontal')
    sample = Det3DDataSample()
    sample.set_metainfo(
        dict(
            cam2img=[cam2img, cam2img],
            img_aug_mat=[aug, aug],
            flip=flip,
            ori_shape=ORI_HW,
            img_shape=(CROP_ROWS, ORI_HW[1]),
            img_path='000000.png'))
    sample.pred_instances_3d = InstanceData(
        bboxes_3d=boxes,
        scores_3d=torch.tensor(scores),
        labels_3d=torch.tensor([2, 0]))
    return sample


def drawn(visualizer, image, sample, tmp_path, name, **kwargs) -> np.ndarray:
    out_file = tmp_path / f'{name}.png'
    visualizer.add_datasample(
        'test sample',
        dict(img=image),
        data_sample=sample,
        draw_gt=False,
        out_file=str(out_file),
        vis_task='mono_det',
        **kwargs)
    return mmcv.imread(str(out_file), channel_order='rgb')


def colour_near(picture: np.ndarray, uv, colour, radius: int = 2) -> bool:
    u, v = int(round(uv[0])), int(round(uv[1]))
    patch = picture[max(v - radius, 0):v + radius + 1,
                    max(u - radius, 0):u + radius + 1].reshape(-1, 3)
    return bool((np.abs(patch.astype(int) - colour).sum(1) < 90).any())


def test_original_image_projection_undoes_the_augmentation():
    for flip in (False, True):
        meta = dfm_sample(flip).metainfo
        boxes = dfm_sample(flip).pred_instances_3d.bboxes_3d
        uv = points_cam2img(boxes.corners.double(),
                            torch.from_numpy(original_image_projection(meta)))
        expected = points_cam2img(
            CameraInstance3DBoxes(torch.tensor(BOXES)).corners.double(),
            torch.from_numpy(P2))
        # the mirrored corners are the same points in another order
        np.testing.assert_allclose(
            np.sort(uv.numpy().reshape(-1, 2), axis=0),
            np.sort(expected.numpy().reshape(-1, 2), axis=0),
            atol=1e-3)
    with pytest.raises(ValueError, match='img_aug_mat'):
        original_image_projection(dict(cam2img=[P2, P2], img_aug_mat=None))


def test_boxes_drawn_on_the_original_image(visualizer, image, tmp_path):
    picture = drawn(
        visualizer,
        image,
        dfm_sample(flip=False),
        tmp_path,
        'plain',
        pred_score_thr=0.5)
    assert picture.shape == (*ORI_HW, 3)
    car = class_palette(3)[2]
    corners = points_cam2img(
        CameraInstance3DBoxes(torch.tensor(BOXES)).corners.double(),
        torch.from_numpy(P2)).numpy()
    for corner in corners[0]:
        assert colour_near(picture, corner, car), corner
    # the pedestrian's score is under the threshold: not drawn
    pedestrian = corners[1]
    lo, hi = pedestrian.min(0).astype(int), pedestrian.max(0).astype(int)
    np.testing.assert_array_equal(picture[lo[1]:hi[1], lo[0]:hi[0]],
                                  image[lo[1]:hi[1], lo[0]:hi[0]])
    # a flipped sample's boxes land on the same original pixels
    flipped = drawn(
        visualizer,
        image,
        dfm_sample(flip=True),
        tmp_path,
        'flipped',
        pred_score_thr=0.5)
    changed, changed_flipped = (
        np.any(p != image, axis=2) for p in (picture, flipped))
    assert changed.sum() > 500
    assert (changed != changed_flipped).mean() < 1e-3
    # nothing above the threshold: the image as it is
    unchanged = drawn(
        visualizer,
        image,
        dfm_sample(flip=False, scores=(0.1, 0.1)),
        tmp_path,
        'none',
        pred_score_thr=0.5)
    np.testing.assert_array_equal(unchanged, image)


def test_frames_list_and_bad_inputs(visualizer, image, tmp_path):
    sample = dfm_sample(flip=False)
    # a list of frames (current first) draws on the current one
    frames = drawn(
        visualizer, [image, np.zeros_like(image)],
        sample,
        tmp_path,
        'frames',
        pred_score_thr=0.5)
    np.testing.assert_array_equal(
        frames,
        drawn(
            visualizer, image, sample, tmp_path, 'single', pred_score_thr=0.5))
    with pytest.raises(ValueError, match=r"data_input\['img'\].*ori_shape"):
        drawn(visualizer, image[:CROP_ROWS], sample, tmp_path, 'cropped')
    with pytest.raises(ValueError, match='vis_task'):
        visualizer.add_datasample(
            'test sample',
            dict(img=image),
            data_sample=sample,
            vis_task='multi-modality_det')


def test_single_frame_samples_use_mmdet3d(visualizer, image, tmp_path):
    """A sample with one 4x4 cam2img is drawn by Det3DLocalVisualizer:
    its box edges at the corners projected by hand with that cam2img, and
    nothing outside them.

    Catches (verified) the sample's projection altered on the way to
    mmdet3d (a mirrored camera, ``cam2img @ diag(-1, 1, 1, 1)``), which the
    previous check (some pixel changed) let through."""
    sample = Det3DDataSample()
    sample.set_metainfo(dict(cam2img=P2, img_path='000000.png'))
    sample.pred_instances_3d = InstanceData(
        bboxes_3d=CameraInstance3DBoxes(torch.tensor(BOXES[:1])),
        scores_3d=torch.tensor([0.9]),
        labels_3d=torch.tensor([2]))
    picture = drawn(
        visualizer, image, sample, tmp_path, 'mmdet3d', pred_score_thr=0.5)
    assert picture.shape == (*ORI_HW, 3)
    # hand-computed: the car's corners projected with P2; mmdet3d draws its
    # edges there and nothing else
    corners = points_cam2img(
        CameraInstance3DBoxes(torch.tensor(BOXES[:1])).corners.double(),
        torch.from_numpy(P2)).numpy()[0]
    changed = np.any(picture != image, axis=2)
    for u, v in corners:
        u, v = int(round(u)), int(round(v))
        assert changed[v - 2:v + 3, u - 2:u + 3].any(), (u, v)
    rows, cols = np.nonzero(changed)
    margin = 4  # line width and antialiasing
    lo, hi = corners.min(0) - margin, corners.max(0) + margin
    assert lo[0] <= cols.min() and cols.max() <= hi[0], (cols.min(), lo, hi)
    assert lo[1] <= rows.min() and rows.max() <= hi[1], (rows.min(), lo, hi)


def test_ground_truth_panel_on_the_left(visualizer, image, tmp_path):
    sample = dfm_sample(flip=True)
    pred = sample.pred_instances_3d
    sample.gt_instances_3d = InstanceData(
        bboxes_3d=pred.bboxes_3d[:1], labels_3d=pred.labels_3d[:1])
    picture = drawn(
        visualizer, image, sample, tmp_path, 'gt', pred_score_thr=0.5)
    visualizer.add_datasample(
        'test sample',
        dict(img=image),
        data_sample=sample,
        draw_gt=True,
        out_file=str(tmp_path / 'with_gt.png'),
        pred_score_thr=0.5)
    with_gt = mmcv.imread(str(tmp_path / 'with_gt.png'), channel_order='rgb')
    assert with_gt.shape == (ORI_HW[0], 2 * ORI_HW[1], 3)
    np.testing.assert_array_equal(with_gt[:, ORI_HW[1]:], picture)
    # the ground-truth car (no score tag) is drawn where the predicted one is
    car = class_palette(3)[2]
    corners = points_cam2img(
        CameraInstance3DBoxes(torch.tensor(BOXES[:1])).corners.double(),
        torch.from_numpy(P2)).numpy()[0]
    for corner in corners:
        assert colour_near(with_gt[:, :ORI_HW[1]], corner, car), corner
