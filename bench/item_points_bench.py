"""What carrying LiDAR points out to 20 m costs (issue 24): `frames.mcap`'s size and the points
a work item carries, with `label.obstacle_radius_m` at 10 m (before) and 20 m (now), on the
same generated bag.

    python bench/item_points_bench.py [--seconds 20]

The bag is a Jackal sidewalk bag of the generator (bench/out/, cached). Before, a work item
carried every stored point (within 10 m, all around); now it carries those within 20 m whose
bearing from the camera lies in its horizontal field of view widened by 5 degrees
(`items::in_view`), which this script recomputes from the stored points with the profile's
camera. Prints per radius: the file's size, and the points per frame stored and carried
(mean and max).
"""

from __future__ import annotations

import argparse
import math
import subprocess
import tempfile
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory

from salsa_testkit.scandgen import generate
from salsa_testkit.scandgen.profiles import PROFILES

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"


def in_view(xs: np.ndarray, ys: np.ndarray, cam: dict) -> int:
    margin = math.radians(5.0)
    left = math.atan2(cam["cx"], cam["fx"]) + margin
    right = -math.atan2(cam["width"] - cam["cx"], cam["fx"]) - margin
    mx, my = cam["mount"]["xyz"][0], cam["mount"]["xyz"][1]
    yaw = cam["mount"].get("rpy", [0, 0, 0])[2]
    b = (np.arctan2(ys - my, xs - mx) - yaw + math.pi) % (2 * math.pi) - math.pi
    return int(((b >= right) & (b <= left)).sum())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--salsa", default=str(ROOT / "target" / "release" / "salsa"))
    a = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    bag = OUT / f"points-{a.seconds:g}s.bag"
    if not bag.exists():
        generate(bag, robot="jackal", seconds=a.seconds, camera_rate=10.0)
    cam = PROFILES["jackal"]["camera"]
    print(f"{'radius':>7s} {'frames.mcap':>12s} {'stored/frame':>13s} {'max':>6s} {'carried/frame':>14s} {'max':>6s}")
    with tempfile.TemporaryDirectory() as tmp:
        for radius, carried_by in ((10.0, "all"), (20.0, "in view")):
            cfg = Path(tmp) / f"r{radius:g}.toml"
            cfg.write_text(f"[label]\nobstacle_radius_m = {radius}\n")
            ds = Path(tmp) / f"ds{radius:g}"
            subprocess.run([a.salsa, "label", str(bag), "--out", str(ds), "--config", str(cfg)], check=True, capture_output=True)
            stored, carried = [], []
            with open(ds / "frames.mcap", "rb") as f:
                for _s, _c, _m, o in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/salsa/obstacles"]):
                    xs, ys = np.asarray(o.x, np.float64), np.asarray(o.y, np.float64)
                    stored.append(len(xs))
                    carried.append(len(xs) if carried_by == "all" else in_view(xs, ys, cam))
            size = (ds / "frames.mcap").stat().st_size
            print(f"{radius:6.0f}m {size / 1e6:10.2f}MB {np.mean(stored):13.0f} {max(stored):6d} {np.mean(carried):14.0f} {max(carried):6d}   ({carried_by})")


if __name__ == "__main__":
    main()
