"""BatchGeometry: the per-batch geometry read and validated once, immutable,
with the predicted pose as a derived record."""
import dataclasses

import numpy as np
import pytest
import torch
from mmdet3d.structures import Det3DDataSample

from dfm.geometry import DepthBins
from dfm.structures import BatchGeometry

CAM2IMG = np.array([[700., 0., 600., 40.], [0., 700., 180., 0.],
                    [0., 0., 1., 0.], [0., 0., 0., 1.]])


def forward(dist: float) -> np.ndarray:
    pose = np.eye(4)
    pose[2, 3] = dist
    return pose


def sample(num_prev: int = 2, **meta) -> Det3DDataSample:
    base = dict(
        cam2img=[CAM2IMG] * (num_prev + 1),
        cur2prev=np.stack([forward(1.0 + k) for k in range(num_prev)]),
        img_shape=(64, 160))
    base.update(meta)
    return Det3DDataSample(metainfo=base)


def test_reads_the_metainfo_once_into_typed_tensors():
    """Catches a wrong stacking order, dtype or default (pose_valid all True,
    static_camera False, no exact pose unless every sample has one)."""
    samples = [
        sample(pose_valid=np.array([True, False]), static_camera=True),
        sample(
            cur2prev_exact=np.stack([forward(1.1), forward(2.2)]))
    ]
    geometry = BatchGeometry.from_data_samples(samples, 3, torch.device('cpu'))
    assert geometry.cam2img.shape == (2, 3, 4, 4)
    assert geometry.cam2img.dtype == torch.float64
    assert geometry.img_shape.tolist() == [[64, 160], [64, 160]]
    assert geometry.static_camera.tolist() == [True, False]
    assert geometry.pose_known.tolist() == [[True, False], [True, True]]
    assert geometry.num_prev == 2
    assert geometry.given_cur2prev[1, 1, 2, 3].item() == 2.0
    assert geometry.cur2prev_exact is None  # only one sample has it
    assert geometry.warp_cur2prev is geometry.given_cur2prev
    assert torch.equal(geometry.warp_valid, geometry.pose_known)


def test_only_the_used_frames_are_read():
    """Catches reading poses of frames a mono-only model does not use."""
    geometry = BatchGeometry.from_data_samples(
        [sample(pose_valid=np.ones(2, bool))], 1, torch.device('cpu'))
    assert geometry.cam2img.shape == (1, 1, 4, 4)
    assert geometry.pose_known.shape == (1, 0)
    assert geometry.given_cur2prev is None


def test_predicted_pose_is_a_new_record():
    """Catches in-place edits: the record is frozen, the derived one warps
    with the detached prediction, every frame (pose-free) or the known
    ones (refine)."""
    samples = [sample(pose_valid=np.array([True, False]))]
    geometry = BatchGeometry.from_data_samples(samples, 3, torch.device('cpu'))
    pred = torch.eye(4, dtype=torch.float64).repeat(1, 2, 1, 1)
    pred.requires_grad_(True)
    free = geometry.with_predicted_pose(pred, warp_all_frames=True)
    refine = geometry.with_predicted_pose(pred, warp_all_frames=False)
    assert free.warp_valid.all()
    assert refine.warp_valid.tolist() == [[True, False]]
    assert not free.warp_cur2prev.requires_grad
    assert geometry.warp_cur2prev[0, 0, 2, 3].item() == 1.0  # unchanged
    with pytest.raises(dataclasses.FrozenInstanceError):
        geometry.warp_cur2prev = pred
    with pytest.raises(ValueError, match=r'predicted cur2prev must be'):
        geometry.with_predicted_pose(pred[:, :1], True)


def test_bad_metainfo_raises_at_the_edge():
    """Catches validation that moved out of pixel_transform without a new
    home: non-rigid or non-finite poses, singular projections, wrong shapes
    and missing keys are refused once, naming the key and the sample."""
    device = torch.device('cpu')
    scaled = np.stack([forward(1.0), forward(2.0)])
    scaled[1, :3, :3] *= 2
    with pytest.raises(
            ValueError,
            match='cur2prev of data sample 1: '
            'rotation part is not orthonormal'):
        BatchGeometry.from_data_samples(
            [sample(), sample(cur2prev=scaled)], 3, device)
    nan = np.stack([forward(1.0), forward(2.0)])
    nan[0, 0, 3] = np.nan
    with pytest.raises(ValueError, match='non-finite'):
        BatchGeometry.from_data_samples([sample(cur2prev=nan)], 3, device)
    flat = CAM2IMG.copy()
    flat[0, 0] = 0
    with pytest.raises(ValueError, match='metainfo cam2img: zero focal'):
        BatchGeometry.from_data_samples(
            [sample(cam2img=[CAM2IMG, flat, CAM2IMG])], 3, device)
    with pytest.raises(ValueError, match='cur2prev must be'):
        BatchGeometry.from_data_samples([sample(cur2prev=np.eye(4))], 3,
                                        device)
    with pytest.raises(ValueError, match="no 'cur2prev'"):
        BatchGeometry.from_data_samples([
            Det3DDataSample(
                metainfo=dict(cam2img=[CAM2IMG] * 2, img_shape=(64, 160)))
        ], 2, device)
    with pytest.raises(ValueError, match='one 4x4 matrix per frame'):
        BatchGeometry.from_data_samples([sample(num_prev=1)], 3, device)
    with pytest.raises(ValueError, match='pose_valid must be'):
        BatchGeometry.from_data_samples([sample(pose_valid=np.ones(3, bool))],
                                        3, device)


def test_pose_is_optional_where_it_is_predicted():
    """Catches a pose-free model requiring a dataset pose at test time."""
    meta = dict(cam2img=[CAM2IMG] * 2, img_shape=(64, 160))
    geometry = BatchGeometry.from_data_samples(
        [Det3DDataSample(metainfo=meta)],
        2,
        torch.device('cpu'),
        require_pose=False)
    assert geometry.given_cur2prev is None and geometry.warp_cur2prev is None


def test_depth_bins_hand_the_same_values_to_every_part():
    """Catches a part of the model getting another bin count, range or
    stride than the others (the paper's 72 / 288 bins over [2, 59.6] m)."""
    bins = DepthBins()
    parts = bins.child_overrides()
    assert parts['cost_volume']['depth_cfg'] == dict(
        min=2.0, max=59.6, num_bins=72)
    assert parts['depth_head']['num_coarse_bins'] == 72
    assert parts['depth_head']['num_bins'] == parts['loss_depth'][
        'num_bins'] == 288
    assert parts['voxel_lifting']['stride'] == parts['cost_volume'][
        'stride'] == parts['depth_head']['feat_stride'] == 4
    # centres include both ends: spacing (max - min) / (n - 1)
    coarse = bins.coarse_centers(dtype=torch.float64)
    fine = bins.fine_centers(dtype=torch.float64)
    assert (coarse[0].item(), coarse[-1].item()) == (2.0, 59.6)
    torch.testing.assert_close(
        coarse.diff(), torch.full((71, ), 57.6 / 71, dtype=torch.float64))
    torch.testing.assert_close(
        fine.diff(), torch.full((287, ), 57.6 / 287, dtype=torch.float64))
    with pytest.raises(ValueError, match='num_fine_bins'):
        DepthBins(num_coarse_bins=72, num_fine_bins=64)
    with pytest.raises(ValueError, match='stride'):
        DepthBins(stride=0)
