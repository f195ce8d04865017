"""Where the workers' LiDAR rule places pedestrians with real body shapes at sidewalk ranges
(issue 24), beside the rule it replaced, on the same scans.

    python bench/lidar_bodies_bench.py [--per-case 200] [--seed 0]

Each case draws `--per-case` bodies (salsa_testkit.bodies: torso, legs mid-stride with a
random stride of 0.5 to 1.1 m feet to feet, swinging arms, a random heading; with a bag at the hand; a child at 0.6
of an adult's size; two adults abreast 0.7 to 0.9 m apart) at a random range in the case's
band and a bearing in the camera's view, scans them as a VLP-16 at the Jackal's camera
would (one return every 0.2 degrees, the nearest surface), gives each the image box of a
1.7 m person (1.1 m for the child; twice as wide for the pair) and asks the workers'
`RelevanceFilter.lidar_ground` where they stand. "before" is the rule of the previous
release, reproduced here, on the points it was given (those within 10 m of the robot, the
old `label.obstacle_radius_m`): the points' mean of the nearest cluster whose diagonal extent
is 0.1 to 1.2 m. "now" is the current rule on the points within 20 m. Prints per case and rule: the share placed by the LiDAR, and the median and
90th percentile of the error to the body's centre (the torso; for a pair, the nearer
person's). A last row does the same for the real walker of KITTI 000000 (its real returns,
tests/fixtures/kitti/), the label's box, against its label (one person: both columns are its
error).
"""

from __future__ import annotations

import argparse
import math
import statistics
from pathlib import Path

import numpy as np

from salsa_testkit.bodies import body_points, walker
from salsa_testkit.kitti import camera as kitti_camera
from salsa_testkit.kitti import load as kitti_load
from salsa_testkit.scandgen.profiles import PROFILES
from salsa_workers.relevance import CameraModel, RelevanceFilter, single_linkage

CASES = {
    "adult 6-10 m": (6.0, 10.0, "adult"),
    "adult 10-15 m": (10.0, 15.0, "adult"),
    "adult 15-20 m": (15.0, 20.0, "adult"),
    "adult with bag 8-15 m": (8.0, 15.0, "bag"),
    "child 6-15 m": (6.0, 15.0, "child"),
    "pair abreast 8-15 m": (8.0, 15.0, "pair"),
}


def before(filt: RelevanceFilter, box, points: np.ndarray):
    """The previous release's rule: single linkage at 0.3 m, the nearest cluster of 3 or more
    points whose diagonal extent is 0.1 to 1.2 m and implied height 0.9 to 2.3 m, placed at
    its points' mean moved 0.12 m away."""
    cam = filt.camera
    x0, y0, x1, y1 = box
    left, right = math.atan2(cam.cx - x0, cam.fx), math.atan2(cam.cx - x1, cam.fx)
    d = points - np.asarray(cam.mount_xyz[:2])[None, :]
    bearing = (np.arctan2(d[:, 1], d[:, 0]) - cam.mount_rpy[2] + math.pi) % (2 * math.pi) - math.pi
    rng = np.hypot(d[:, 0], d[:, 1])
    inside = (bearing <= left) & (bearing >= right) & (rng > 0.3)
    order = np.argsort(rng[inside], kind="stable")
    pts, dist = d[inside][order], rng[inside][order]
    clusters = single_linkage(pts, 0.3)
    found = []
    for members in clusters:
        if len(members) < 3:
            continue
        q = pts[members]
        width = float(np.hypot(*(q.max(axis=0) - q.min(axis=0))))
        near_d = float(dist[members].min())
        height = (y1 - y0) * near_d / cam.fy
        if 0.1 <= width <= 1.2 and 0.9 <= height <= 2.3:
            found.append((near_d, q.mean(axis=0)))
    if not found:
        return None
    _, c = min(found, key=lambda t: t[0])
    c = c * (1.0 + 0.12 / max(float(np.hypot(*c)), 1e-6))
    return float(c[0] + cam.mount_xyz[0]), float(c[1] + cam.mount_xyz[1])


def box_of(cam: CameraModel, at, height: float, half_width: float):
    feet = cam.project(np.array([at[0], at[1], -cam.base_height_m]))
    head = cam.project(np.array([at[0], at[1], height - cam.base_height_m]))
    w = half_width * (feet[1] - head[1]) / height
    return (feet[0] - w, head[1], feet[0] + w, feet[1])


