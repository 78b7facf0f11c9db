"""KITTI calibration of the synthetic sequences.

The matrices are those of a real KITTI 3D-object sample (``000008``, drive
``2011_09_26_drive_0064``), so ``P2`` keeps its baseline term and the LiDAR
sits where KITTI's Velodyne sits. Reduced image scales resize the image as
``projects/DfM/docs/conventions.md`` defines (pixel centres at integer
coordinates): ``u' = (u + 0.5) * W'/W - 0.5``.
"""
from dataclasses import dataclass
from typing import Tuple

import numpy as np

#: Full KITTI image size ``(H, W)``.
KITTI_IMAGE_HW = (375, 1242)

_P_RECT = {
    'P0': [[721.5377, 0.0, 609.5593, 0.0], [0.0, 721.5377, 172.854, 0.0],
           [0.0, 0.0, 1.0, 0.0]],
    'P1': [[721.5377, 0.0, 609.5593, -387.5744], [0.0, 721.5377, 172.854, 0.0],
           [0.0, 0.0, 1.0, 0.0]],
    'P2': [[721.5377, 0.0, 609.5593, 44.85728],
           [0.0, 721.5377, 172.854, 0.2163791], [0.0, 0.0, 1.0, 0.002745884]],
    'P3': [[721.5377, 0.0, 609.5593, -339.5242],
           [0.0, 721.5377, 172.854, 2.199936], [0.0, 0.0, 1.0, 0.002729905]],
}
_R0_RECT = [[0.9999239, 0.00983776, -0.007445048],
            [-0.009869795, 0.9999421, -0.004278459],
            [0.007402527, 0.004351614, 0.9999631]]
_TR_VELO_TO_CAM = [[7.533745e-03, -9.999714e-01, -6.166020e-04, -4.069766e-03],
                   [1.480249e-02, 7.280733e-04, -9.998902e-01, -7.631618e-02],
                   [9.998621e-01, 7.523790e-03, 1.480755e-02, -2.717806e-01]]
_TR_IMU_TO_VELO = [[9.999976e-01, 7.553071e-04, -2.035826e-03, -8.086759e-01],
                   [-7.854027e-04, 9.998898e-01, -1.482298e-02, 3.195559e-01],
                   [2.024406e-03, 1.482454e-02, 9.998881e-01, -7.997231e-01]]

#: Smallest rendered image height in pixels (``--image-scale`` lower bound).
MIN_IMAGE_HEIGHT = 16


def _to4x4(mat: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:mat.shape[0], :mat.shape[1]] = mat
    return out


@dataclass(frozen=True)
class KittiCalib:
    """One sample's KITTI calibration (float64).

    Attributes:
        P0, P1, P2, P3: ``(3, 4)`` rectified projections of cameras 0-3.
        R0_rect: ``(3, 3)`` rectifying rotation of camera 0.
        Tr_velo_to_cam: ``(3, 4)`` Velodyne -> (unrectified) camera 0.
        Tr_imu_to_velo: ``(3, 4)`` IMU -> Velodyne.
        image_hw: ``(H, W)`` of the images rendered through ``P2``.
    """
    P0: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    P3: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray
    Tr_imu_to_velo: np.ndarray
    image_hw: Tuple[int, int]

    @property
    def cam2img(self) -> np.ndarray:
        """``(4, 4)`` ``P2`` padded with ``[0, 0, 0, 1]``."""
        return _to4x4(self.P2)

    @property
    def lidar2cam(self) -> np.ndarray:
        """``(4, 4)`` Velodyne -> rectified camera 0: ``R0_rect @
        Tr_velo_to_cam``."""
        return _to4x4(self.R0_rect) @ _to4x4(self.Tr_velo_to_cam)

    @property
    def camera_center(self) -> np.ndarray:
        """``(3,)`` optical centre of camera 2 in the ``cam`` frame:
        ``-K^-1 p4`` for ``P2 = [K | p4]``."""
        return -np.linalg.solve(self.P2[:, :3], self.P2[:, 3])


def scaled_image_hw(image_scale: float) -> Tuple[int, int]:
    """``(H, W)`` of a KITTI image resized by ``image_scale`` (rounded)."""
    if not (np.isfinite(image_scale) and image_scale > 0):
        raise ValueError(
            f'image_scale: expected a finite number > 0, got {image_scale}')
    height, width = (int(round(n * image_scale)) for n in KITTI_IMAGE_HW)
    if height < MIN_IMAGE_HEIGHT:
        raise ValueError(
            f'image_scale: {image_scale} gives images {height} px high; '
            f'expected at least {MIN_IMAGE_HEIGHT} px (image_scale >= '
            f'{MIN_IMAGE_HEIGHT / KITTI_IMAGE_HW[0]:.3f})')
    return height, width


def kitti_calib(image_scale: float = 1.0) -> KittiCalib:
    """KITTI calibration for images resized by ``image_scale``.

    The projections are left-multiplied by the resize matrix
    ``A = [[sx, 0, (sx - 1) / 2], [0, sy, (sy - 1) / 2], [0, 0, 1]]`` with
    ``sx = W'/W``, ``sy = H'/H`` (exact ratios of the rounded sizes); the
    rotations and the LiDAR extrinsics do not change.

    Args:
        image_scale: image size relative to KITTI's 1242x375 (> 0).

    Returns:
        KittiCalib: the calibration and the image size ``(H', W')``.
    """
    height, width = scaled_image_hw(image_scale)
    sy = height / KITTI_IMAGE_HW[0]
    sx = width / KITTI_IMAGE_HW[1]
    resize = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5],
                       [0.0, 0.0, 1.0]])
    projections = {
        name: resize @ np.asarray(mat, dtype=np.float64)
        for name, mat in _P_RECT.items()
    }
    return KittiCalib(
        R0_rect=np.asarray(_R0_RECT, dtype=np.float64),
        Tr_velo_to_cam=np.asarray(_TR_VELO_TO_CAM, dtype=np.float64),
        Tr_imu_to_velo=np.asarray(_TR_IMU_TO_VELO, dtype=np.float64),
        image_hw=(height, width),
        **projections)
