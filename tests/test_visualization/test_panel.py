"""The pictures a user judges a frame by: ground-truth boxes where the
projection puts them (image and bird's-eye view), the inverse-depth colour
bar (near = bright, on top, labels at their depths), the depth-error
picture against LiDAR, the box matching, the per-frame panel and its
video."""
import cv2
import mmcv
import numpy as np
import pytest
import torch
from mmdet3d.structures import CameraInstance3DBoxes, Det3DDataSample
from mmengine.structures import InstanceData

from dfm.geometry import crop_matrix, project_points
from dfm.visualization import (GT_RGB, LIDAR_RGB, DfMLocalVisualizer,
                               PanelVideoWriter, add_depth_colorbar,
                               class_palette, colorbar_depths, compose_panel,
                               depth_abs_error, depth_to_rgb, error_to_rgb,
                               match_boxes)

# KITTI P2 at 1/4 scale, for 94x311 pictures
P2 = np.array([[180.384, 0.0, 152.265, 11.214], [0.0, 180.384, 43.089, 0.054],
               [0.0, 0.0, 1.0, 0.002745884], [0.0, 0.0, 0.0, 1.0]])
ORI_HW = (94, 311)
CLASSES = ('Pedestrian', 'Cyclist', 'Car')
DEPTH_RANGE = (2.0, 59.6)
#: a ground-truth car 12 m ahead, left of centre (camera frame, bottom
#: centre, l h w, yaw)
GT_BOX = [-1.5, 1.6, 12.0, 3.9, 1.5, 1.6, 0.3]


@pytest.fixture(scope='module')
def visualizer() -> DfMLocalVisualizer:
    return DfMLocalVisualizer(name='test_panel')


def _near(picture: np.ndarray, uv, colour, radius: int = 2) -> bool:
    u, v = int(round(uv[0])), int(round(uv[1]))
    patch = picture[max(v - radius, 0):v + radius + 1,
                    max(u - radius, 0):u + radius + 1].reshape(-1, 3)
    return bool((np.abs(patch.astype(int) - colour).sum(1) < 60).any())


def _is(picture: np.ndarray, colour, tol: int = 60) -> np.ndarray:
    return np.abs(picture.astype(int) - colour).sum(-1) < tol