def kitti_row(print_row) -> None:
    """The real walker of KITTI 000000 (tests/fixtures/kitti/): its real returns and the
    background, in base_link and the labelling's height band (0.05 to 2 m), the label's box."""
    folder = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "kitti"
    sample = kitti_load(folder)
    c = kitti_camera(sample, PROFILES["jackal"]["base_height_m"])
    cam = CameraModel(c["width"], c["height"], c["fx"], c["fy"], c["cx"], c["cy"], tuple(c["mount"]["xyz"]), tuple(c["mount"]["rpy"]),
                      PROFILES["jackal"]["base_height_m"])
    pts = np.concatenate([sample["background"], sample["person"]])[:, :3].astype(np.float64)
    above = pts[:, 2] - sample["bottom"][2]
    points = pts[(above >= 0.05) & (above <= 2.0)][:, :2]
    truth = sample["bottom"][:2]
    box = tuple(sample["meta"]["label"]["bbox"])
    filt = RelevanceFilter(cam)
    for rule, g in (("before", before(filt, box, points)), ("now", filt.lidar_ground(box, points))):
        e = None if g is None else math.hypot(g[0] - truth[0], g[1] - truth[1])
        print_row("KITTI 000000 walker", rule, 0.0 if g is None else 1.0, e, e)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-case", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    cam = CameraModel.from_profile(PROFILES["jackal"])
    filt = RelevanceFilter(cam)
    rng = np.random.default_rng(a.seed)
    half_fov = math.atan2(cam.cx, cam.fx) * 0.8
    def row(name, rule, share, median, p90):
        med = f"{median:9.3f}" if median is not None else f"{'-':>9s}"
        high = f"{p90:7.3f}" if p90 is not None else f"{'-':>7s}"
        print(f"{name:22s} {rule:7s} {share:6.0%} {med} {high}")

    print(f"{'case':22s} {'rule':7s} {'lidar':>6s} {'median m':>9s} {'p90 m':>7s}")
    for name, (r0, r1, kind) in CASES.items():
        errors: dict[str, list[float]] = {"before": [], "now": []}
        placed = {"before": 0, "now": 0}
        for _ in range(a.per_case):
            r, bearing = rng.uniform(r0, r1), rng.uniform(-half_fov, half_fov)
            at = (cam.mount_xyz[0] + r * math.cos(bearing), cam.mount_xyz[1] + r * math.sin(bearing))
            heading, stride, arms = rng.uniform(-math.pi, math.pi), rng.uniform(0.5, 1.1), rng.uniform(0.4, 0.8)
            if kind == "pair":
                gap = rng.uniform(0.7, 0.9) / 2
                side = np.array([-math.sin(heading), math.cos(heading)]) * gap
                parts = walker(at[0] - side[0], at[1] - side[1], heading, stride, arms) + walker(at[0] + side[0], at[1] + side[1], heading, stride, arms)
                box = box_of(cam, at, 1.7, 0.4 + gap)
            else:
                parts = walker(*at, heading, stride, arms, child=kind == "child", bag=kind == "bag")
                box = box_of(cam, at, 1.1 if kind == "child" else 1.7, 0.5 if kind == "bag" else 0.35)
            points = body_points(cam.mount_xyz, parts)
            centres = [at] if kind != "pair" else [(at[0] - side[0], at[1] - side[1]), (at[0] + side[0], at[1] + side[1])]
            # Work items carried the points within 10 m of the robot before; 20 m now.
            near = points[np.hypot(points[:, 0], points[:, 1]) <= 10.0]
            for rule, g in (("before", before(filt, box, near)), ("now", filt.lidar_ground(box, points))):
                if g is not None:
                    placed[rule] += 1
                    errors[rule].append(min(math.hypot(g[0] - c[0], g[1] - c[1]) for c in centres))
        for rule in ("before", "now"):
            e = sorted(errors[rule])
            row(name, rule, placed[rule] / a.per_case, statistics.median(e) if e else None, e[int(0.9 * (len(e) - 1))] if e else None)
    kitti_row(row)


if __name__ == "__main__":
    main()
