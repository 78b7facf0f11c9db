"""Random street scenes: the layout of road, sidewalks and clutter, KITTI
objects without collisions, and the ego trajectory, drawn into the records
of :mod:`.scene` (its scene frame and conventions).
"""
from dataclasses import dataclass
from typing import List, Tuple

import numpy as np

from .calib import KittiCalib
from .scene import (CLASS_NAMES, LANE_WIDTH, MAT_HEDGE, MAT_POLE, MAT_WALL,
                    BoxArrays, Scene, SceneObject, rot_y, wrap_angle)

#: Mean and standard deviation of ``(h, w, l)`` in metres (KITTI statistics).
CLASS_SIZE_STATS = {
    'Car': ((1.53, 0.10), (1.63, 0.08), (3.88, 0.35)),
    'Pedestrian': ((1.76, 0.10), (0.66, 0.10), (0.84, 0.15)),
    'Cyclist': ((1.74, 0.08), (0.60, 0.08), (1.76, 0.15)),
}
_CLASS_PROBS = (0.6, 0.25, 0.15)
#: Range of speeds (metres per frame) of moving objects.
_CLASS_SPEED = {
    'Car': (0.3, 1.5),
    'Pedestrian': (0.05, 0.2),
    'Cyclist': (0.2, 0.7)
}

_CAR_COLORS = ((0.85, 0.85, 0.85), (0.08, 0.08, 0.09), (0.55, 0.56, 0.58),
               (0.32, 0.33, 0.35), (0.60, 0.08, 0.07), (0.10, 0.18, 0.45),
               (0.12, 0.30, 0.15), (0.70, 0.62, 0.45), (0.75, 0.60, 0.10))
_TROUSER_COLORS = ((0.10, 0.12, 0.25), (0.08, 0.08, 0.08), (0.35, 0.35, 0.38),
                   (0.45, 0.35, 0.25))
_WALL_COLORS = ((0.72, 0.66, 0.55), (0.55, 0.25, 0.20), (0.80, 0.80, 0.78),
                (0.50, 0.50, 0.52), (0.65, 0.55, 0.35))
_GLASS_COLOR = (0.16, 0.19, 0.24)

_TAN_HALF_FOV = 609.5593 / 721.5377
_SEED_LIMIT = 2**30


def _rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class SceneConfig:
    """Random scene parameters.

    Attributes:
        static_camera_fraction: probability that a sequence has a static
            camera (identity motion between all frames).
        moving_object_fraction: probability that an object moves.
        late_start_fraction: probability that the drive starts fewer than 3
            frames before the current one (then 0, 1 or 2 preceding frames).
        max_object_depth: objects are placed at depths in
            ``[3, max_object_depth]`` m. KITTI's difficulty levels count
            boxes by pixel height (40/25 px), so reduced-scale trees keep
            their objects closer to stay evaluable.
    """
    static_camera_fraction: float = 0.1
    moving_object_fraction: float = 0.3
    late_start_fraction: float = 0.05
    max_object_depth: float = 60.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.max_object_depth)
                and self.max_object_depth > 5.0):
            raise ValueError('max_object_depth: expected a depth > 5 m, got '
                             f'{self.max_object_depth}')
        for name in ('static_camera_fraction', 'moving_object_fraction',
                     'late_start_fraction'):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0.0 <= value <= 1.0):
                raise ValueError(
                    f'{name}: expected a fraction in [0, 1], got {value}')


