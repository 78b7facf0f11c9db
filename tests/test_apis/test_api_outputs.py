"""Result formats: KITTI result lines read back by the KITTI label reader,
the JSON summary and its mean fusion weight over the image the model saw."""
import json

import numpy as np
import pytest
import torch
from mmdet3d.structures import (CameraInstance3DBoxes, Det3DDataSample,
                                points_cam2img)
from mmengine.structures import InstanceData

from dfm.apis import kitti_result_lines, prediction_to_dict
from dfm.datasets.converters.kitti_io import read_label
from dfm.geometry import crop_matrix

P2 = np.array([[721.5377, 0.0, 609.5593, 44.85728],
               [0.0, 721.5377, 172.854, 0.2163791],
               [0.0, 0.0, 1.0, 0.002745884], [0.0, 0.0, 0.0, 1.0]])
IMG_HW = (375, 1242)
CLASSES = ['Pedestrian', 'Cyclist', 'Car']
BOXES = torch.tensor([
    [-2.7, 1.74, 3.68, 3.23, 1.6, 1.57, -1.58],  # truncated at the left
    [4.0, 1.65, 25.0, 0.8, 1.75, 0.6, 0.3],
    [1.0, 1.65, -8.0, 4.0, 1.5, 1.6, 0.0],  # behind the camera
])


def test_kitti_lines_read_back(tmp_path):
    boxes = CameraInstance3DBoxes(BOXES)
    scores = np.array([0.9, 0.4, 0.8])
    labels = np.array([2, 0, 2])
    lines = kitti_result_lines(boxes, scores, labels, CLASSES, P2, IMG_HW)
    assert len(lines) == 2  # the box behind the camera has no 2D box
    path = tmp_path / 'result.txt'
    path.write_text('\n'.join(lines) + '\n')
    label = read_label(path)
    assert label['name'].tolist() == ['Car', 'Pedestrian']
    # read_label reorders the file's h, w, l to mmdet3d's l, h, w
    np.testing.assert_allclose(label['dimensions'], BOXES[:2, 3:6], atol=1e-4)
    np.testing.assert_allclose(label['location'], BOXES[:2, :3], atol=1e-4)
    np.testing.assert_allclose(label['rotation_y'], BOXES[:2, 6], atol=1e-4)
    np.testing.assert_allclose(label['score'], scores[:2], atol=1e-4)
    alpha = BOXES[:2, 6] - np.arctan2(BOXES[:2, 0], BOXES[:2, 2])
    np.testing.assert_allclose(label['alpha'], alpha, atol=1e-4)
    corners = points_cam2img(boxes.corners[:2].double(),
                             torch.from_numpy(P2)).numpy()
    expected = np.concatenate([corners.min(1), corners.max(1)], 1)
    expected[:, 0::2] = expected[:, 0::2].clip(0, IMG_HW[1] - 1)
    expected[:, 1::2] = expected[:, 1::2].clip(0, IMG_HW[0] - 1)
    np.testing.assert_allclose(label['bbox'], expected, atol=1e-3)
    assert label['bbox'][0, 0] == 0.0  # clipped at the image border
    with pytest.raises(ValueError, match='labels must index'):
        kitti_result_lines(boxes, scores, np.array([2, 0, 3]), CLASSES, P2,
                           IMG_HW)
    assert kitti_result_lines(boxes[:0], scores[:0], labels[:0], CLASSES, P2,
                              IMG_HW) == []


def test_prediction_dict_is_json_and_averages_the_seen_pixels():
    crop_rows, pad_hw = 320, (320, 1248)
    aug = crop_matrix(0, IMG_HW[0] - crop_rows)
    sample = Det3DDataSample()
    sample.set_metainfo(
        dict(
            img_path='cur.png',
            prev_img_paths=['prev.png'],
            img_aug_mat=[aug, aug],
            cur2prev=np.eye(4)[None],
            pose_valid=np.array([True]),
            static_camera=False))
    sample.pred_instances_3d = InstanceData(
        bboxes_3d=CameraInstance3DBoxes(BOXES),
        scores_3d=torch.tensor([0.9, 0.4, 0.8]),
        labels_3d=torch.tensor([2, 0, 2]))
    sample.pred_depth_map = torch.full(pad_hw, 10.0)
    # stride 4: 80 x 312 cells; the padded columns (>= 1242) get weight 1
    weight = torch.full((80, 312), 0.25)
    weight[:, 311] = 1.0
    sample.pred_fusion_weight = weight
    result = prediction_to_dict(sample, CLASSES, P2, IMG_HW, fusion_stride=4)
    result = json.loads(json.dumps(result))
    assert result['label_names'] == ['Car', 'Pedestrian', 'Car']
    assert result['bboxes_2d'][2] is None and len(result['bboxes_2d'][0]) == 4
    np.testing.assert_allclose(result['bboxes_3d'], BOXES, atol=1e-6)
    assert result['box_fields'] == ['x', 'y', 'z', 'l', 'h', 'w', 'yaw']
    assert result['mean_fusion_weight'] == pytest.approx(0.25, abs=1e-3)
    assert result['static_camera'] is False
    assert result['pose_valid'] == [True]
