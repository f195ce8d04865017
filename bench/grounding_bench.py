"""Where people are placed on the ground when the camera is not mounted where the robot
profile assumes (issue 13's measurement), against the generator's ground truth.

    python bench/grounding_bench.py [--seconds 20] [--max-distance 8]

For each true mount (the profile's own, level; pitched -3, +3 and +6 degrees with the camera
10 cm higher; positive pitch looks down) a Jackal sidewalk bag is generated with its images
rendered from that mount. In each camera frame at 3 Hz, the embedded detector's person boxes
are matched to the generator's true boxes of the people within `--max-distance` metres (feet
point within 30% of the person's height, height within 35%); each matched box's bottom
centre is back-projected through the profile's camera model, as relevance filtering does
today, and compared with where the person really stands in base_link. Prints, per mount,
the people matched, the ground error's median and 90th percentile, and the share not placed
(the ray does not meet the ground ahead). Bags are cached in bench/out/.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag1 import Reader
from rosbags.typesys import Stores, get_typestore

from salsa_testkit.scandgen import generate
from salsa_testkit.scandgen.bag import START_NS
from salsa_testkit.scandgen.camera import Camera
from salsa_testkit.scandgen.world import World
from salsa_workers.models.ssdlite import SSDLiteDetector
from salsa_workers.pipeline import merged
from salsa_workers.relevance import CameraModel

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"

MOUNTS = {
    "as the profile (level)": (0.0, 0.0),
    "pitch -3 deg, +10 cm": (-3.0, 0.10),
    "pitch +3 deg, +10 cm": (3.0, 0.10),
    "pitch +6 deg, +10 cm": (6.0, 0.10),
}


def bag_for(name: str, pitch_deg: float, dz: float, seconds: float, profile: dict) -> Path:
    slug = name.split(" (")[0].replace(" ", "_").replace(",", "").replace("+", "p").replace("-", "m")
    p = OUT / f"grounding-{slug}-{int(seconds)}s.bag"
    if not p.exists():
        x, y, z = profile["camera"]["mount"]["xyz"]
        mount = {"xyz": [x, y, z + dz], "rpy": [0.0, math.radians(pitch_deg), 0.0]}
        generate(p, robot="jackal", scenario="sidewalk", seconds=seconds, camera_rate=10.0, compression="lz4", camera_mount=mount)
    return p


def frames(bag: Path, rate_hz: float = 3.0):
    """(time from the start in s, BGR image) of the camera messages at about `rate_hz`."""
    ts = get_typestore(Stores.ROS1_NOETIC)
    last = None
    with Reader(bag) as r:
        for conn, t, raw in r.messages():
            if not conn.topic.endswith("compressed") or (last is not None and t - last < 1e9 / rate_hz):
                continue
            last = t
            m = ts.deserialize_ros1(raw, conn.msgtype)
            yield (t - START_NS) / 1e9, cv2.imdecode(np.asarray(m.data, np.uint8), cv2.IMREAD_COLOR)


def measure(bag: Path, detector, max_distance: float) -> dict:
    truth = json.loads(Path(str(bag) + ".world.json").read_text())
    world = World.from_json(truth["world"])
    profile = truth["profile"]
    true_camera = Camera(profile, world, truth["seconds"], bank=None, mount=truth["camera_mount"])
    assumed = CameraModel.from_profile(profile)
    errors, not_placed, missed = [], 0, 0
    for t, img in frames(bag):
        rx, ry, ryaw = world.pose(t)
        c, s = math.cos(ryaw), math.sin(ryaw)
        pose = true_camera.camera_pose(t)
        boxes = [d.box for d in detector.detect(img)]
        for p in world.pedestrians:
            px, py = p.position(t)
            bx, by = c * (px - rx) + s * (py - ry), -s * (px - rx) + c * (py - ry)  # base_link
            if not 0.5 < math.hypot(bx, by) <= max_distance:
                continue
            box = true_camera.person_box(pose, px, py, p.height)
            if box is None:
                continue
            _, u, v_head, v_feet = box
            h = v_feet - v_head
            if not (0 <= u < true_camera.w and v_feet <= true_camera.h):
                continue
            match = [b for b in boxes if abs((b[0] + b[2]) / 2 - u) < 0.3 * h and abs(b[3] - v_feet) < 0.3 * h
                     and abs((b[3] - b[1]) / h - 1) < 0.35]
            if not match:
                missed += 1
                continue
            b = min(match, key=lambda b: abs((b[0] + b[2]) / 2 - u))
            g = assumed.ground_point((b[0] + b[2]) / 2, b[3])
            if g is None:
                not_placed += 1
                continue
            errors.append(math.hypot(g[0] - bx, g[1] - by))
    n = len(errors) + not_placed
    q = statistics.quantiles(errors, n=10) if len(errors) >= 2 else [math.nan] * 9
    return {"people": n, "missed": missed, "median": statistics.median(errors) if errors else math.nan, "p90": q[8],
            "not_placed": not_placed / n if n else math.nan}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--max-distance", type=float, default=8.0)
    a = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    from salsa_testkit.scandgen.profiles import PROFILES

    detector = SSDLiteDetector(score_threshold=float(merged(None)["detector"]["score_threshold"]))
    print(f"ground error of people within {a.max_distance:.0f} m, camera back-projection through the profile's (level) mount")
    print(f"{'true camera mount':26}{'people':>8}{'missed':>8}{'median m':>10}{'p90 m':>8}{'not placed':>12}")
    for name, (pitch, dz) in MOUNTS.items():
        r = measure(bag_for(name, pitch, dz, a.seconds, PROFILES["jackal"]), detector, a.max_distance)
        print(f"{name:26}{r['people']:8d}{r['missed']:8d}{r['median']:10.2f}{r['p90']:8.2f}{100 * r['not_placed']:11.1f}%")
    print("targets (issue 13, with LiDAR grounding, not built yet): median <= 0.25 m, p90 <= 0.6 m, < 5% not placed")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
