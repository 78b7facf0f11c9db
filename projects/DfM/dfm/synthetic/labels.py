"""KITTI labels and LiDAR scans from a rendered current frame."""
from dataclasses import dataclass
from typing import List, Tuple

import numpy as np

from .calib import KittiCalib
from .render import FrameRender, project_box_extents
from .scene import Scene, wrap_angle

#: Occlusion levels: 0 when more than this fraction of the object's pixels
#: (inside the image) is visible, 1 above ``PARTLY_OCCLUDED``, else 2.
FULLY_VISIBLE = 0.8
PARTLY_OCCLUDED = 0.4
#: Visible objects below either threshold are written as ``DontCare``.
MIN_VISIBLE_PIXELS = 10
MIN_VISIBLE_FRACTION = 0.1

#: HDL-64E beam elevations (degrees) and the azimuth step of a scan.
LIDAR_ELEVATIONS_DEG = np.linspace(2.0, -24.8, 64)
LIDAR_AZIMUTH_STEP_DEG = 0.16
LIDAR_MAX_DEPTH = 80.0


@dataclass
class KittiObjectLabel:
    """One line of a KITTI ``label_2`` file.

    Attributes:
        type: class name (``Car``, ``Pedestrian``, ``Cyclist``,
            ``DontCare``).
        truncated: fraction of the projected 3D box outside the image.
        occluded: 0 fully visible, 1 partly, 2 largely occluded.
        alpha: observation angle ``rotation_y - arctan2(x, z)``.
        bbox: ``(4,)`` ``x1, y1, x2, y2`` of the visible pixels.
        dimensions: ``(3,)`` ``h, w, l`` in metres.
        location: ``(3,)`` bottom centre in the ``cam`` frame.
        rotation_y: yaw about the camera y axis.
    """
    type: str
    truncated: float
    occluded: int
    alpha: float
    bbox: np.ndarray
    dimensions: np.ndarray
    location: np.ndarray
    rotation_y: float

    def to_line(self) -> str:
        """The label in KITTI's text format (2 decimals)."""
        values = [
            self.truncated, self.occluded, self.alpha, *self.bbox,
            *self.dimensions, *self.location, self.rotation_y
        ]
        fields = [f'{v:.2f}' for v in values]
        fields[1] = str(int(self.occluded))
        return ' '.join([self.type] + fields)

    @classmethod
    def dont_care(cls, bbox: np.ndarray) -> 'KittiObjectLabel':
        """A ``DontCare`` region."""
        return cls('DontCare', -1.0, -1, -10.0, np.asarray(bbox, float),
                   np.full(3, -1.0), np.full(3, -1000.0), -10.0)


