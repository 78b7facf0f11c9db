"""Procedural albedo of the synthetic scenes' surfaces: the painted
cuboids (cars, people, walls, poles, hedges) and the ground (road with lane
markings, sidewalk, verge), anti-aliased over each pixel's footprint with
the filtered textures of ``texture``.
"""
from dataclasses import dataclass
from typing import Tuple

import numpy as np

from . import scene as sc
from .texture import box_filtered_interval, box_filtered_periodic, fbm

_SEED_MOD = 2**31 - 1


@dataclass
class BoxHits:
    """Ray hits on cuboid faces (``N`` points, local box coordinates).

    ``foot`` is the pixel footprint (metres) along each local axis; ``a, b``
    are the in-face coordinates (``(z, y)``, ``(x, z)``, ``(x, y)`` on faces
    normal to local x, y, z) and ``foot_ab`` the larger of their footprints
    (for noise).
    """
    local: np.ndarray
    half: np.ndarray
    foot: np.ndarray
    axis: np.ndarray
    sign: np.ndarray
    color1: np.ndarray
    color2: np.ndarray
    seed: np.ndarray

    def select(self, mask: np.ndarray) -> 'BoxHits':
        return BoxHits(**{
            name: getattr(self, name)[mask]
            for name in self.__dataclass_fields__
        })

    def face_coords(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(a, b, foot_ab)``."""
        first = np.where(self.axis == 0, 2, 0)
        second = np.where(self.axis == 1, 2, 1)
        rows = np.arange(len(self.axis))
        a, b = self.local[rows, first], self.local[rows, second]
        foot = np.maximum(self.foot[rows, first], self.foot[rows, second])
        return a, b, foot

    def y_at(self, fraction: float) -> np.ndarray:
        """Local y at a fraction of the height from the top (y is down)."""
        return -self.half[:, 1] + 2 * self.half[:, 1] * fraction

    def height(self) -> np.ndarray:
        """Height of the points above the box bottom."""
        return self.half[:, 1] - self.local[:, 1]


def _mix(base: np.ndarray, color, coverage: np.ndarray) -> np.ndarray:
    return base + coverage[:, None] * (np.asarray(color) - base)


def _overlay(base: np.ndarray, coverage: np.ndarray, paint) -> np.ndarray:
    """Blend ``base`` (in place) towards ``paint(indices)``, evaluated only
    where ``coverage > 0``."""
    sel = np.flatnonzero(coverage > 0)
    if len(sel):
        base[sel] += coverage[sel, None] * (paint(sel) - base[sel])
    return base


def _symmetric(x, low, high, foot):
    """Coverage of ``low <= |x| < high`` (anti-aliased)."""
    return box_filtered_interval(x, low, high, foot) + box_filtered_interval(
        x, -high, -low, foot)


def _car_albedo(h: BoxHits) -> np.ndarray:
    a, b, foot = h.face_coords()
    x, y, z = h.local.T
    fx, fy, fz = h.foot.T
    hx, hz = h.half[:, 0], h.half[:, 2]
    side, end = h.axis == 2, h.axis == 0
    out = h.color1 * (0.7 + 0.6 * fbm(a, b, h.seed,
                                      (0.6, 0.25, 0.08), foot))[:, None]
    upper = box_filtered_interval(y, h.y_at(0.05), h.y_at(0.4), fy)
    across = np.where(side, box_filtered_interval(x, -0.75 * hx, 0.75 * hx,
                                                  fx),
                      box_filtered_interval(z, -0.8 * hz, 0.8 * hz, fz))
    out = _overlay(
        out, upper * across * (side | end), lambda i: h.color2[i] *
        (0.6 + 0.8 * fbm(a[i], b[i], h.seed[i] + 1,
                         (0.5, 0.15), foot[i]))[:, None])
    tyre = side * box_filtered_interval(y, h.y_at(0.68), h.y_at(1.01),
                                        fy) * _symmetric(
                                            x, 0.5 * hx, 0.85 * hx, fx)
    out = _mix(out, (0.06, 0.06, 0.06), tyre)
    bumper = (h.axis != 1) * box_filtered_interval(y, h.y_at(0.88),
                                                   h.y_at(1.01), fy)
    out = out * (1 - 0.6 * bumper)[:, None]
    light = end * box_filtered_interval(y, h.y_at(0.5), h.y_at(0.62),
                                        fy) * _symmetric(
                                            z, 0.55 * hz, 0.85 * hz, fz)
    out = _mix(out, (0.95, 0.95, 0.85), light * (h.sign > 0))
    return _mix(out, (0.8, 0.05, 0.05), light * (h.sign < 0))


def _person_albedo(h: BoxHits, cyclist: bool) -> np.ndarray:
    a, b, foot = h.face_coords()
    y, fy = h.local[:, 1], h.foot[:, 1]
    fine = 0.6 + 0.8 * fbm(a, b, h.seed, (0.3, 0.1, 0.04), foot)[:, None]
    head_color = (0.9, 0.85, 0.2) if cyclist else (0.55, 0.4, 0.3)
    head_end = 0.13 if cyclist else 0.14
    upper = box_filtered_interval(y, h.y_at(-0.01), h.y_at(0.5), fy)
    out = _mix(h.color2 * fine, 0, upper) + upper[:, None] * h.color1 * fine
    if cyclist:
        bike = box_filtered_interval(y, h.y_at(0.5), h.y_at(1.01), fy)
        out = _mix(out, 0, bike) + bike[:, None] * (0.12 + 0.25 *
                                                    (fine - 0.6) / 0.8)
        frame = box_filtered_interval(y, h.y_at(0.62), h.y_at(0.66), fy)
        out = _mix(out, 0, frame) + frame[:, None] * h.color1
    head = np.maximum(
        box_filtered_interval(y, h.y_at(-0.01), h.y_at(head_end), fy),
        h.axis == 1)
    return _mix(out, 0, head) + head[:, None] * np.asarray(head_color) * fine


def _wall_albedo(h: BoxHits) -> np.ndarray:
    a, b, foot = h.face_coords()
    rows = np.arange(len(a))
    foot_a = h.foot[rows, np.where(h.axis == 0, 2, 0)]
    height, foot_h = h.height(), h.foot[:, 1]
    out = h.color1 * (0.65 + 0.7 * fbm(a, b, h.seed,
                                       (2.0, 0.7, 0.25, 0.08), foot))[:, None]
    window = (h.axis != 1) * box_filtered_periodic(
        a, 2.6, 0.65, 1.95, foot_a) * box_filtered_periodic(
            height, 3.0, 0.9, 2.25, foot_h) * box_filtered_interval(
                height, 1.0, np.inf, foot_h)
    return _overlay(
        out, window, lambda i: h.color2[i] *
        (0.6 + 0.8 * fbm(a[i], b[i], h.seed[i] + 1,
                         (1.0, 0.3), foot[i]))[:, None])


def _pole_albedo(h: BoxHits) -> np.ndarray:
    a, b, foot = h.face_coords()
    out = h.color1 * (0.7 + 0.6 * fbm(a, b, h.seed,
                                      (0.5, 0.15, 0.05), foot))[:, None]
    band = box_filtered_interval(h.height(), 2.0, 2.3, h.foot[:, 1])
    return out + band[:, None] * (h.color2 - out)


def _hedge_albedo(h: BoxHits) -> np.ndarray:
    a, b, foot = h.face_coords()
    return h.color1 * (0.4 + 1.2 * fbm(a, b, h.seed,
                                       (0.4, 0.15, 0.05), foot))[:, None]


_PAINTERS = {
    sc.MAT_CAR: _car_albedo,
    sc.MAT_PEDESTRIAN: lambda h: _person_albedo(h, cyclist=False),
    sc.MAT_CYCLIST: lambda h: _person_albedo(h, cyclist=True),
    sc.MAT_WALL: _wall_albedo,
    sc.MAT_POLE: _pole_albedo,
    sc.MAT_HEDGE: _hedge_albedo,
}


def box_albedo(material: np.ndarray, hits: BoxHits) -> np.ndarray:
    """Albedo of hit points on cuboids.

    Args:
        material: ``(N,)`` sorted material codes (``scene.MAT_*``) of the
            boxes hit.
        hits: the ``N`` hits, in the order of ``material``; their seeds are
            replaced by per-face seeds.

    Returns:
        ``(N, 3)`` albedo in linear RGB.
    """
    hits.seed = (hits.seed * 8 + 2 * hits.axis + (hits.sign > 0)) % _SEED_MOD
    out = np.zeros((len(material), 3))
    for code, painter in _PAINTERS.items():
        lo, hi = np.searchsorted(material, [code, code + 1])
        if hi > lo:
            out[lo:hi] = painter(hits.select(slice(lo, hi)))
    return out


def _road_albedo(scene: sc.Scene, x, z, foot_x, foot_z, foot):
    drive_left, drive_right = scene.drive_edges
    asphalt = 0.36 * (0.55 + 0.9 * fbm(x, z, scene.ground_seed,
                                       (3.0, 1.0, 0.35, 0.12, 0.05), foot))
    out = asphalt[:, None] * np.array([0.97, 1.0, 1.04])
    parking = 1 - box_filtered_interval(x, drive_left, drive_right, foot_x)
    out = out * (1 - 0.15 * parking)[:, None]
    half_line = 0.075
    dashed = box_filtered_periodic(
        x - sc.LANE_WIDTH / 2 + half_line, sc.LANE_WIDTH, 0.0, 2 * half_line,
        foot_x) * box_filtered_interval(x, drive_left + 0.3, drive_right - 0.3,
                                        foot_x) * box_filtered_periodic(
                                            z, 9.0, 0.0, 3.0, foot_z)
    edge_line = sum(
        box_filtered_interval(x, c - half_line, c + half_line, foot_x)
        for c in (drive_left + 0.2, drive_right - 0.2))
    return _mix(out, 0.85, np.clip(dashed + edge_line, 0, 1))


def _sidewalk_albedo(scene: sc.Scene, x, z, foot_x, foot_z, foot):
    left, right = scene.road_edges
    outer_left, outer_right = scene.sidewalk_edges
    verge = 1 - box_filtered_interval(x, outer_left, outer_right, foot_x)
    out = np.zeros((len(x), 3))
    paved = np.flatnonzero(verge < 1)
    xp, zp, fxp, fzp = x[paved], z[paved], foot_x[paved], foot_z[paved]
    paving = np.array([0.60, 0.57, 0.52]) * (
        0.65 + 0.7 * fbm(xp, zp, scene.ground_seed + 1,
                         (1.0, 0.3, 0.1, 0.04), foot[paved]))[:, None]
    grout = 1 - (1 - box_filtered_periodic(xp, 0.6, 0.0, 0.04, fxp)) * (
        1 - box_filtered_periodic(zp, 0.6, 0.0, 0.04, fzp))
    paving = paving * (1 - 0.2 * grout)[:, None]
    curb = box_filtered_interval(xp, left - 0.15, left, fxp) + (
        box_filtered_interval(xp, right, right + 0.15, fxp))
    out[paved] = _mix(paving, (0.7, 0.7, 0.68), curb)
    return _overlay(
        out, verge, lambda i: np.array([0.42, 0.40, 0.28]) *
        (0.5 + fbm(x[i], z[i], scene.ground_seed + 2,
                   (2.0, 0.6, 0.2, 0.07), foot[i]))[:, None])


def ground_albedo(scene: sc.Scene, points: np.ndarray, foot_x: np.ndarray,
                  foot_z: np.ndarray) -> np.ndarray:
    """Albedo of ground points. Road, sidewalk and verge are each evaluated
    only where they are seen.

    Args:
        scene: the scene (road layout and ground seed).
        points: ``(N, 3)`` ground points in the scene frame.
        foot_x: ``(N,)`` pixel footprints (metres) along the road's lateral
            axis.
        foot_z: ``(N,)`` pixel footprints along its longitudinal axis.

    Returns:
        ``(N, 3)`` albedo in linear RGB.
    """
    road = points @ sc.rot_y(scene.road_yaw)
    x, z = road[:, 0], road[:, 2]
    foot = np.maximum(foot_x, foot_z)
    walk = 1 - box_filtered_interval(x, *scene.road_edges, foot_x)
    out = np.zeros((len(x), 3))
    on_road = np.flatnonzero(walk < 1)
    out[on_road] = _road_albedo(scene, x[on_road], z[on_road], foot_x[on_road],
                                foot_z[on_road], foot[on_road])
    return _overlay(
        out, walk, lambda i: _sidewalk_albedo(scene, x[i], z[i], foot_x[i],
                                              foot_z[i], foot[i]))
