"""PackDfMInputs: stacked frames, pixel targets and multi-frame metainfo."""
import numpy as np
import pytest
import torch
from mmdet3d.registry import TRANSFORMS
from mmdet3d.structures import CameraInstance3DBoxes

import dfm.datasets.transforms  # noqa: F401  (registers PackDfMInputs)


def results(num_prev: int = 2, shape=(4, 6)) -> dict:
    rng = np.random.default_rng(0)
    h, w = shape
    cur2prev = np.tile(np.eye(4), (num_prev, 1, 1))
    cur2prev[:, 2, 3] = -np.arange(1, num_prev + 1)
    return dict(
        img=[
            rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
            for _ in range(num_prev + 1)
        ],
        img_path='cur.png',
        prev_img_paths=[f'prev_{k}.png' for k in range(1, num_prev + 1)],
        frame_offsets=list(range(1, num_prev + 1)),
        cam2img=[np.eye(4) * (i + 1) for i in range(num_prev + 1)],
        lidar2cam=np.eye(4),
        lidar2img=np.eye(4),
        cur2prev=cur2prev,
        pose_valid=np.ones(num_prev, bool),
        static_camera=False,
        img_aug_mat=[np.eye(3) for _ in range(num_prev + 1)],
        flip=False,
        img_shape=shape,
        depth_map=rng.uniform(0, 50, shape).astype(np.float32),
        fg_mask=rng.uniform(0, 1, shape) > 0.5,
        gt_bboxes_3d=CameraInstance3DBoxes(
            torch.tensor([[1., 1.5, 10., 4., 1.5, 1.6, 0.2]])),
        gt_labels_3d=np.array([2]),
        gt_bboxes=np.array([[1., 1., 3., 3.]], np.float32),
        gt_bboxes_labels=np.array([2]))


KEYS = [
    'img', 'gt_bboxes_3d', 'gt_labels_3d', 'gt_bboxes', 'gt_bboxes_labels',
    'depth_map', 'fg_mask'
]


def test_pack_stacks_frames_and_targets():
    inp = results()
    imgs = [img.copy() for img in inp['img']]
    depth, fg = inp['depth_map'].copy(), inp['fg_mask'].copy()
    packed = TRANSFORMS.build(dict(type='PackDfMInputs', keys=KEYS))(inp)
    img = packed['inputs']['img']
    assert tuple(img.shape) == (3, 3, 4, 6)
    for i, frame in enumerate(imgs):
        np.testing.assert_array_equal(img[i].permute(1, 2, 0).numpy(), frame)
    sample = packed['data_samples']
    assert sample.gt_depth_map.dtype == torch.float32
    np.testing.assert_array_equal(sample.gt_depth_map.numpy(), depth)
    assert sample.gt_fg_mask.dtype == torch.bool
    np.testing.assert_array_equal(sample.gt_fg_mask.numpy(), fg)
    assert sample.gt_instances_3d.labels_3d.tolist() == [2]
    assert len(sample.gt_instances.bboxes) == 1
    meta = sample.metainfo
    for key in ('cam2img', 'lidar2cam', 'lidar2img', 'cur2prev',
                'frame_offsets', 'static_camera', 'pose_valid', 'img_aug_mat',
                'flip', 'prev_img_paths', 'img_path', 'img_shape'):
        assert key in meta, key
    assert meta['cur2prev'].dtype == np.float64
    assert meta['cur2prev'].shape == (2, 4, 4)
    assert len(meta['cam2img']) == 3 and meta['cam2img'][2][0, 0] == 3
    assert meta['frame_offsets'] == [1, 2]


def test_pack_without_pixel_keys():
    packed = TRANSFORMS.build(dict(type='PackDfMInputs', keys=['img']))(
        results(num_prev=1))
    assert tuple(packed['inputs']['img'].shape) == (2, 3, 4, 6)
    assert 'gt_depth_map' not in packed['data_samples']


def test_pack_bad_input():
    pack = TRANSFORMS.build(dict(type='PackDfMInputs', keys=KEYS))
    bad = results()
    bad['img'][1] = bad['img'][1][:3]
    with pytest.raises(ValueError, match='list of frames of one size'):
        pack(bad)
    bad = results()
    bad['depth_map'] = bad['depth_map'][:, :5]
    with pytest.raises(ValueError, match=r'depth_map has shape \(4, 5\)'):
        pack(bad)
