"""Classical NCC plane sweep on the shared KITTI pair: LiDAR agreement for
the identity, the stored and the image-re-estimated pose.

For each resolution (feature stride) it sweeps the current image's gray
intensities against the preceding image over the candidate depths
(``depth_bin_centers(min, max, num)``; default: the paper's 288 bins over
[2, 59.6] m) and reports, over the *textured LiDAR pixels* (a z-buffered
LiDAR depth in [min, max] and a local intensity standard deviation
``patch_std > --min-std`` gray levels over the NCC patch), the fraction
where the best-scoring depth *agrees* with the LiDAR depth
(``|d_best - d_lidar| / d_lidar < --rel-tol``; a pixel without any valid
candidate counts as a disagreement). The re-estimated pose is
``estimate_cur2prev_pnp`` on SIFT matches backed by the LiDAR depth map.

Usage:
    python tools/eval_real_pair_sweep.py [--data-dir DIR] \
        [--prev 000008_03.png] [--strides 1 4] [--patches 11 7]
"""
import argparse
import pickle
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from dfm.geometry import (depth_bin_centers, estimate_cur2prev_pnp,
                          lidar_depth_map, ncc_plane_sweep, patch_std,
                          relative_pose, rigid_inverse, rotation_angle_deg)

DEFAULT_DATA_DIR = (
    Path(__file__).resolve().parents[1].parent / 'shared' / 'data' /
    'kitti_temporal_sample')


def load_pair(data_dir: Path, prev_name: str) -> dict:
    """Images, LiDAR, ``lidar2img``, ``P2`` and the stored ``cur2prev`` of
    the shared sample (old mmdet3d v1 info format)."""
    info_file = data_dir / 'kitti_000008_infos.pkl'
    if not info_file.is_file():
        raise FileNotFoundError(f'{info_file} not found (--data-dir)')
    with open(info_file, 'rb') as f:
        info = pickle.load(f)[0]
    calib = info['calib']
    sweeps = [
        s for s in info['image']['sweeps']
        if Path(s['data_path']).name == prev_name
    ]
    if len(sweeps) != 1:
        names = [Path(s['data_path']).name for s in info['image']['sweeps']]
        raise ValueError(f'--prev {prev_name}: not among the sweeps of '
                         f'{info_file}: {names}')
    images = {}
    for key, name in (('cur', Path(info['image']['image_path']).name),
                      ('prev', prev_name)):
        images[key] = cv2.imread(str(data_dir / name))
        if images[key] is None:
            raise FileNotFoundError(f'{data_dir / name} not found')
    points = np.fromfile(
        data_dir / 'kitti_000008.bin', dtype=np.float32).reshape(-1, 4)
    cam2img = np.asarray(calib['P2'], dtype=np.float64)
    lidar2img = cam2img @ calib['R0_rect'] @ calib['Tr_velo_to_cam']
    return dict(
        img_cur=images['cur'],
        img_prev=images['prev'],
        points=points,
        cam2img=cam2img,
        lidar2img=lidar2img,
        cur2prev_stored=relative_pose(info['image']['cam2global'],
                                      sweeps[0]['cam2global']))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--data-dir',
        type=Path,
        default=DEFAULT_DATA_DIR,
        help='the shared kitti_temporal_sample folder')
    parser.add_argument(
        '--prev',
        default='000008_03.png',
        help='preceding image (one of the info sweeps)')
    parser.add_argument(
        '--strides',
        type=int,
        nargs='+',
        default=[1, 4],
        help='feature strides (1: full resolution, 4: quarter)')
    parser.add_argument(
        '--patches',
        type=int,
        nargs='+',
        default=[11, 7],
        help='NCC patch (feature pixels), one per stride')
    parser.add_argument('--depth-min', type=float, default=2.0)
    parser.add_argument('--depth-max', type=float, default=59.6)
    parser.add_argument(
        '--num-depths',
        type=int,
        default=288,
        help='uniform candidate depths over [--depth-min, --depth-max]')
    parser.add_argument(
        '--min-std',
        type=float,
        default=10.0,
        help='texture threshold: patch intensity std (gray levels)')
    parser.add_argument(
        '--rel-tol',
        type=float,
        default=0.1,
        help='agreement: |d_best - d_lidar| / d_lidar below this')
    args = parser.parse_args()
    if len(args.patches) != len(args.strides):
        parser.error('give one --patches value per --strides value')

    pair = load_pair(args.data_dir, args.prev)
    hw = pair['img_cur'].shape[:2]
    start = time.perf_counter()
    cur2prev_est, est_info = estimate_cur2prev_pnp(
        pair['img_cur'], pair['img_prev'],
        lidar_depth_map(pair['points'], pair['lidar2img'], hw),
        pair['cam2img'])
    stored = pair['cur2prev_stored']
    diff = rigid_inverse(stored) @ cur2prev_est
    print(f're-estimated pose ({time.perf_counter() - start:.2f} s): '
          f'{est_info["num_inliers"]} inliers of '
          f'{est_info["num_depth_matches"]} LiDAR-backed matches, '
          f'reprojection RMSE {est_info["reproj_rmse_px"]:.2f} px')
    print(f'stored pose: {float(rotation_angle_deg(stored)):.3f} deg, '
          f't = {np.round(stored[:3, 3], 4).tolist()} m')
    print('re-estimated vs stored: '
          f'{float(rotation_angle_deg(diff)):.3f} deg, translation '
          f'difference {np.round(cur2prev_est[:3, 3] - stored[:3, 3], 4)} m '
          f'(norm {np.linalg.norm(cur2prev_est[:3, 3] - stored[:3, 3]):.4f})')

    depths = depth_bin_centers(args.depth_min, args.depth_max, args.num_depths)
    poses = dict(identity=np.eye(4), stored=stored, re_estimated=cur2prev_est)
    print(f'{"stride":>6} {"patch":>5} {"pose":>12} {"textured px":>11} '
          f'{"agreement":>9} {"time s":>6}')
    for stride, patch in zip(args.strides, args.patches):
        depth_lidar = torch.from_numpy(
            lidar_depth_map(pair['points'], pair['lidar2img'], hw, stride))
        mask = ((depth_lidar >= args.depth_min)
                & (depth_lidar <= args.depth_max)
                & (patch_std(pair['img_cur'], patch, stride) > args.min_std))
        for name, cur2prev in poses.items():
            start = time.perf_counter()
            best_depth, _ = ncc_plane_sweep(
                pair['img_cur'],
                pair['img_prev'],
                cur2prev,
                pair['cam2img'],
                pair['cam2img'],
                depths,
                patch=patch,
                stride=stride)
            elapsed = time.perf_counter() - start
            rel_err = (best_depth - depth_lidar).abs() / depth_lidar.clamp(
                min=args.depth_min)
            agreement = (rel_err[mask] < args.rel_tol).float().mean().item()
            print(f'{stride:>6} {patch:>5} {name:>12} {int(mask.sum()):>11} '
                  f'{agreement:>9.3f} {elapsed:>6.1f}')


if __name__ == '__main__':
    main()
