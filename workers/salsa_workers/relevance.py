"""Which detected pedestrians bear on the robot's next moves.

A person is kept if its box is neither too small nor too large a share of the image, its
ground contact (the bottom centre of the box) is inside the image (a head cut off at the top
is normal for a person close to a low robot), and that contact point, back-projected onto the
ground plane through the robot profile's camera model, lies within `max_path_distance_m` of
the polyline from the robot's origin through the frame's 8 recorded waypoints. Every
rejected detection keeps its reason; every kept one its distance to the path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera: intrinsics in pixels; mount of the camera body (x forward along the
    optical axis, y left, z up) in base_link as translation (m) and roll, pitch, yaw (rad);
    base_link's height above the ground plane (m). The same model as salsa's robot profiles
    (`salsa config`)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    mount_xyz: tuple[float, float, float]
    mount_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_height_m: float = 0.0

    @classmethod
    def from_profile(cls, profile: dict) -> CameraModel:
        c = profile["camera"]
        return cls(c["width"], c["height"], c["fx"], c["fy"], c["cx"], c["cy"], tuple(c["mount"]["xyz"]),
                   tuple(c["mount"].get("rpy", (0.0, 0.0, 0.0))), profile["base_height_m"])

    def rotation(self) -> np.ndarray:
        """Camera body -> base_link rotation (ZYX: yaw, pitch, roll)."""
        r, p, y = self.mount_rpy
        cr, sr, cp, sp, cy_, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
        return np.array([
            [cy_ * cp, cy_ * sp * sr - sy * cr, cy_ * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy_ * cr, sy * sp * cr - cy_ * sr],
            [-sp, cp * sr, cp * cr],
        ])

    def project(self, p_base: np.ndarray) -> tuple[float, float] | None:
        """Pixel (u, v) of a point in base_link (z from base_link), None behind the camera."""
        pc = self.rotation().T @ (np.asarray(p_base, float) - np.asarray(self.mount_xyz))
        if pc[0] <= 1e-6:
            return None
        return self.cx - self.fx * pc[1] / pc[0], self.cy - self.fy * pc[2] / pc[0]

    def ground_point(self, u: float, v: float) -> tuple[float, float] | None:
        """Where the ray through pixel (u, v) meets the ground plane, as (x, y) in base_link;
        None when the ray does not go down to the ground ahead."""
        d_cam = np.array([1.0, -(u - self.cx) / self.fx, -(v - self.cy) / self.fy])
        d = self.rotation() @ d_cam
        origin = np.asarray(self.mount_xyz, float)
        ground_z = -self.base_height_m  # the ground plane in base_link
        if d[2] >= -1e-9:
            return None
        t = (ground_z - origin[2]) / d[2]
        if t <= 0:
            return None
        p = origin + t * d
        return float(p[0]), float(p[1])


def distance_to_path(x: float, y: float, waypoints) -> float:
    """Distance from (x, y) to the polyline from the origin through the waypoints (m)."""
    pts = [(0.0, 0.0)] + [(float(w[0]), float(w[1])) for w in waypoints]
    best = math.inf
    for (ax, ay), (bx, by) in zip(pts, pts[1:]):
        ex, ey = bx - ax, by - ay
        L2 = ex * ex + ey * ey
        s = 0.0 if L2 == 0 else max(0.0, min(1.0, ((x - ax) * ex + (y - ay) * ey) / L2))
        best = min(best, math.hypot(x - ax - s * ex, y - ay - s * ey))
    return best


@dataclass(frozen=True)
class RelevanceConfig:
    min_area_ratio: float = 0.0005
    max_area_ratio: float = 0.5
    # The box bottom must be at least this many pixels above the image's bottom edge.
    bottom_margin_px: float = 2.0
    max_path_distance_m: float = 1.0
    max_range_m: float = 30.0


@dataclass
class Decision:
    box: tuple[float, float, float, float]
    score: float
    relevant: bool
    reason: str | None  # area_small, area_large, cut_off, above_horizon, out_of_range, off_path
    ground: tuple[float, float] | None = None  # ground contact in base_link (m)
    path_distance: float | None = None

    def to_json(self) -> dict:
        return {"box": [round(v, 2) for v in self.box], "score": round(self.score, 4), "relevant": self.relevant, "reason": self.reason,
                "ground": None if self.ground is None else [round(self.ground[0], 4), round(self.ground[1], 4)],
                "path_distance": None if self.path_distance is None else round(self.path_distance, 4)}


@dataclass
class RelevanceFilter:
    camera: CameraModel
    config: RelevanceConfig = field(default_factory=RelevanceConfig)

    def decide(self, box, score: float, waypoints) -> Decision:
        x0, y0, x1, y1 = box
        c = self.config
        ratio = max(0.0, x1 - x0) * max(0.0, y1 - y0) / (self.camera.width * self.camera.height)
        if ratio < c.min_area_ratio:
            return Decision(tuple(box), score, False, "area_small")
        if ratio > c.max_area_ratio:
            return Decision(tuple(box), score, False, "area_large")
        if y1 > self.camera.height - c.bottom_margin_px:
            return Decision(tuple(box), score, False, "cut_off")
        g = self.camera.ground_point((x0 + x1) / 2.0, y1)
        if g is None:
            return Decision(tuple(box), score, False, "above_horizon")
        if math.hypot(*g) > c.max_range_m:
            return Decision(tuple(box), score, False, "out_of_range", g)
        dist = distance_to_path(g[0], g[1], waypoints)
        if dist > c.max_path_distance_m:
            return Decision(tuple(box), score, False, "off_path", g, dist)
        return Decision(tuple(box), score, True, None, g, dist)
