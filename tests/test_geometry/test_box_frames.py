"""Camera <-> BEV-frame box conversion and the 2D targets of projected 3D
boxes."""
import math

import numpy as np
import pytest
import torch
from mmdet3d.structures import (CameraInstance3DBoxes, LiDARInstance3DBoxes,
                                points_cam2img)

from dfm.geometry import (BEV2CAM, bev_boxes_to_cam, boxes_3d_to_2d,
                          cam_boxes_to_bev)

ROT = torch.tensor(BEV2CAM, dtype=torch.float32)[:3, :3]  # cam = ROT @ bev


def random_cam_boxes(num: int, seed: int = 0) -> CameraInstance3DBoxes:
    gen = torch.Generator().manual_seed(seed)
    centre = torch.rand(
        num, 3, generator=gen) * torch.tensor([40., 2., 50.]) + torch.tensor(
            [-20., 0.5, 3.])
    dims = torch.rand(num, 3, generator=gen) * 3 + 0.4
    yaw = (torch.rand(num, 1, generator=gen) * 4 - 2) * math.pi
    return CameraInstance3DBoxes(torch.cat([centre, dims, yaw], 1))


def test_cam_to_bev_keeps_corners_heading_and_round_trips():
    cam = random_cam_boxes(32)
    bev = cam_boxes_to_bev(cam)
    assert isinstance(bev, LiDARInstance3DBoxes)
    # the same eight points (mmdet3d orders corners differently per type)
    bev_corners_in_cam = bev.corners @ ROT.T
    dist = torch.cdist(cam.corners, bev_corners_in_cam)
    assert dist.amin(dim=2).max() < 1e-4 and dist.amin(dim=1).max() < 1e-4
    torch.testing.assert_close(
        bev.gravity_center @ ROT.T, cam.gravity_center, atol=1e-4, rtol=0)
    # heading: KITTI's ry turns the +x axis about the down-pointing y axis
    ry = cam.yaw
    cam_heading = torch.stack([ry.cos(), torch.zeros_like(ry), -ry.sin()], 1)
    bev_heading = torch.stack(
        [bev.yaw.cos(),
         bev.yaw.sin(),
         torch.zeros_like(bev.yaw)], 1)
    torch.testing.assert_close(
        bev_heading @ ROT.T, cam_heading, atol=1e-5, rtol=0)
    # sizes: camera (l, h, w) -> LiDAR-like (l, w, h)
    torch.testing.assert_close(bev.dims, cam.dims[:, [0, 2, 1]])
    back = bev_boxes_to_cam(bev)
    assert isinstance(back, CameraInstance3DBoxes)
    torch.testing.assert_close(back.tensor[:, :6], cam.tensor[:, :6])
    wrapped = torch.remainder(back.yaw - cam.yaw + math.pi,
                              2 * math.pi) - math.pi
    assert wrapped.abs().max() < 1e-5


def test_ground_anchor_height_in_camera_frame():
    """An anchor at BEV bottom z = -1.65 stands on the camera-frame ground
    y = +1.65 (1.65 m below the camera), its centre h / 2 above it."""
    anchor = LiDARInstance3DBoxes(
        torch.tensor([[20.0, 3.0, -1.65, 3.9, 1.6, 1.56, 0.0]]))
    cam = bev_boxes_to_cam(anchor)
    assert cam.bottom_height.item() == pytest.approx(1.65, abs=1e-6)
    assert cam.gravity_center[0, 1].item() == pytest.approx(
        1.65 - 0.78, abs=1e-6)
    assert cam.tensor[0, 2].item() == pytest.approx(20.0)  # depth = bev x
    assert cam.tensor[0, 0].item() == pytest.approx(-3.0)  # left = -cam x


def test_wrong_box_types_raise():
    with pytest.raises(ValueError, match='CameraInstance3DBoxes'):
        cam_boxes_to_bev(LiDARInstance3DBoxes(torch.zeros(1, 7)))
    with pytest.raises(ValueError, match='LiDARInstance3DBoxes'):
        bev_boxes_to_cam(CameraInstance3DBoxes(torch.zeros(1, 7)))


K = np.array([[720., 0., 610., 45.], [0., 720., 180., 0.2],
              [0., 0., 1., 0.003], [0., 0., 0., 1.]])


def test_boxes_3d_to_2d_projects_clips_and_flags():
    boxes = CameraInstance3DBoxes(
        torch.tensor([
            [1.0, 1.6, 20.0, 3.9, 1.5, 1.6, 0.4],  # inside the image
            [-5.0, 1.6, 8.0, 3.9, 1.5, 1.6, 0.0],  # cut by the left border
            [0.0, 1.6, 0.5, 3.9, 1.5, 1.6, 0.0],  # reaches behind the camera
            [80.0, 1.6, 10.0, 3.9, 1.5, 1.6, 0.0],  # right of the image
        ]))
    img_shape = torch.tensor([[375, 1242]] * 4)
    cam2img = torch.as_tensor(K, dtype=torch.float32).expand(4, 4, 4)
    out, usable = boxes_3d_to_2d(boxes.corners, cam2img, img_shape)
    assert usable.tolist() == [True, True, False, False]
    uv = points_cam2img(boxes.corners[:2], torch.as_tensor(K).float())
    expected = torch.cat([uv.amin(1), uv.amax(1)], 1)
    expected[:, [0, 2]] = expected[:, [0, 2]].clamp(0, 1241)
    expected[:, [1, 3]] = expected[:, [1, 3]].clamp(0, 374)
    torch.testing.assert_close(out[:2], expected, atol=1e-3, rtol=1e-5)
    assert out[1, 0] == 0 and out[0, 0] > 0
    with pytest.raises(ValueError, match=r'\(M, 8, 3\)'):
        boxes_3d_to_2d(boxes.corners[:, :4], cam2img, img_shape)
    with pytest.raises(ValueError, match='must be'):
        boxes_3d_to_2d(boxes.corners, cam2img[:2], img_shape)