def _rects_overlap(rect_a: np.ndarray, yaw_a: float, rect_b: np.ndarray,
                   yaw_b: float, margin: float) -> bool:
    """Separating-axis test of two BEV rectangles ``(x, z, length, width)``
    (length along the heading ``(cos yaw, -sin yaw)`` in ``(x, z)``)."""
    reach = (np.hypot(rect_a[2], rect_a[3]) + np.hypot(rect_b[2], rect_b[3]) +
             2 * margin) / 2
    if np.hypot(*(rect_a[:2] - rect_b[:2])) > reach:
        return False

    def axes_and_corners(rect, yaw):
        ax_l = np.array([np.cos(yaw), -np.sin(yaw)])
        ax_w = np.array([np.sin(yaw), np.cos(yaw)])
        hl, hw = rect[2] / 2 + margin / 2, rect[3] / 2 + margin / 2
        corners = np.array([
            rect[:2] + sl * hl * ax_l + sw * hw * ax_w for sl in (-1, 1)
            for sw in (-1, 1)
        ])
        return (ax_l, ax_w), corners

    axes_a, corners_a = axes_and_corners(rect_a, yaw_a)
    axes_b, corners_b = axes_and_corners(rect_b, yaw_b)
    for axis in axes_a + axes_b:
        pa, pb = corners_a @ axis, corners_b @ axis
        if pa.max() < pb.min() or pb.max() < pa.min():
            return False
    return True


def _sample_trajectory(rng: np.random.Generator, num_back: int,
                       num_forward: int, static: bool) -> np.ndarray:
    """``(num_back + 1 + num_forward, 4, 4)`` cam2scene poses; the current
    frame (index ``num_back``) is the identity."""
    num = num_back + 1 + num_forward
    poses = np.tile(np.eye(4), (num, 1, 1))
    if static:
        return poses
    speed = rng.uniform(0.5, 1.5)
    yaw_rate = np.deg2rad(2.5) * rng.choice([-1, 1]) * rng.uniform()**2
    for direction, count in ((-1, num_back), (1, num_forward)):
        heading, position = 0.0, np.zeros(3)
        for step in range(1, count + 1):
            step_yaw = yaw_rate + np.deg2rad(0.2) * rng.standard_normal()
            mid = heading + direction * step_yaw / 2
            heading += direction * step_yaw
            step_len = speed * rng.uniform(0.97, 1.03)
            position = position + direction * step_len * np.array(
                [np.sin(mid), 0.0, np.cos(mid)])
            pitch = np.deg2rad(
                np.clip(0.25 * rng.standard_normal(), -.75, .75))
            roll = np.deg2rad(np.clip(0.1 * rng.standard_normal(), -.3, .3))
            height = np.clip(0.01 * rng.standard_normal(), -0.03, 0.03)
            index = num_back + direction * step
            poses[
                index, :3, :3] = rot_y(heading) @ _rot_x(pitch) @ _rot_z(roll)
            poses[index, :3, 3] = position + [0.0, height, 0.0]
    return poses


def _ego_rect(cam2scene: np.ndarray) -> Tuple[np.ndarray, float]:
    """BEV footprint of the ego car (camera 1.1 m behind its front)."""
    forward = cam2scene[:3, 2]
    yaw = np.arctan2(forward[0], forward[2]) - np.pi / 2
    heading = np.array([np.cos(yaw), -np.sin(yaw)])
    center = cam2scene[[0, 2], 3] - 1.2 * heading
    return np.array([center[0], center[1], 4.6, 2.0]), yaw