def make_labels(
        scene: Scene,
        render: FrameRender) -> Tuple[List[KittiObjectLabel], List[int]]:
    """Labels of the objects visible in the current frame.

    The 2D box spans the object's visible pixels (each pixel ``[u - 0.5,
    u + 0.5]``, clipped to ``[0, W - 1] x [0, H - 1]`` as KITTI's boxes);
    truncation is the fraction of the projected (near-clipped) 3D box
    outside the image; occlusion comes from the visible fraction of the
    pixels the object would cover alone. Invisible objects get no label.

    Args:
        scene: the scene.
        render: its current frame (``render_frame(scene, 0)``).

    Returns:
        tuple: labels, and for each the index of its object in
        ``scene.objects``.
    """
    height, width = render.surface_id.shape
    num = len(scene.objects)
    if num == 0:
        return [], []
    counts = np.bincount(
        render.surface_id.ravel() + 1, minlength=num + 2)[2:num + 2]
    # The scene frame is the current cam frame.
    extents = project_box_extents(
        scene.object_boxes(0).corners(), scene.calib.cam2img)
    labels, owners = [], []
    for i in np.flatnonzero(counts):
        obj = scene.objects[i]
        rows, cols = np.nonzero(render.surface_id == i + 1)
        bbox = np.array([
            max(cols.min() - 0.5, 0.0),
            max(rows.min() - 0.5, 0.0),
            min(cols.max() + 0.5, width - 1.0),
            min(rows.max() + 0.5, height - 1.0)
        ])
        visible = counts[i] / max(render.box_pixels[i], 1)
        owners.append(int(i))
        if counts[i] < MIN_VISIBLE_PIXELS or visible < MIN_VISIBLE_FRACTION:
            labels.append(KittiObjectLabel.dont_care(bbox))
            continue
        u0, v0, u1, v1 = extents[i]
        full_area = max((u1 - u0) * (v1 - v0), 1e-9)
        inside = (
            max(min(u1, width - 0.5) - max(u0, -0.5), 0.0) *
            max(min(v1, height - 0.5) - max(v0, -0.5), 0.0))
        truncated = float(np.clip(1.0 - inside / full_area, 0.0, 1.0))
        occluded = 0 if visible > FULLY_VISIBLE else (
            1 if visible > PARTLY_OCCLUDED else 2)
        x, _, z = obj.location
        labels.append(
            KittiObjectLabel(
                type=obj.cls_name,
                truncated=truncated,
                occluded=occluded,
                alpha=float(wrap_angle(obj.rotation_y - np.arctan2(x, z))),
                bbox=bbox,
                dimensions=np.asarray(obj.dims_hwl, dtype=float),
                location=np.asarray(obj.location, dtype=float),
                rotation_y=obj.rotation_y))
    return labels, owners


def lidar_scan_pixels(calib: KittiCalib) -> np.ndarray:
    """``(N, 2)`` int pixels ``(u, v)`` sampled by the synthetic LiDAR: the
    image rows of a 64-beam scan's elevations and every column step of its
    azimuth resolution."""
    height, width = calib.image_hw
    cam2img = calib.cam2img
    rows = np.round(cam2img[1, 2] - cam2img[1, 1] *
                    np.tan(np.deg2rad(LIDAR_ELEVATIONS_DEG))).astype(int)
    rows = np.unique(rows[(rows >= 0) & (rows < height)])
    step = max(
        1,
        int(round(cam2img[0, 0] * np.tan(np.deg2rad(LIDAR_AZIMUTH_STEP_DEG)))))
    cols = np.arange(0, width, step)
    uu, vv = np.meshgrid(cols, rows)
    return np.stack([uu.ravel(), vv.ravel()], -1)


def sample_lidar(calib: KittiCalib,
                 render: FrameRender) -> Tuple[np.ndarray, np.ndarray]:
    """LiDAR points from the rendered depth of the current frame.

    Scan pixels with a surface closer than ``LIDAR_MAX_DEPTH`` are
    back-projected through ``P2`` (``X = C + d K^-1 (u, v, 1)``) and mapped
    to the Velodyne frame with ``inv(R0_rect @ Tr_velo_to_cam)``.

    Args:
        calib: the calibration.
        render: the current frame.

    Returns:
        tuple: ``(N, 4)`` float32 ``x, y, z, reflectance`` (Velodyne frame)
        and ``(N, 2)`` int pixels ``(u, v)`` they were sampled at.
    """
    pixels = lidar_scan_pixels(calib)
    depth = render.depth[pixels[:, 1], pixels[:, 0]]
    keep = (depth > 0) & (depth <= LIDAR_MAX_DEPTH)
    pixels, depth = pixels[keep], depth[keep]
    cam2img = calib.cam2img
    hom = np.concatenate(
        [pixels.astype(np.float64),
         np.ones((len(pixels), 1))], 1)
    rays = hom @ np.linalg.inv(cam2img[:3, :3]).T
    cam = calib.camera_center + depth[:, None] * rays
    cam2lidar = np.linalg.inv(calib.lidar2cam)
    velo = cam @ cam2lidar[:3, :3].T + cam2lidar[:3, 3]
    refl = render.reflectance[pixels[:, 1], pixels[:, 0]]
    points = np.concatenate([velo, refl[:, None]], 1).astype(np.float32)
    return points, pixels
