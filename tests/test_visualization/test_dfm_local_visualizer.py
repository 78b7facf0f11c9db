"""DfMLocalVisualizer: boxes drawn where they project, the bird's-eye view
where the boxes are, the pictures of a prediction in the original image
geometry (bottom crop undone)."""
import numpy as np
import pytest
import torch
from mmdet3d.registry import VISUALIZERS
from mmdet3d.structures import (CameraInstance3DBoxes, Det3DDataSample,
                                points_cam2img)
from mmengine.structures import InstanceData

from dfm.geometry import crop_matrix
from dfm.visualization import (GT_RGB, NO_DATA_RGB, NO_WEIGHT_RGB,
                               DfMLocalVisualizer, class_palette, depth_to_rgb)

P2 = np.array([[721.5377, 0.0, 609.5593, 44.85728],
               [0.0, 721.5377, 172.854, 0.2163791],
               [0.0, 0.0, 1.0, 0.002745884], [0.0, 0.0, 0.0, 1.0]])
CLASSES = ('Pedestrian', 'Cyclist', 'Car')


@pytest.fixture(scope='module')
def visualizer() -> DfMLocalVisualizer:
    return DfMLocalVisualizer(name='test_dfm_local_visualizer')


def _colour_near(image: np.ndarray,
                 uv: np.ndarray,
                 colour,
                 radius: int = 2) -> bool:
    u, v = int(round(uv[0])), int(round(uv[1]))
    patch = image[max(v - radius, 0):v + radius + 1,
                  max(u - radius, 0):u + radius + 1].reshape(-1, 3)
    return bool((np.abs(patch.astype(int) - colour).sum(1) < 90).any())


def test_registered():
    assert VISUALIZERS.get('DfMLocalVisualizer') is DfMLocalVisualizer
    with pytest.raises(ValueError, match='bev_range'):
        DfMLocalVisualizer(name='bad_range', bev_range=(1, 0, 0, 10))


def test_boxes_are_drawn_at_their_projection(visualizer):
    box = CameraInstance3DBoxes(
        torch.tensor([[1.0, 1.6, 15.0, 4.0, 1.5, 1.8, 0.4]]))
    visualizer.set_image(np.zeros((375, 1242, 3), np.uint8))
    visualizer.draw_camera_boxes_3d(box, P2, np.array([2]), np.array([0.9]),
                                    CLASSES)
    image = visualizer.get_image()
    assert image.shape == (375, 1242, 3)
    car = class_palette(3)[2]
    corners = points_cam2img(box.corners[0].double(),
                             torch.from_numpy(P2)).numpy()
    for corner in corners:
        assert _colour_near(image, corner, car), corner
    # nothing is drawn away from the box
    u_min, v_min = corners.min(0) - 40
    u_max, v_max = corners.max(0) + 5
    outside = np.ones(image.shape[:2], bool)
    outside[max(int(v_min), 0):int(v_max), max(int(u_min), 0):int(u_max)] = \
        False
    assert not image[outside].any()


def test_bev_shows_predictions_and_ground_truth(visualizer):
    pred = CameraInstance3DBoxes(
        torch.tensor([[-5.0, 1.6, 20.0, 4.0, 1.5, 1.8, 0.0]]))
    gt = CameraInstance3DBoxes(
        torch.tensor([[8.0, 1.6, 40.0, 4.0, 1.5, 1.8, np.pi / 2]]))
    bev = visualizer.draw_bev(pred, np.array([2]), P2, 1242, gt, CLASSES)
    assert bev.shape[:2] == visualizer.bev_canvas_shape() == (596, 608)
    car = class_palette(3)[2]
    # footprint corners: pred 4 m long along x, GT along z
    for x, z in ((-7.0, 19.1), (-3.0, 20.9)):
        assert _colour_near(bev, visualizer.bev_pixels([x, z]), car)
    for x, z in ((7.1, 38.0), (8.9, 42.0)):
        assert _colour_near(bev, visualizer.bev_pixels([x, z]), GT_RGB)
    assert not _colour_near(bev, visualizer.bev_pixels([-20.0, 10.0]), car)


def _prediction(ori_hw, crop_rows: int, pad_hw) -> Det3DDataSample:
    sample = Det3DDataSample()
    aug = crop_matrix(0, ori_hw[0] - crop_rows)
    sample.set_metainfo(dict(img_aug_mat=[aug, aug], flip=False))
    sample.pred_instances_3d = InstanceData(
        bboxes_3d=CameraInstance3DBoxes(
            torch.tensor([[0.0, 1.6, 12.0, 4.0, 1.5, 1.8, 0.0],
                          [3.0, 1.6, 30.0, 0.8, 1.7, 0.6, 0.0]])),
        scores_3d=torch.tensor([0.9, 0.1]),
        labels_3d=torch.tensor([2, 0]))
    depth = torch.full(pad_hw, 59.6)
    depth[:crop_rows] = 5.0
    sample.pred_depth_map = depth
    weight = torch.zeros(pad_hw[0] // 4, pad_hw[1] // 4)
    weight[:crop_rows // 4] = 1.0
    sample.pred_fusion_weight = weight
    return sample


def test_render_in_the_original_image_geometry(visualizer):
    ori_hw, crop_rows, pad_hw = (100, 160), 64, (64, 160)
    image = np.full((*ori_hw, 3), 40, np.uint8)
    sample = _prediction(ori_hw, crop_rows, pad_hw)
    pictures = visualizer.render(
        image, sample, CLASSES, P2, (2.0, 59.6), pred_score_thr=0.5)
    assert set(pictures) == {'boxes', 'bev', 'depth', 'fusion'}
    assert pictures['boxes'].shape == (*ori_hw, 3)
    assert pictures['depth'].shape == (*ori_hw, 3)
    assert pictures['fusion'].shape == (2 * ori_hw[0], ori_hw[1], 3)
    top = ori_hw[0] - crop_rows
    depth = pictures['depth']
    # above the crop: no prediction; below: the colour of 5 m (left of the
    # colour scale drawn in the bottom-right corner)
    assert (depth[:top, :90] == NO_DATA_RGB).all()
    five_metres = depth_to_rgb(
        np.array([[5.0]]), np.array([[True]]), (2.0, 59.6))[0, 0]
    assert (depth[top + 1:, :90] == five_metres).all()
    weight = pictures['fusion'][:ori_hw[0]]
    assert (weight[:top] == NO_WEIGHT_RGB).all()
    assert (weight[top + 2:ori_hw[0] - 4, :150] == 255).all()
    np.testing.assert_array_equal(pictures['fusion'][ori_hw[0]:], image)
    flipped = _prediction(ori_hw, crop_rows, pad_hw)
    flipped.set_metainfo(dict(flip=True))
    with pytest.raises(ValueError, match='flipped'):
        visualizer.render(image, flipped, CLASSES, P2, (2.0, 59.6))