def _prediction(crop_rows: int = 64) -> Det3DDataSample:
    """A prediction of the bottom-cropped input: one pedestrian far right
    (not overlapping the ground truth), depth 10 m, stereo weight 1."""
    sample = Det3DDataSample()
    aug = crop_matrix(0, ORI_HW[0] - crop_rows)
    sample.set_metainfo(dict(img_aug_mat=[aug, aug], flip=False))
    sample.pred_instances_3d = InstanceData(
        bboxes_3d=CameraInstance3DBoxes(
            torch.tensor([[5.0, 1.6, 25.0, 0.8, 1.7, 0.6, 0.0]])),
        scores_3d=torch.tensor([0.9]),
        labels_3d=torch.tensor([0]))
    sample.pred_depth_map = torch.full((crop_rows, ORI_HW[1]), 10.0)
    sample.pred_fusion_weight = torch.ones(crop_rows // 4, ORI_HW[1] // 4)
    return sample


def test_ground_truth_boxes_land_at_their_projection(visualizer):
    image = np.full((*ORI_HW, 3), 40, np.uint8)
    gt = CameraInstance3DBoxes(torch.tensor([GT_BOX]))
    pictures = visualizer.render(
        image,
        _prediction(),
        CLASSES,
        P2,
        DEPTH_RANGE,
        pred_score_thr=0.5,
        gt_bboxes_3d=gt)
    boxes = pictures['boxes']
    uv, depth = project_points(gt.corners[0].double(), torch.from_numpy(P2))
    assert (depth > 0).all()
    for corner in uv.numpy():
        assert _near(boxes, corner, GT_RGB), corner
    # no ground-truth colour away from the box (the legend is top left)
    u_min, v_min = uv.numpy().min(0) - 3
    u_max, v_max = uv.numpy().max(0) + 3
    away = np.ones(ORI_HW, bool)
    away[max(int(v_min), 0):int(v_max) + 1,
         max(int(u_min), 0):int(u_max) + 1] = False
    away[:30, :100] = False
    assert not _is(boxes, GT_RGB)[away].any()
    # the prediction is drawn in its class colour, where it projects
    pred_uv, _ = project_points(
        _prediction().pred_instances_3d.bboxes_3d.corners[0].double(),
        torch.from_numpy(P2))
    assert _near(boxes, pred_uv.numpy().mean(0), class_palette(3)[0], 12)
    # bird's-eye view: the footprint corners in the ground-truth colour
    bev = pictures['bev']
    footprint = gt.corners[0].numpy()[[0, 1, 5, 4]][:, [0, 2]]
    for xz in footprint:
        assert _near(bev, visualizer.bev_pixels(xz), GT_RGB), xz
    # inside the rear half (the heading tick runs from the centre to the
    # front): not drawn
    inside = 0.5 * (footprint.mean(0) + footprint[:2].mean(0))
    assert not _near(bev, visualizer.bev_pixels(inside), GT_RGB, 1)


def test_lidar_points_in_the_bev_and_the_error_picture(visualizer):
    image = np.full((*ORI_HW, 3), 200, np.uint8)
    # LiDAR points on pixel centres of the predicted (bottom) rows: depth
    # 11 m (error 1 m) on the left, 40 m (error 30 m, clipped) on the right
    pixels = np.array([[40.0, 60.0], [60.0, 80.0], [250.0, 70.0]])
    depths = np.array([11.0, 11.0, 40.0])
    hom = np.concatenate([pixels * depths[:, None], depths[:, None]], 1)
    points = (hom - P2[:3, 3]) @ np.linalg.inv(P2[:3, :3]).T
    pictures = visualizer.render(
        image,
        _prediction(),
        CLASSES,
        P2,
        DEPTH_RANGE,
        lidar_points_cam=points,
        max_depth_error=5.0)
    error = pictures['error']
    assert error.shape == (*ORI_HW, 3)
    colours = error_to_rgb(np.array([[1.0, 5.0]]), np.ones((1, 2), bool),
                           5.0)[0]
    for (u, v), colour in zip(pixels.astype(int), colours[[0, 0, 1]]):
        np.testing.assert_array_equal(error[v, u], colour)
    # elsewhere: the dimmed grey image (0.35 * 200)
    np.testing.assert_array_equal(error[50, 150], [70, 70, 70])
    # the bird's-eye view shows the points (one pixel each; the canvas
    # may move a pixel by one)
    bev = pictures['bev']
    for point in points:
        col, row = np.floor(visualizer.bev_pixels(point[[0, 2]]) +
                            0.5).astype(int)
        assert _near(bev, (col, row), LIDAR_RGB, 1), point
    # the frame's median |error| on the LiDAR pixels
    stats = visualizer.evaluate(_prediction(), P2, ORI_HW, None, points)
    assert stats['depth_error']['num_pixels'] == 3
    assert stats['depth_error']['median_m'] == pytest.approx(1.0, abs=1e-4)


def test_depth_colour_bar_is_monotonic_near_on_top():
    picture = np.zeros((375, 600, 3), np.uint8)
    picture, (x0, y0), depths = add_depth_colorbar(picture, DEPTH_RANGE)
    assert np.all(np.diff(depths) > 0)  # far is down
    assert depths[0] == DEPTH_RANGE[0] and depths[-1] == DEPTH_RANGE[1]
    column = picture[y0:y0 + len(depths), x0 + 2].astype(float)
    # every row has the depth picture's colour of its depth
    expected = depth_to_rgb(depths[:, None], np.ones((len(depths), 1), bool),
                            DEPTH_RANGE)[:, 0]
    np.testing.assert_array_equal(column, expected)
    # near (top) bright, far dark: luminance never rises going down
    luminance = column @ [0.299, 0.587, 0.114]
    assert np.all(np.diff(luminance) <= 1.0)
    assert luminance[0] - luminance[-1] > 150
    # tick marks (white, left of the bar) at the rows of their depths
    for metres in (DEPTH_RANGE[0], 5.0, 10.0, DEPTH_RANGE[1]):
        row = int(np.argmin(np.abs(depths - metres)))
        assert (picture[y0 + row, x0 - 2] == 255).all(), metres
    with pytest.raises(ValueError, match='depth_range'):
        colorbar_depths((10.0, 2.0), 10)


def test_depth_abs_error_and_clipping():
    pred = np.full((4, 5), 10.0, np.float32)
    lidar = np.zeros((4, 5), np.float32)
    lidar[0, 0], lidar[1, 2], lidar[3, 4] = 12.0, 9.5, 30.0
    valid = np.ones((4, 5), bool)
    valid[3, 4] = False  # no prediction there
    result = depth_abs_error(pred, valid, lidar)
    assert result['num_pixels'] == 2
    assert result['median_m'] == pytest.approx(1.25)
    assert result['valid'].sum() == 2 and result['error'][0, 0] == 2.0
    rgb = error_to_rgb(
        np.array([[6.0, 50.0, 0.0]]), np.ones((1, 3), bool), 5.0)
    np.testing.assert_array_equal(rgb[0, 0], rgb[0, 1])  # clipped at 5 m
    assert not np.array_equal(rgb[0, 0], rgb[0, 2])
    with pytest.raises(ValueError, match='pred_depth'):
        depth_abs_error(pred, valid, lidar[:3])


def test_match_boxes_greedy_by_score():
    gt = CameraInstance3DBoxes(
        torch.tensor([[0.0, 1.6, 10.0, 4.0, 1.5, 1.8, 0.0],
                      [6.0, 1.6, 30.0, 4.0, 1.5, 1.8, 0.0]]))
    pred = CameraInstance3DBoxes(
        torch.tensor([
            [0.5, 1.6, 10.0, 4.0, 1.5, 1.8, 0.0],  # 0.5 m along its length
            [0.2, 1.6, 10.0, 4.0, 1.5, 1.8, 0.0],  # closer, lower score
            [6.0, 1.6, 33.5, 4.0, 1.5, 1.8, 0.0],  # no overlap, 3.5 m
            [-15.0, 1.6, 20.0, 4.0, 1.5, 1.8, 0.0],  # nothing near
        ]))
    result = match_boxes(pred, np.array([0.9, 0.5, 0.8, 0.7]), gt)
    assert result['gt_index'].tolist() == [0, -1, 1, -1]
    assert result['iou_3d'][0] == pytest.approx(3.5 / 4.5, abs=1e-3)
    assert result['centre_error_m'][0] == pytest.approx(0.5, abs=1e-5)
    assert result['iou_3d'][2] == 0 and \
        result['centre_error_m'][2] == pytest.approx(3.5, abs=1e-5)
    assert np.isnan(result['centre_error_m'][[1, 3]]).all()
    assert result['gt_matched'].tolist() == [True, True]


def test_panel_layout_and_missing_pictures():
    boxes = np.full((94, 311, 3), 10, np.uint8)
    bev = np.full((596, 608, 3), 255, np.uint8)
    depth = np.full((94, 311, 3), 100, np.uint8)
    panel = compose_panel(boxes, bev, depth, tile_width=320)
    tile_h, strip_h = int(round(320 * 94 / 311)), 14
    assert panel.shape[0] % 2 == 0 and panel.shape[1] % 2 == 0
    assert panel.shape[0] == 2 * (tile_h + strip_h)
    # boxes top left, depth top right (under their title strips)
    assert (panel[strip_h + 5, 5] == 10).all()
    assert (panel[strip_h + 5, 320 + 5] == 100).all()
    # the error and weight tiles say that they are missing (grey)
    assert (panel[-5, 5] == 72).all() and (panel[-5, 320 + 5] == 72).all()
    # the bird's-eye view fills the right column
    assert (panel[strip_h + 5, 2 * 320 + 5] == 255).all()
    with pytest.raises(ValueError, match='boxes'):
        compose_panel(boxes[..., 0], bev, depth)


def test_video_has_one_frame_per_panel(tmp_path):
    path = tmp_path / 'video' / 'seq.mp4'
    frames = [np.full((64, 96, 3), 40 * i, np.uint8) for i in range(5)]
    with PanelVideoWriter(path, fps=5) as video:
        for frame in frames:
            video.write(frame)
        with pytest.raises(ValueError, match='one size'):
            video.write(np.zeros((32, 96, 3), np.uint8))
    assert video.num_frames == 5
    capture = cv2.VideoCapture(str(path))
    read = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        read.append(frame)
    capture.release()
    assert len(read) == 5 and read[0].shape == (64, 96, 3)
    # the frames in order (lossy codec: the mean grey level)
    means = [frame.mean() for frame in read]
    assert np.all(np.diff(means) > 20)


def test_add_datasample_writes_the_panel(visualizer, tmp_path):
    """A test-pipeline sample (``eval_ann_info`` boxes, ``gt_depth_map``):
    the hook's picture as before and the panel beside it."""
    sample = _prediction()
    aug = sample.metainfo['img_aug_mat'][0]
    cam2img = np.diag([1.0, 1.0, 1.0, 1.0])
    cam2img[:3, :3] = aug
    cam2img = cam2img @ P2
    sample.set_metainfo(
        dict(
            cam2img=[cam2img, cam2img],
            ori_shape=ORI_HW,
            img_shape=(64, ORI_HW[1])))
    sample.eval_ann_info = dict(
        gt_bboxes_3d=CameraInstance3DBoxes(torch.tensor([GT_BOX])))
    depth_map = torch.zeros(64, ORI_HW[1])
    depth_map[40, 100:110] = 12.0
    sample.gt_depth_map = depth_map
    image = np.full((*ORI_HW, 3), 40, np.uint8)
    out_file = tmp_path / '000000.png'
    visualizer.add_datasample(
        'test sample',
        dict(img=image),
        data_sample=sample,
        draw_gt=False,
        out_file=str(out_file),
        vis_task='mono_det',
        pred_score_thr=0.5)
    assert mmcv.imread(str(out_file)).shape == (*ORI_HW, 3)
    panel = mmcv.imread(
        str(tmp_path / '000000_panel.jpg'), channel_order='rgb')
    tile_w = visualizer.panel_tile_width
    tile_h = int(round(tile_w * ORI_HW[0] / ORI_HW[1]))
    strip_h = int(round(tile_w / 30))
    assert panel.shape[0] == 2 * (tile_h + strip_h)
    boxes_tile = panel[strip_h:strip_h + tile_h, :tile_w]
    assert _is(boxes_tile, GT_RGB, 90).sum() > 50  # the ground truth
    # the error tile is coloured (the grey "no LiDAR" tile is not)
    error_tile = panel[2 * strip_h + tile_h:, :tile_w]
    spread = error_tile.max(-1).astype(int) - error_tile.min(-1)
    assert (spread > 40).sum() > 100
