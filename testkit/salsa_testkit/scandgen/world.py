"""The world a generated bag records: the robot's path, walls, static obstacles and walking
pedestrians, with the LiDAR ray casting that turns it into returns. Units: metres, seconds,
radians; the world frame is the odometry frame (z up, ground at z = 0)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ..bodies import walker

# VLP-16 vertical angles by laser id (degrees), as in the sensor's manual.
VLP16_ELEVATION_DEG = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15], dtype=np.float64)
VLP16_AZIMUTH_STEP_DEG = 0.2  # 10 Hz rotation: 1800 firing sequences a turn, 28,800 returns a scan
# A firing sequence lasts 55.296 us and its lasers fire 2.304 us apart (the sensor's manual),
# so laser l points l * 2.304 / 55.296 of a step further round than laser 0.
VLP16_LASER_STEP_FRACTION = 2.304 / 55.296
VLP16_MAX_RANGE = 100.0


@dataclass
class Wall:
    """A vertical wall over the segment (x0, y0)-(x1, y1)."""

    x0: float
    y0: float
    x1: float
    y1: float
    height: float = 2.5
    color: tuple = (150, 150, 160)  # BGR


@dataclass
class Cylinder:
    """A static upright obstacle (bollard, bin, post)."""

    x: float
    y: float
    radius: float
    height: float
    color: tuple = (40, 60, 200)


@dataclass
class Pedestrian:
    """A person walking from (x, y) at (vx, vy) from t0 to t1 (seconds from the bag's start),
    standing still before t0 and after t1. The camera draws them as a cutout in `radius`'s
    footprint; the LiDAR sees their body (`body`)."""

    x: float
    y: float
    vx: float = 0.0
    vy: float = 0.0
    t0: float = 0.0
    t1: float = 1e9
    radius: float = 0.25
    height: float = 1.7
    person: int = 0  # which vtest cutout draws this person

    def position(self, t: float) -> tuple[float, float]:
        dt = min(max(t, self.t0), self.t1) - self.t0
        return self.x + self.vx * dt, self.y + self.vy * dt

    def body(self, t: float) -> list[tuple[float, float, float, float, float]]:
        """Upright cylinders (x, y, radius, z0, z1) of the body at t, as salsa_testkit.bodies
        shapes a walker: torso and head, legs, feet and arms. Walking, the feet swing from
        0.15 to 0.75 m apart once a step (0.7 m) and the arms against them; standing, the
        feet are 0.25 m apart. A person under 1.3 m has a child's proportions."""
        px, py = self.position(t)
        speed = math.hypot(self.vx, self.vy)
        walking = self.t0 <= t <= self.t1 and speed > 0.05
        heading = math.atan2(self.vy, self.vx) if speed > 0.05 else 0.0
        swing = abs(math.sin(math.pi * speed * (t - self.t0) / 0.7)) if walking else 0.15
        parts = walker(px, py, heading, stride=0.15 + 0.6 * swing, arms=0.2 + 0.5 * swing, child=self.height < 1.3)
        s = self.height / 1.7
        # walker's order: torso, two feet, two thighs (a leg's whole length), two hands; the
        # heights each part spans, m for a 1.7 m adult.
        spans = [(0.85, 1.7)] + [(0.0, 0.12)] * 2 + [(0.0, 0.9)] * 2 + [(0.75, 1.45)] * 2
        return [(x, y, r, z0 * s, z1 * s) for (x, y, r), (z0, z1) in zip(parts, spans)]


@dataclass
class World:
    speed: float = 1.2  # robot speed along x, m/s
    sway: float = 0.0  # amplitude of the path's sideways sine, m
    sway_period: float = 16.0  # m
    walls: list = field(default_factory=list)
    cylinders: list = field(default_factory=list)
    pedestrians: list = field(default_factory=list)

    def pose(self, t: float) -> tuple[float, float, float]:
        """The robot's pose (x, y, yaw) at t seconds from the start."""
        x = self.speed * t
        k = 2 * math.pi / self.sway_period
        y = self.sway * math.sin(k * x)
        yaw = math.atan2(self.sway * k * math.cos(k * x), 1.0)
        return x, y, yaw

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> World:
        return cls(
            speed=d["speed"], sway=d["sway"], sway_period=d["sway_period"],
            walls=[Wall(**{**w, "color": tuple(w["color"])}) for w in d["walls"]],
            cylinders=[Cylinder(**{**c, "color": tuple(c["color"])}) for c in d["cylinders"]],
            pedestrians=[Pedestrian(**p) for p in d["pedestrians"]],
        )

    def surfaces_at(self, t: float) -> list[tuple[float, float, float, float, float]]:
        """Upright cylinders (x, y, radius, z0, z1) the LiDAR meets at time t: the static
        obstacles and the pedestrians' bodies."""
        out = [(c.x, c.y, c.radius, 0.0, c.height) for c in self.cylinders]
        for p in self.pedestrians:
            out.extend(p.body(t))
        return out

    def cast(self, origin: np.ndarray, dirs: np.ndarray, t: float) -> np.ndarray:
        """Distance along each unit ray (N x 3, world frame) from origin to the first surface,
        NaN where nothing is hit within the sensor's range."""
        n = dirs.shape[0]
        best = np.full(n, np.inf)
        ox, oy, oz = origin
        dx, dy, dz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            # Ground plane.
            s = np.where(dz < -1e-9, -oz / dz, np.inf)
            best = np.minimum(best, s)
            # Walls: solve origin + s*d_xy = P0 + u*(P1 - P0).
            for w in self.walls:
                ex, ey = w.x1 - w.x0, w.y1 - w.y0
                den = dx * (-ey) - dy * (-ex)
                rx, ry = w.x0 - ox, w.y0 - oy
                s = (rx * (-ey) - ry * (-ex)) / den
                u = (dx * ry - dy * rx) / den
                z = oz + s * dz
                ok = (np.abs(den) > 1e-12) & (s > 1e-6) & (u >= 0) & (u <= 1) & (z >= 0) & (z <= w.height)
                best = np.where(ok & (s < best), s, best)
            # Upright cylinders: horizontal circle, then the height.
            a = dx * dx + dy * dy
            for cx, cy, r, z0, z1 in self.surfaces_at(t):
                fx, fy = ox - cx, oy - cy
                b = 2 * (dx * fx + dy * fy)
                c = fx * fx + fy * fy - r * r
                disc = b * b - 4 * a * c
                s = (-b - np.sqrt(disc)) / (2 * a)
                z = oz + s * dz
                ok = (disc >= 0) & (a > 1e-12) & (s > 1e-6) & (z >= z0) & (z <= z1)
                best = np.where(ok & (s < best), s, best)
        best[~(best <= VLP16_MAX_RANGE)] = np.nan
        return best


def vlp16_directions() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit ray directions of one VLP-16 turn in the sensor frame (ROS convention: x forward,
    y left, z up; azimuth clockwise from x seen from above), ordered firing by firing, with the
    azimuth (degrees) and laser id of each: the azimuth where that laser fires."""
    az = np.arange(0.0, 360.0, VLP16_AZIMUTH_STEP_DEG)
    azg = az[:, None] + np.arange(16)[None, :] * VLP16_LASER_STEP_FRACTION * VLP16_AZIMUTH_STEP_DEG
    azr = np.radians(azg)
    el = np.radians(VLP16_ELEVATION_DEG)[None, :]
    d = np.stack([np.cos(el) * np.cos(azr), -np.cos(el) * np.sin(azr), np.sin(el) + 0 * azr], axis=-1)
    laser = np.broadcast_to(np.arange(16)[None, :], (az.size, 16))
    return d.reshape(-1, 3), azg.reshape(-1), laser.reshape(-1)


def scenario(name: str, seconds: float) -> World:
    """Named worlds. ``sidewalk``: a gently curving walk between a building and a fence with
    a bollard, a bin and pedestrians who pass, stand near the path and cross it; ``corridor``:
    a straight path 1.0 m from a wall and nothing else (the clearance is known: 1.0 m);
    ``panel``: a straight path passing a 1 m fence panel 0.2 m to its right (x = 7.5 to 8.5),
    whose face the LiDAR sees, so the clearance near it is known: 0.2 m; ``scand``: the
    sidewalk at SCAND's pedestrian distances, most people 6-15 m ahead and some close;
    ``crossing``: the robot driving slowly (0.6 m/s) down a straight walk over the textured
    paving while people cross its path 5 to 8 m ahead at a brisk pace, one every 1.5 s, so
    that the frames a second or two away see the ground each of them hides."""
    length = seconds * 1.2 + 40
    if name == "corridor":
        return World(walls=[Wall(-20, 1.0, length, 1.0, 2.0)])
    if name == "panel":
        return World(walls=[Wall(7.5, -0.2, 8.5, -0.2, 1.2)])
    if name == "scand":
        return _scand_distances(seconds, length)
    if name == "crossing":
        return _crossing(seconds, length)
    if name != "sidewalk":
        raise ValueError(f"unknown scenario {name!r}: sidewalk, scand, crossing, corridor or panel")
    w = World(sway=0.6, walls=[Wall(-20, 3.2, length, 3.2, 3.0), Wall(-20, -2.9, length, -2.9, 1.1, (90, 120, 90))])
    w.cylinders = [Cylinder(14.0, -1.3, 0.12, 1.0, (40, 200, 230)), Cylinder(27.0, 1.8, 0.3, 0.95, (60, 90, 60))]
    peds = []
    # Repeat a pattern every 30 m so a long bag keeps meeting people.
    for k, x in enumerate(np.arange(0.0, seconds * 1.2 + 10, 30.0)):
        x = float(x)
        side = w.pose((x + 6) / w.speed)[1]
        peds += [
            # Walks towards the robot 1.3 m to its left.
            Pedestrian(x + 14, 1.3, vx=-1.1, person=(5 * k) % 12),
            # Stands 0.45 m right of the path (surface 0.2 m from it): SLOW_AVOID or STOP.
            Pedestrian(x + 6, side - 0.45, person=(5 * k + 1) % 12),
            # Crosses the path right to left 3 m ahead of the robot.
            Pedestrian(x + 16, -2.4, vy=1.0, t0=(x + 13) / w.speed - 2.4, t1=(x + 13) / w.speed + 2.6, person=(5 * k + 2) % 12),
            # Far away, outside any clearance of interest.
            Pedestrian(x + 22, 2.6, vx=0.4, person=(5 * k + 3) % 12),
        ]
    w.pedestrians = peds
    return w


def _crossing(seconds: float, length: float) -> World:
    w = World(speed=0.6, walls=[Wall(-20, 4.5, length, 4.5, 3.0), Wall(-20, -4.0, length, -4.0, 1.1, (90, 120, 90))])
    peds = []
    for k, t in enumerate(np.arange(0.0, seconds, 1.5)):
        t = float(t)
        ahead = 5.0 + 3.0 * ((k * 0.618) % 1.0)  # 5 to 8 m ahead of the robot as they cross it
        # From behind one wall to behind the other (out of sight before and after), 10 m at
        # 1.4 m/s, on the path halfway.
        x = w.speed * (t + 5.0 / 1.4) + ahead
        side = 1.0 if k % 2 == 0 else -1.0  # from the right, then from the left
        peds.append(Pedestrian(x, -5.0 * side, vy=1.4 * side, t0=t, t1=t + 10.0 / 1.4, person=(3 * k) % 12))
    w.pedestrians = peds
    return w


def _scand_distances(seconds: float, length: float) -> World:
    """The sidewalk's walls and obstacles with pedestrians where SCAND's that matter are: most
    6-15 m ahead of the robot (80-130 px tall at 1280x720), some close. Every 30 m of path, as
    the robot reaches it: two people walk ahead the same way a little slower than the robot
    (from 9 and 14 m ahead, closing at 0.2-0.3 m/s), one stands 0.5 m beside the path 12 m
    ahead, one walks towards the robot from 16 m out 1.4 m to its left, and one crosses the
    path 3 m ahead (the close one)."""
    w = World(sway=0.3, walls=[Wall(-20, 3.6, length, 3.6, 3.0), Wall(-20, -3.2, length, -3.2, 1.1, (90, 120, 90))])
    w.cylinders = [Cylinder(19.0, -2.0, 0.12, 1.0, (40, 200, 230))]
    peds = []
    for k, x in enumerate(np.arange(0.0, seconds * 1.2 + 10, 30.0)):
        x = float(x)
        t = x / w.speed  # when the robot is at x
        side = w.pose((x + 12) / w.speed)[1]
        peds += [
            Pedestrian(x + 9, 0.25, vx=w.speed - 0.2, t0=t, person=(5 * k) % 12),
            Pedestrian(x + 14, -0.7, vx=w.speed - 0.3, t0=t, person=(5 * k + 1) % 12),
            Pedestrian(x + 12, side + 0.75, person=(5 * k + 2) % 12),
            Pedestrian(x + 16, 1.4, vx=-1.0, t0=t, t1=t + 12, person=(5 * k + 3) % 12),
            Pedestrian(x + 6, -2.4, vy=1.0, t0=t + 0.6, t1=t + 5.6, person=(5 * k + 4) % 12),
        ]
    w.pedestrians = peds
    return w
