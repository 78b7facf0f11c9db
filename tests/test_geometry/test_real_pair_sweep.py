"""Classical NCC plane sweep: analytic cases, and the real KITTI pair.

Real-data definitions (also used by ``tools/eval_real_pair_sweep.py``, which
prints the full- and quarter-resolution figures):

- *textured LiDAR pixel*: a stride-4 grid cell with a z-buffered LiDAR
  depth in [2, 59.6] m whose current gray intensities have a standard
  deviation (``patch_std`` over the 7x7 NCC patch) above 10 gray levels;
- *agreement*: the best-scoring candidate depth ``d_best`` satisfies
  ``|d_best - d_lidar| / d_lidar < 0.1``.
"""
import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dfm.geometry import (INVALID_SCORE, depth_bin_centers, gray_feature_map,
                          lidar_depth_map, ncc_plane_sweep, patch_std,
                          rigid_inverse, rotation_angle_deg)

K_PLAIN = np.array([[300., 0., 96., 0.], [0., 300., 32., 0.], [0., 0., 1., 0.],
                    [0., 0., 0., 1.]])


def _texture(height, width, seed=0):
    rng = np.random.default_rng(seed)
    tex = np.zeros((height, width))
    for scale in (1, 3, 9):
        noise = rng.standard_normal((height // scale + 2, width // scale + 2))
        tex += cv2.resize(
            noise, (width, height), interpolation=cv2.INTER_CUBIC)
    return np.clip(128 + tex / tex.std() * 40, 0, 255).astype(np.uint8)


def _lateral_pair(disparity=10, height=64, width=192):
    """A fronto-parallel textured plane seen by two cameras translated by
    ``b`` along x: at depth ``Z = f b / disparity`` the preceding pixel of
    ``(u, v)`` is ``(u + disparity, v)`` exactly."""
    tex = _texture(height, width + disparity)
    img_cur = tex[:, disparity:]
    img_prev = tex[:, :width]
    cur2prev = np.eye(4)
    cur2prev[0, 3] = 0.2  # b
    return img_cur, img_prev, cur2prev, 300. * 0.2 / disparity


@pytest.mark.parametrize('stride', [1, 2])
def test_lateral_plane_recovers_depth(stride):
    img_cur, img_prev, cur2prev, depth = _lateral_pair()
    assert depth == pytest.approx(6.0)
    depths = np.arange(2.0, 12.01, 0.25)
    best, score = ncc_plane_sweep(
        img_cur,
        img_prev,
        cur2prev,
        K_PLAIN,
        K_PLAIN,
        depths,
        patch=7,
        stride=stride)
    assert best.shape == score.shape == (-(-64 // stride), -(-192 // stride))
    valid = score > INVALID_SCORE
    # Pixels whose patch leaves the preceding image at every candidate
    # (u + f b / d > W - 1 - 3 stride for all d <= 12): depth 0.
    width = best.shape[1]
    assert not valid[:, width - 2:].any()
    assert (best[~valid] == 0).all()
    # Where the true match is in view (its patch inside the preceding
    # image), the sweep finds it.
    in_view = width - (10 // stride) - 7 // 2
    assert valid[:, :in_view].all()
    assert (best[:, :in_view] == 6.0).float().mean() > 0.99
    # NCC 1 up to the blur's border reflection (stride 2)
    assert score[:, :in_view].median() > 0.999
    assert (score[best == 6.0] > 0.9).all()
    assert torch.isfinite(score).all()


def test_chunking_and_identity_pose():
    img_cur, img_prev, cur2prev, _ = _lateral_pair()
    depths = depth_bin_centers(2.0, 12.0, 41)
    args = (img_cur, img_prev, cur2prev, K_PLAIN, K_PLAIN, depths)
    best_all, score_all = ncc_plane_sweep(*args, patch=5, stride=2)
    best_chunk, score_chunk = ncc_plane_sweep(
        *args, patch=5, stride=2, max_chunk_elements=3 * 32 * 96)
    torch.testing.assert_close(best_chunk, best_all, rtol=0, atol=0)
    torch.testing.assert_close(score_chunk, score_all, rtol=0, atol=0)

    # Static camera: every candidate matches perfectly (no depth signal),
    # nothing is invalid, nothing is NaN.
    best, score = ncc_plane_sweep(
        img_cur, img_cur, np.eye(4), K_PLAIN, K_PLAIN, depths, patch=5)
    assert (score > 0.999).all() and torch.isfinite(score).all()
    assert ((best >= 2.0) & (best <= 12.0)).all()


def test_features_and_texture():
    img = _texture(37, 50)
    assert gray_feature_map(img, 4).shape == (10, 13)
    torch.testing.assert_close(
        gray_feature_map(np.repeat(img[..., None], 3, 2)),
        torch.from_numpy(img).float())
    const = np.full((20, 30), 7, dtype=np.uint8)
    assert patch_std(const, 5).abs().max() < 1e-4
    # An interior window's std equals numpy's.
    std = patch_std(img, 5)
    assert std[10, 20].item() == pytest.approx(
        img[8:13, 18:23].astype(np.float64).std(), rel=1e-4)


def test_bad_input():
    img_cur, img_prev, cur2prev, _ = _lateral_pair()
    depths = np.arange(2.0, 12.0, 0.5)
    args = (img_cur, img_prev, cur2prev, K_PLAIN, K_PLAIN)
    with pytest.raises(ValueError, match='depths.*> 0'):
        ncc_plane_sweep(*args, np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match='depths'):
        ncc_plane_sweep(*args, np.zeros((2, 3)) + 1)
    with pytest.raises(ValueError, match='patch'):
        ncc_plane_sweep(*args, depths, patch=4)
    with pytest.raises(ValueError, match='stride'):
        ncc_plane_sweep(*args, depths, stride=0)
    not_rigid = cur2prev.copy()
    not_rigid[0, 0] = 2.0
    with pytest.raises(ValueError, match='cur2prev'):
        ncc_plane_sweep(img_cur, img_prev, not_rigid, K_PLAIN, K_PLAIN, depths)
    no_focal = K_PLAIN.copy()
    no_focal[0, 0] = 0
    with pytest.raises(ValueError, match='cam2img_prev.*focal'):
        ncc_plane_sweep(img_cur, img_prev, cur2prev, K_PLAIN, no_focal, depths)
    with pytest.raises(ValueError, match='img_prev'):
        ncc_plane_sweep(img_cur, img_prev[0], cur2prev, K_PLAIN, K_PLAIN,
                        depths)
    nan_img = img_cur.astype(np.float32)
    nan_img[3, 3] = np.nan
    with pytest.raises(ValueError, match='img_cur.*non-finite'):
        ncc_plane_sweep(nan_img, *args[1:], depths)


# Real KITTI pair (../shared/data/kitti_temporal_sample, README there).
STRIDE, PATCH, MIN_STD, REL_TOL = 4, 7, 10.0, 0.1
DEPTH_MIN, DEPTH_MAX, NUM_DEPTHS = 2.0, 59.6, 72  # the paper's 1/4 volume


def _poses(real_kitti_pair):
    return dict(
        identity=np.eye(4),
        stored=real_kitti_pair['cur2prev_stored'],
        re_estimated=real_kitti_pair['cur2prev_re_estimated'])


@pytest.fixture(scope='module')
def textured_lidar(real_kitti_pair):
    """Stride-4 LiDAR depth ``(94, 311)`` and its textured pixels."""
    img_cur, cam2img = real_kitti_pair['img_cur'], real_kitti_pair['cam2img']
    depth_lidar = torch.from_numpy(
        lidar_depth_map(real_kitti_pair['points'],
                        cam2img @ real_kitti_pair['lidar2cam'],
                        img_cur.shape[:2], STRIDE))
    textured = ((depth_lidar >= DEPTH_MIN) & (depth_lidar <= DEPTH_MAX)
                & (patch_std(img_cur, PATCH, STRIDE) > MIN_STD))
    return depth_lidar, textured


def _agreement(best, depth_lidar, textured):
    rel_err = (best - depth_lidar).abs() / depth_lidar.clamp(DEPTH_MIN)
    return (rel_err[textured] < REL_TOL).float().mean().item()


@pytest.fixture(scope='module')
def real_pair(real_kitti_pair, textured_lidar):
    img_cur, img_prev = real_kitti_pair['img_cur'], real_kitti_pair['img_prev']
    cam2img = real_kitti_pair['cam2img']
    est_info = real_kitti_pair['estimation_info']
    poses = _poses(real_kitti_pair)
    depth_lidar, textured = textured_lidar
    depths = depth_bin_centers(DEPTH_MIN, DEPTH_MAX, NUM_DEPTHS)
    agreement = {}
    for name, cur2prev in poses.items():
        best, _ = ncc_plane_sweep(
            img_cur,
            img_prev,
            cur2prev,
            cam2img,
            cam2img,
            depths,
            patch=PATCH,
            stride=STRIDE)
        agreement[name] = _agreement(best, depth_lidar, textured)
    return dict(
        poses=poses,
        est_info=est_info,
        agreement=agreement,
        num_textured=int(textured.sum()))


def test_real_pair_pose_re_estimate(real_pair):
    stored = real_pair['poses']['stored']
    est = real_pair['poses']['re_estimated']
    info = real_pair['est_info']
    # Measured: 348 inliers of 394 LiDAR-backed matches, RMSE 0.70 px.
    assert info['num_inliers'] > 200
    assert info['reproj_rmse_px'] < 1.0
    # Both poses: ~7.3 deg of yaw, ~1 m forward.
    assert 7.0 < rotation_angle_deg(est) < 7.6
    # Measured: 0.12 deg and (-0.021, -0.052, 0.006) m (5.7 cm, mostly
    # vertical) from the stored pose: a small but real correction.
    assert 0.05 < rotation_angle_deg(rigid_inverse(stored) @ est) < 0.3
    t_diff = est[:3, 3] - stored[:3, 3]
    assert 0.02 < np.linalg.norm(t_diff) < 0.10
    assert abs(t_diff[1]) > abs(t_diff[2])


def test_real_pair_sweep_agrees_with_lidar(real_pair):
    agree = real_pair['agreement']
    # Measured over 7197 textured LiDAR cells: identity 0.049, stored 0.152,
    # re-estimated 0.487 (``tools/eval_real_pair_sweep.py --strides 4
    # --patches 7 --num-depths 72``; at full resolution the stored pose
    # drops to 0.076 and the re-estimated one rises to 0.61).
    assert real_pair['num_textured'] > 5000
    assert agree['re_estimated'] > 0.40
    assert agree['stored'] < 0.25
    assert agree['re_estimated'] > agree['stored'] + 0.25
    assert agree['identity'] < 0.10
    assert agree['identity'] < 0.5 * agree['re_estimated']
    assert agree['identity'] < agree['stored']


def _load_tool(name):
    """A script of ``tools/`` as a module (loaded from its file)."""
    path = Path(__file__).resolve().parents[2] / 'tools' / f'{name}.py'
    spec = importlib.util.spec_from_file_location(f'dfm_tools_{name}', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_real_pair_cost_volume_full_resolution_source(real_kitti_pair,
                                                      textured_lidar):
    """``TemporalCostVolume`` (stride 4) as a matcher: windowed NCC of the
    current ``gray[::4, ::4]`` against the preceding gray image warped from
    the full-resolution map (``source_stride=1``) or from its stride-4
    pixels (``source_stride=4``), 72 bins, 7x7 window.

    Measured (``tools/eval_real_pair_sweep.py --cost-volume``, 7197 textured
    LiDAR cells; source_stride 1 / 4): identity 0.058 / 0.055, stored
    0.128 / 0.135, re-estimated 0.512 / 0.444. The full-resolution source
    gains ~7 points only with the re-estimated pose: the stored pose's
    ~1.5 stride-4 px misregistration limits both sources alike (patches 5,
    9, 11 and 288 bins give the same picture). Catches a source map read at
    the wrong scale (full-resolution agreement would fall to the identity
    level) or a half-pixel offset of the full-resolution source (measured:
    the gap falls to 0.028)."""
    sweep = _load_tool('eval_real_pair_sweep').cost_volume_ncc_sweep
    depth_lidar, textured = textured_lidar
    assert textured.shape == (94, 311)
    depth_cfg = dict(min=DEPTH_MIN, max=DEPTH_MAX, num_bins=NUM_DEPTHS)
    agree = {}
    for name, cur2prev in _poses(real_kitti_pair).items():
        for source_stride in (1, 4):
            best, score = sweep(real_kitti_pair['img_cur'],
                                real_kitti_pair['img_prev'], cur2prev,
                                real_kitti_pair['cam2img'], depth_cfg,
                                source_stride, PATCH)
            assert best.shape == score.shape == (94, 311)
            assert torch.isfinite(score).all()
            agree[name, source_stride] = _agreement(best, depth_lidar,
                                                    textured)
    gap = agree['re_estimated', 1] - agree['re_estimated', 4]
    # measured gap 0.068: assert half of it
    assert gap > 0.034
    assert agree['re_estimated', 1] > 0.45
    for source_stride in (1, 4):
        stored = agree['stored', source_stride]
        identity = agree['identity', source_stride]
        assert agree['re_estimated', source_stride] > stored + 0.25
        # the pose carries real signal: identity (no parallax) is chance
        assert identity < 0.10
        assert identity < stored - 0.05
    # with the stored pose the sources agree alike (measured 0.007 apart)
    assert abs(agree['stored', 1] - agree['stored', 4]) < 0.03