class _Layout:
    """Road geometry in the road frame (``x_r`` lateral, ``z_r`` along)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.lanes_left = int(rng.integers(0, 3))
        self.lanes_right = int(rng.integers(0, 2))
        self.parking = (rng.uniform() < 0.6, rng.uniform() < 0.6)
        left = -LANE_WIDTH / 2 - LANE_WIDTH * self.lanes_left
        right = LANE_WIDTH / 2 + LANE_WIDTH * self.lanes_right
        self.drive_edges = (left, right)
        self.edges = (left - 2.2 * self.parking[0],
                      right + 2.2 * self.parking[1])
        self.sidewalk = (rng.uniform(1.5, 4.0), rng.uniform(1.5, 4.0))

    def side_edge(self, side: int) -> float:
        return self.edges[0] if side < 0 else self.edges[1]

    def sidewalk_width(self, side: int) -> float:
        return self.sidewalk[0] if side < 0 else self.sidewalk[1]


def _color(rng: np.random.Generator, palette) -> np.ndarray:
    base = np.asarray(palette[int(rng.integers(len(palette)))])
    return np.clip(base * rng.uniform(0.85, 1.15, 3), 0.0, 1.0)


def _sample_object_pose(rng: np.random.Generator, layout: _Layout,
                        cls_name: str,
                        max_depth: float) -> Tuple[float, float, float]:
    """Road-frame ``(x_r, z_r, ry_r)`` of a new object."""
    z = 3.0 + (max_depth - 3.0) * rng.uniform()**1.4
    along = -np.pi / 2  # heading +z_r
    if rng.uniform() < 0.12:  # at the image border (truncated)
        x = rng.choice([-1, 1]) * z * _TAN_HALF_FOV * rng.uniform(0.85, 1.25)
        return x, z, along + np.pi * (rng.uniform() < 0.5)
    if cls_name == 'Car':
        parked = [s for s, p in zip((-1, 1), layout.parking) if p]
        if parked and rng.uniform() < 0.35:
            side = parked[int(rng.integers(len(parked)))]
            x = layout.side_edge(side) - side * (1.1 + rng.normal(0, 0.1))
            ry = along + np.pi * (rng.uniform() < 0.3) + rng.normal(0, 0.05)
        else:
            lane = int(
                rng.integers(-layout.lanes_left, layout.lanes_right + 1))
            x = lane * LANE_WIDTH + rng.normal(0, 0.3)
            ry = along + np.pi * (lane < 0) + rng.normal(0, 0.08)
        if rng.uniform() < 0.15:
            ry = rng.uniform(-np.pi, np.pi)
        return x, z, ry
    side = int(rng.choice([-1, 1]))
    if cls_name == 'Pedestrian':
        if rng.uniform() < 0.3:  # crossing the road
            x = rng.uniform(*layout.drive_edges)
            return x, z, rng.choice([0.0, np.pi]) + rng.normal(0, 0.3)
        x = layout.side_edge(side) + side * rng.uniform(
            0.4,
            layout.sidewalk_width(side) - 0.4)
        return x, z, rng.uniform(-np.pi, np.pi)
    x = layout.side_edge(side) - side * rng.uniform(0.4, 1.2)
    if rng.uniform() < 0.3:
        x = layout.side_edge(side) + side * 0.6
    return x, z, along + np.pi * (side < 0) + rng.normal(0, 0.1)


def _collides(obj: SceneObject, objects: List[SceneObject],
              obstacles: List[Tuple[np.ndarray, float]],
              ego: List[List[Tuple[np.ndarray,
                                   float]]], frame_offsets: range) -> bool:
    """Whether ``obj`` overlaps (0.3 m margin) another object, an obstacle
    or the ego car in any rendered frame."""
    for k in frame_offsets:
        rect = obj.footprint_at(k)
        if any(_rects_overlap(*rect, *e, 0.3) for e in ego[k]):
            return True
        if (k == 0 or obj.moving) and any(
                _rects_overlap(*rect, *o, 0.3) for o in obstacles):
            return True
        if any(
                _rects_overlap(*rect, *other.footprint_at(k), 0.3)
                for other in objects if k == 0 or other.moving or obj.moving):
            return True
    return False


def _sample_objects(rng: np.random.Generator, layout: _Layout,
                    road_rot: np.ndarray, road_yaw: float, cam_height: float,
                    moving_fraction: float, max_depth: float,
                    frame_offsets: range, obstacles: List[Tuple[np.ndarray,
                                                                float]],
                    ego: List[List[Tuple[np.ndarray, float]]],
                    seed_base: int) -> List[SceneObject]:
    objects: List[SceneObject] = []
    num = int(rng.integers(3, 13))
    for _ in range(num):
        cls_name = CLASS_NAMES[int(rng.choice(3, p=_CLASS_PROBS))]
        stats = CLASS_SIZE_STATS[cls_name]
        dims = np.round([
            mean + std * np.clip(rng.standard_normal(), -2.5, 2.5)
            for mean, std in stats
        ], 2)
        speed = (
            float(rng.uniform(*_CLASS_SPEED[cls_name]))
            if rng.uniform() < moving_fraction else 0.0)
        if cls_name == 'Car':
            colors = (_color(rng, _CAR_COLORS), np.asarray(_GLASS_COLOR))
        else:
            colors = (np.clip(rng.uniform(0.1, 0.9, 3), 0,
                              1), _color(rng, _TROUSER_COLORS))
        for _try in range(30):
            x_r, z_r, ry_r = _sample_object_pose(rng, layout, cls_name,
                                                 max_depth)
            loc = road_rot @ np.array([x_r, 0.0, z_r])
            obj = SceneObject(
                cls_name=cls_name,
                dims_hwl=dims,
                location=np.array(
                    [round(loc[0], 2), cam_height,
                     round(loc[2], 2)]),
                rotation_y=float(
                    np.round(wrap_angle(ry_r + road_yaw), 2).clip(-3.14,
                                                                  3.14)),
                speed=speed,
                color1=colors[0],
                color2=colors[1],
                seed=seed_base + len(objects))
            if obj.location[2] < 2.5:
                continue
            if not _collides(obj, objects, obstacles, ego, frame_offsets):
                objects.append(obj)
                break
    return objects


def _boxes_from_rects(rects: List[Tuple[float, float, float, float, float,
                                        float]], road_rot: np.ndarray,
                      road_yaw: float, cam_height: float, material: np.ndarray,
                      colors: Tuple[np.ndarray, np.ndarray],
                      seeds: np.ndarray) -> BoxArrays:
    """Boxes from road-frame ``(x_r, z_r, length_z, width_x, height, dyaw)``
    (length along the road)."""
    arr = np.asarray(rects, dtype=np.float64).reshape(-1, 6)
    centers_r = np.stack([arr[:, 0], cam_height - arr[:, 4] / 2, arr[:, 1]],
                         -1)
    return BoxArrays(
        centers=centers_r @ road_rot.T,
        half=np.stack([arr[:, 3] / 2, arr[:, 4] / 2, arr[:, 2] / 2], -1),
        yaw=road_yaw + arr[:, 5],
        material=material,
        color1=colors[0],
        color2=colors[1],
        seed=seeds)


def _sample_clutter(rng: np.random.Generator, layout: _Layout,
                    road_rot: np.ndarray, road_yaw: float, cam_height: float,
                    ego: List[List[Tuple[np.ndarray, float]]],
                    seed_base: int) -> BoxArrays:
    rects, materials, colors1, colors2 = [], [], [], []
    for side in (-1, 1):
        hedge = rng.uniform() < 0.2
        front = abs(layout.side_edge(side)) + layout.sidewalk_width(side)
        z = -40.0
        while z < 160.0:
            length = rng.uniform(6.0, 30.0)
            if rng.uniform() > 0.25:
                setback = front + rng.uniform(0.0, 2.5)
                if hedge:
                    thick, height = rng.uniform(0.6,
                                                1.5), rng.uniform(1.0, 2.0)
                else:
                    thick, height = rng.uniform(0.3,
                                                12.0), rng.uniform(2.5, 14.0)
                rects.append((side * (setback + thick / 2), z + length / 2,
                              length, thick, height, rng.normal(0, 0.02)))
                materials.append(MAT_HEDGE if hedge else MAT_WALL)
                colors1.append(
                    np.clip([0.2, 0.38, 0.15] * rng.uniform(0.8, 1.2, 3), 0, 1
                            ) if hedge else _color(rng, _WALL_COLORS))
                colors2.append(np.asarray(_GLASS_COLOR))
            z += length + rng.uniform(0.0, 8.0) * (rng.uniform() < 0.4)
    if rng.uniform() < 0.5:  # a building closing the street
        z_far = rng.uniform(70.0, 150.0)
        rects.append((0.0, z_far + 6.0, 12.0, 120.0, rng.uniform(8.0, 25.0),
                      rng.normal(0, 0.05)))
        materials.append(MAT_WALL)
        colors1.append(_color(rng, _WALL_COLORS))
        colors2.append(np.asarray(_GLASS_COLOR))
    for _ in range(int(rng.integers(0, 9))):
        side = int(rng.choice([-1, 1]))
        size = rng.uniform(0.12, 0.3)
        x = side * (abs(layout.side_edge(side)) + rng.uniform(0.3, 0.8))
        rect = (x, rng.uniform(-10.0, 80.0), size, size, rng.uniform(3.0,
                                                                     8.0), 0.0)
        bev = np.array([rect[0], rect[1], rect[3], rect[2]])
        bev[:2] = (road_rot @ np.array([bev[0], 0.0, bev[1]]))[[0, 2]]
        if any(
                _rects_overlap(bev, road_yaw - np.pi / 2, *e, 0.5)
                for frames in ego for e in frames):
            continue
        rects.append(rect)
        materials.append(MAT_POLE)
        colors1.append(_color(rng, ((0.45, 0.46, 0.48), (0.25, 0.3, 0.25))))
        colors2.append(np.asarray((0.8, 0.8, 0.8)))
    return _boxes_from_rects(rects, road_rot, road_yaw, cam_height,
                             np.asarray(materials, dtype=np.int64),
                             (np.asarray(colors1).reshape(
                                 -1, 3), np.asarray(colors2).reshape(-1, 3)),
                             seed_base + np.arange(len(rects), dtype=np.int64))


def clutter_obstacles(clutter: BoxArrays) -> List[Tuple[np.ndarray, float]]:
    """BEV rectangles ``((x, z, length, width), yaw)`` of cuboids (length
    along the local x axis)."""
    return [(np.array([c[0], c[2], 2 * h[0], 2 * h[2]]), float(y))
            for c, h, y in zip(clutter.centers, clutter.half, clutter.yaw)]


def sample_scene(rng: np.random.Generator, calib: KittiCalib,
                 config: SceneConfig) -> Scene:
    """Draw a scene, its objects and an ego trajectory.

    The drive has ``num_lead + num_prev + 1 + num_trail`` raw frames; the
    current frame has ``num_prev`` (3, or 0-2 for a late start) preceding
    frames with images, ``num_lead`` (0-4, only when ``num_prev`` is 3)
    earlier frames with poses only, and ``num_trail`` (0-3) later frames.

    Args:
        rng: the sample's random generator.
        calib: calibration of the rendered images.
        config: scene fractions.

    Returns:
        Scene: in the current ``cam`` frame.
    """
    late = rng.uniform() < config.late_start_fraction
    num_prev = int(rng.integers(0, 3)) if late else 3
    num_lead = 0 if late else int(rng.integers(0, 5))
    num_trail = int(rng.integers(0, 4))
    static = bool(rng.uniform() < config.static_camera_fraction)
    cam2scene = _sample_trajectory(rng, num_lead + num_prev, num_trail, static)
    current = num_lead + num_prev
    frame_offsets = range(num_prev + 1)
    ego = [[_ego_rect(cam2scene[current - k])] for k in frame_offsets]

    cam_height = round(float(rng.uniform(1.60, 1.70)), 2)
    road_yaw = float(np.deg2rad(rng.uniform(-5.0, 5.0)))
    road_rot = rot_y(road_yaw)
    layout = _Layout(rng)
    seed_base = int(rng.integers(0, _SEED_LIMIT - 1000))
    clutter = _sample_clutter(rng, layout, road_rot, road_yaw, cam_height, ego,
                              seed_base + 100)
    objects = _sample_objects(rng, layout, road_rot, road_yaw, cam_height,
                              config.moving_object_fraction,
                              config.max_object_depth, frame_offsets,
                              clutter_obstacles(clutter), ego, seed_base + 1)
    elevation = np.deg2rad(rng.uniform(25.0, 70.0))
    azimuth = rng.uniform(0.0, 2 * np.pi)
    sun_dir = np.array([
        np.cos(elevation) * np.sin(azimuth), -np.sin(elevation),
        np.cos(elevation) * np.cos(azimuth)
    ])
    return Scene(
        calib=calib,
        cam_height=cam_height,
        road_yaw=road_yaw,
        road_edges=layout.edges,
        drive_edges=layout.drive_edges,
        sidewalk_edges=(layout.edges[0] - layout.sidewalk[0],
                        layout.edges[1] + layout.sidewalk[1]),
        sun_dir=sun_dir,
        ground_seed=seed_base,
        objects=objects,
        clutter=clutter,
        cam2scene=cam2scene,
        current_frame=current,
        num_prev=num_prev,
        static_camera=static)
