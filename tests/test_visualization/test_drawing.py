"""Geometry and colour helpers of the DfM pictures: segment clipping, box
edge projection with near-plane clipping, resampling of predicted maps onto
the original image, colour maps."""
import numpy as np
import pytest
import torch
from mmdet3d.structures import CameraInstance3DBoxes, points_cam2img

from dfm.geometry import crop_matrix, resize_matrix
from dfm.visualization import (BOX_EDGES, NO_DATA_RGB, NO_WEIGHT_RGB,
                               add_depth_legend, clip_segments, depth_to_rgb,
                               map_to_original_image, project_box_edges,
                               weight_to_rgb)

# KITTI P2 of training sample 000008
P2 = np.array([[721.5377, 0.0, 609.5593, 44.85728],
               [0.0, 721.5377, 172.854, 0.2163791],
               [0.0, 0.0, 1.0, 0.002745884], [0.0, 0.0, 0.0, 1.0]])
IMG_HW = (375, 1242)


def test_clip_segments_analytic():
    segments = np.array([
        [[1.0, 1.0], [2.0, 3.0]],  # inside
        [[-2.0, 1.0], [2.0, 1.0]],  # crosses x_min
        [[5.0, 5.0], [20.0, 20.0]],  # crosses the corner (10, 10)
        [[11.0, 0.0], [11.0, 5.0]],  # parallel, outside
        [[-5.0, -5.0], [-1.0, -1.0]],  # outside
    ])
    clipped, keep = clip_segments(segments, (0.0, 10.0), (0.0, 10.0))
    assert keep.tolist() == [True, True, True, False, False]
    np.testing.assert_allclose(clipped[0], segments[0])
    np.testing.assert_allclose(clipped[1], [[0.0, 1.0], [2.0, 1.0]])
    np.testing.assert_allclose(clipped[2], [[5.0, 5.0], [10.0, 10.0]])
    with pytest.raises(ValueError, match='segments'):
        clip_segments(np.zeros((3, 2)), (0, 1), (0, 1))


def test_box_edges_in_front_are_the_projected_corners():
    box = CameraInstance3DBoxes(
        torch.tensor([[1.0, 1.6, 15.0, 4.0, 1.5, 1.8, 0.4]]))
    corners = box.corners.numpy()
    segments, owner = project_box_edges(corners, P2, IMG_HW)
    assert len(segments) == len(BOX_EDGES) and (owner == 0).all()
    expected = points_cam2img(box.corners[0].double(),
                              torch.from_numpy(P2)).numpy()
    np.testing.assert_allclose(segments, expected[BOX_EDGES], atol=1e-6)


def test_box_edges_crossing_the_camera_plane_are_clipped():
    # from 3 m behind the camera to 3 m ahead, beside it
    box = CameraInstance3DBoxes(
        torch.tensor([[2.0, 1.6, 0.0, 6.0, 1.5, 1.8, np.pi / 2]]))
    corners = box.corners.numpy()
    segments, _ = project_box_edges(corners, P2, IMG_HW, near=0.5)
    assert 0 < len(segments) < len(BOX_EDGES)
    assert np.isfinite(segments).all()
    height, width = IMG_HW
    assert (segments[..., 0] >= -0.5 - 1e-9).all()
    assert (segments[..., 0] <= width - 0.5 + 1e-9).all()
    assert (segments[..., 1] <= height - 0.5 + 1e-9).all()
    # a box entirely behind the camera draws nothing
    behind = CameraInstance3DBoxes(
        torch.tensor([[0.0, 1.6, -10.0, 4.0, 1.5, 1.8, 0.0]]))
    segments, owner = project_box_edges(behind.corners.numpy(), P2, IMG_HW)
    assert segments.shape == (0, 2, 2) and owner.shape == (0, )


def test_map_to_original_image_undoes_a_bottom_crop():
    ori_hw = (40, 30)
    aug = crop_matrix(0, 8)  # 32 bottom rows kept
    values = np.arange(32 * 30, dtype=np.float32).reshape(32, 30)
    out, valid = map_to_original_image(values, aug, ori_hw)
    assert out.shape == ori_hw and valid.shape == ori_hw
    assert not valid[:8].any() and valid[8:].all()
    np.testing.assert_allclose(out[8:], values)


def test_map_to_original_image_reads_stride_4_maps_at_their_centres():
    # a map linear in the feature column: bilinear sampling is exact, and
    # original pixel u (identity augmentation) reads feature column u / 4
    ori_hw = (16, 64)
    values = np.tile(np.arange(16, dtype=np.float32), (4, 1))
    out, valid = map_to_original_image(values, np.eye(3), ori_hw, stride=4)
    assert valid.all()
    np.testing.assert_allclose(
        out[:, :61], np.tile(np.arange(61) / 4.0, (16, 1)), atol=1e-5)


def test_map_to_original_image_after_a_resize():
    ori_hw = (20, 40)
    aug = resize_matrix(ori_hw, (10, 20))
    values = np.tile(np.arange(20, dtype=np.float32), (10, 1))
    out, valid = map_to_original_image(values, aug, ori_hw)
    assert valid.all()
    u = np.arange(40)
    # u' = (u + 0.5) / 2 - 0.5, clamped at the borders
    expected = np.clip((u + 0.5) / 2 - 0.5, 0, 19)
    np.testing.assert_allclose(out[5], expected, atol=1e-5)


def test_depth_colours_near_is_brighter_and_invalid_is_grey():
    depth = np.array([[2.0, 5.0, 20.0, 59.6]])
    valid = np.array([[True, True, True, False]])
    rgb = depth_to_rgb(depth, valid, (2.0, 59.6))
    assert rgb.shape == (1, 4, 3) and rgb.dtype == np.uint8
    brightness = rgb[0, :3].astype(int).sum(axis=1)
    assert brightness[0] > brightness[1] > brightness[2]
    assert tuple(rgb[0, 3]) == NO_DATA_RGB
    with pytest.raises(ValueError, match='depth_range'):
        depth_to_rgb(depth, valid, (0.0, 10.0))
    legend = add_depth_legend(np.zeros((100, 300, 3), np.uint8), (2.0, 59.6))
    assert legend[70:].any() and not legend[:50].any()


def test_weight_grey_levels():
    rgb = weight_to_rgb(
        np.array([[0.0, 0.5, 1.0, 0.7]]), np.array([[True, True, True,
                                                     False]]))
    assert rgb[0, :3, 0].tolist() == [0, 128, 255]
    assert (rgb[0, :3, 0] == rgb[0, :3, 2]).all()
    assert tuple(rgb[0, 3]) == NO_WEIGHT_RGB
