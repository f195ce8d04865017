"""Where people are placed on the ground when the camera is not mounted where the robot
profile assumes (issue 13's measurement), against the generator's ground truth.

    python bench/grounding_bench.py [--seconds 20] [--max-distance 8]

For each true mount (the profile's own, level; pitched -3, +3 and +6 degrees with the camera
10 cm higher; positive pitch looks down) a Jackal sidewalk bag is generated with its images
rendered from that mount, and built with `salsa build` (the embedded CPU pipeline, 2
workers). The people each frame records are matched to the generator's true boxes of the
people within `--max-distance` metres whose feet and sides are in view (feet point within 30%
of the person's height, height
within 35%); for each, the ground contact the build recorded (from the LiDAR where it sees the
person, else the camera) and the camera model's estimate alone (the profile's, and the one
`salsa calibrate` fits on the build) are compared with where
the person really stands in base_link. A second build of each bag with `[build]
calibrate_per_bag` prints the camera its first pass fitted. Prints, per mount and
method, the people, the ground error's median and 90th percentile, the share not placed, and
which source the build used. Bags and builds are cached in bench/out/.

On the real recording (KITTI object sample 000000, tests/fixtures/kitti/: a walker 8.7 m
ahead, its real returns and label), each case below builds the bag with every person
relevant by path (tests/fixtures/worker_everyone_relevant.toml) and prints, over the frames,
the share placed by the LiDAR, the walker's median ground error, the share `unplaced`, and
how many frames made the walker relevant more than 1 m from its label, beside how many would
have been without the placement rule (every placed person relevant, as before it).

    python bench/grounding_bench.py --only kitti
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

from salsa_testkit.scandgen import generate
from salsa_testkit.scandgen.bag import START_NS
from salsa_testkit.scandgen.camera import Camera
from salsa_testkit.scandgen.world import World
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


def built_people(bag: Path, salsa: str) -> list[tuple[float, list[dict]]]:
    """(time from the start in s, the people records) of each frame of a `salsa build` of the
    bag with the embedded CPU pipeline."""
    ds = bag.with_suffix(".ds")
    if not (ds / "pairs.mcap").exists():
        subprocess.run([salsa, "build", str(bag), "--out", str(ds), "--workers", "2"], check=True, stdout=subprocess.DEVNULL)
    out = subprocess.run([salsa, "inspect", "frames", str(ds), "--json"], check=True, capture_output=True, text=True).stdout
    frames = [json.loads(line) for line in out.splitlines()]
    return [((f["stamp_ns"] - START_NS) / 1e9, f["people"] or []) for f in frames]


def calibrated(bag: Path, salsa: str, assumed: CameraModel) -> CameraModel:
    """The camera model `salsa calibrate` fits on the bag's build."""
    out = subprocess.run([salsa, "calibrate", str(bag.with_suffix(".ds")), "--json"], check=True, capture_output=True, text=True).stdout
    f = json.loads(out.splitlines()[-1])["jackal"]
    x, y, _ = assumed.mount_xyz
    return CameraModel(**{**assumed.__dict__, "fx": f["fx"], "fy": f["fy"], "mount_xyz": (x, y, f["mount_z_m"]),
                          "mount_rpy": (f["roll_rad"], f["pitch_rad"], assumed.mount_rpy[2])})


def per_bag_fit(bag: Path, salsa: str) -> dict:
    """The camera a `salsa build` with `calibrate_per_bag` fitted in its first pass."""
    ds = bag.with_suffix(".calibrated.ds")
    if not (ds / "pairs.mcap").exists():
        cfg = OUT / "calibrate_per_bag.toml"
        cfg.write_text("[build]\ncalibrate_per_bag = true\n")
        subprocess.run([salsa, "build", str(bag), "--out", str(ds), "--workers", "2", "--config", str(cfg)], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    from mcap.reader import make_reader

    with open(ds / "pairs.mcap", "rb") as f:
        meta = next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "salsa.build")
    return json.loads(meta["calibration"])[bag.name]


def measure(bag: Path, salsa: str, max_distance: float) -> dict[str, dict]:
    truth = json.loads(Path(str(bag) + ".world.json").read_text())
    world = World.from_json(truth["world"])
    profile = truth["profile"]
    true_camera = Camera(profile, world, truth["seconds"], bank=None, mount=truth["camera_mount"])
    assumed = CameraModel.from_profile(profile)
    built = built_people(bag, salsa)
    fitted = calibrated(bag, salsa, assumed)
    errors: dict[str, list[float]] = {"box": [], "camera": [], "lidar": [], "calibrated": []}
    not_placed = {"box": 0, "camera": 0, "lidar": 0, "calibrated": 0}
    sources: dict[str, int] = {}
    missed = unplaced = 0
    for t, people in built:
        rx, ry, ryaw = world.pose(t)
        c, s = math.cos(ryaw), math.sin(ryaw)
        pose = true_camera.camera_pose(t)
        for p in world.pedestrians:
            px, py = p.position(t)
            bx, by = c * (px - rx) + s * (py - ry), -s * (px - rx) + c * (py - ry)  # base_link
            if not 0.5 < math.hypot(bx, by) <= max_distance:
                continue
            tb = true_camera.person_box(pose, px, py, p.height)
            if tb is None:
                continue
            _, u, v_head, v_feet = tb
            h = v_feet - v_head
            # People the image's sides cut are not candidates (`cut_off_side`), nor those
            # whose feet are below its bottom edge.
            if not (0.2 * h <= u < true_camera.w - 0.2 * h and v_feet <= true_camera.h):
                continue
            match = [q for q in people if abs((q["box"][0] + q["box"][2]) / 2 - u) < 0.3 * h and abs(q["box"][3] - v_feet) < 0.3 * h
                     and abs((q["box"][3] - q["box"][1]) / h - 1) < 0.35]
            if not match:
                missed += 1
                continue
            q = min(match, key=lambda q: abs((q["box"][0] + q["box"][2]) / 2 - u))
            b = q["box"]
            cu, cv = q.get("contact_px") or ((b[0] + b[2]) / 2, b[3])
            g_box = assumed.ground_point((b[0] + b[2]) / 2, b[3])
            for name, g in (("box", g_box), ("camera", assumed.ground_point(cu, cv)), ("lidar", q.get("ground")),
                            ("calibrated", fitted.ground_point(cu, cv))):
                if g is None:
                    not_placed[name] += 1
                else:
                    errors[name].append(math.hypot(g[0] - bx, g[1] - by))
            unplaced += q.get("reason") == "unplaced"
            how = f"{q.get('ground_source') or 'none'}/{q.get('placement') or 'none'}"
            sources[how] = sources.get(how, 0) + 1
    first_pass = per_bag_fit(bag, salsa)
    out: dict[str, dict] = {"fit": {"pitch_deg": math.degrees(fitted.mount_rpy[1]), "true_pitch_deg": math.degrees(truth["camera_mount"]["rpy"][1]),
                                    "z": fitted.mount_xyz[2], "true_z": truth["camera_mount"]["xyz"][2],
                                    "first_pass_pitch_deg": math.degrees(first_pass["pitch_rad"]), "first_pass_z": first_pass["mount_z_m"],
                                    "first_pass_used": first_pass["used"], "first_pass_applied": first_pass["applied"]}}
    for name in ("box", "camera", "lidar", "calibrated"):
        e = errors[name]
        n = len(e) + not_placed[name]
        q9 = statistics.quantiles(e, n=10)[8] if len(e) >= 2 else math.nan
        out[name] = {"people": n, "missed": missed, "median": statistics.median(e) if e else math.nan, "p90": q9,
                     "not_placed": not_placed[name] / n if n else math.nan, "sources": sources, "unplaced": unplaced / n if n else math.nan}
    return out


KITTI_CASES = ("right camera model", "right intrinsics, profile's mount", "mount given 1.2 m too low",
               "intrinsics given 0.6x, right mount", "camera alone, profile's mount", "camera alone, right model")


def kitti_case(case: str, salsa: str) -> dict:
    """One build of the KITTI bag under `case`; the walker's records measured against its label."""
    from salsa_testkit.kitti import write_bag

    folder = ROOT / "tests" / "fixtures" / "kitti"
    slug = "".join(ch if ch.isalnum() else "_" for ch in case)
    bag = OUT / f"kitti-{slug}.bag"
    info = not case.startswith("intrinsics given")
    truth = write_bag(folder, bag, camera_info=info)
    m, cam = truth["camera"]["mount"], truth["camera"]
    lines = [(ROOT / "tests" / "fixtures" / "worker_everyone_relevant.toml").read_text().replace("[relevance]", "[worker.relevance]")]
    if case.startswith("camera alone"):
        lines.append("lidar_grounding = false")
    mount = None if "profile's mount" in case else m
    if case.startswith("mount given"):
        mount = {"xyz": [m["xyz"][0], m["xyz"][1], m["xyz"][2] - 1.2], "rpy": m["rpy"]}
    if case.startswith("intrinsics given"):
        lines.append("[robot.jackal.camera]")
        lines += [f"{k} = {cam[k]}" for k in ("width", "height", "cx", "cy")] + [f"{k} = {0.6 * cam[k]:.3f}" for k in ("fx", "fy")]
    if mount is not None:
        lines.append(f"[robot.jackal.camera.mount]\nxyz = {json.dumps(mount['xyz'])}\nrpy = {json.dumps(mount['rpy'])}")
    cfg = bag.with_suffix(".toml")
    cfg.write_text("\n".join(lines) + "\n")
    ds = bag.with_suffix(".ds")
    shutil.rmtree(ds, ignore_errors=True)  # the bench's own output, rebuilt for this binary
    subprocess.run([salsa, "build", str(bag), "--out", str(ds), "--workers", "1", "--config", str(cfg)], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out = subprocess.run([salsa, "inspect", "frames", str(ds), "--json"], check=True, capture_output=True, text=True).stdout
    lb = truth["box"]

    def iou(a, b) -> float:
        w, h = min(a[2], b[2]) - max(a[0], b[0]), min(a[3], b[3]) - max(a[1], b[1])
        inter = max(0.0, w) * max(0.0, h)
        return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)

    walker = [max(f["people"] or [], key=lambda p: iou(p["box"], lb)) for f in map(json.loads, out.splitlines()) if f["people"]]
    walker = [p for p in walker if iou(p["box"], lb) > 0.6]
    errors = [math.hypot(p["ground"][0] - truth["ground"][0], p["ground"][1] - truth["ground"][1]) if p["ground"] else math.inf for p in walker]
    n = len(walker)
    return {"frames": n, "lidar": sum(p["ground_source"] == "lidar" and p["reason"] != "unplaced" for p in walker) / n if n else math.nan,
            "median": statistics.median(errors) if errors else math.nan,
            "p90": statistics.quantiles(errors, n=10, method="inclusive")[8] if len(errors) >= 2 else math.nan, "unplaced": sum(p["reason"] == "unplaced" for p in walker) / n if n else math.nan,
            "wrong_relevant": sum(p["relevant"] and e > 1.0 for p, e in zip(walker, errors)),
            "wrong_before": sum(p["placement"] is not None and e > 1.0 for p, e in zip(walker, errors)),
            "placements": sorted({p["placement"] or "none" for p in walker})}


def kitti_table(salsa: str) -> None:
    print("the KITTI walker (real image, returns and label), every person relevant by path; per case over the bag's frames:")
    print(f"{'case':38}{'frames':>7}{'LiDAR':>8}{'median m':>10}{'p90 m':>8}{'unplaced':>10}{'relevant >1 m off':>19}{'(before)':>10}   placements")
    for case in KITTI_CASES:
        r = kitti_case(case, salsa)
        print(f"{case:38}{r['frames']:7d}{100 * r['lidar']:7.0f}%{r['median']:10.2f}{r['p90']:8.2f}{100 * r['unplaced']:9.0f}%{r['wrong_relevant']:19d}"
              f"{r['wrong_before']:10d}   {', '.join(r['placements'])}")
    print("targets: with the right model and with the right intrinsics but the profile's mount, >= 80% placed by the LiDAR, "
          "median <= 0.25 m; with a wrong model, no frame relevant more than 1 m off")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--max-distance", type=float, default=8.0)
    ap.add_argument("--salsa", default=str(ROOT / "target" / "release" / "salsa"))
    ap.add_argument("--only", choices=("generated", "kitti"), help="one of the two tables")
    a = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    if a.only != "generated":
        kitti_table(a.salsa)
        if a.only == "kitti":
            return
    from salsa_testkit.scandgen.profiles import PROFILES

    print(f"ground error of the people within {a.max_distance:.0f} m that `salsa build` detected (embedded CPU pipeline), against the generator's truth")
    print(f"{'true camera mount':24}{'ground from':>26}{'people':>8}{'median m':>10}{'p90 m':>8}{'not placed':>12}   ground source/placement")
    for name, (pitch, dz) in MOUNTS.items():
        r = measure(bag_for(name, pitch, dz, a.seconds, PROFILES["jackal"]), a.salsa, a.max_distance)
        for how, label in (("box", "profile camera, box bottom"), ("camera", "profile camera, feet"), ("lidar", "LiDAR, camera fallback"),
                           ("calibrated", "calibrated camera, feet")):
            x = r[how]
            src = (", ".join(f"{k} {v}" for k, v in sorted(x["sources"].items())) + f"; unplaced {100 * x['unplaced']:.0f}%") if how == "lidar" else ""
            print(f"{name:24}{label:>26}{x['people']:8d}{x['median']:10.2f}{x['p90']:8.2f}{100 * x['not_placed']:11.1f}%   {src}")
        fit = r["fit"]
        print(f"{'':24}{'salsa calibrate':>26}: pitch {fit['pitch_deg']:+.2f} deg (true {fit['true_pitch_deg']:+.2f}), "
              f"camera z {fit['z']:.3f} m (true {fit['true_z']:.3f})")
        print(f"{'':24}{'build, calibrate_per_bag':>26}: pitch {fit['first_pass_pitch_deg']:+.2f} deg, camera z {fit['first_pass_z']:.3f} m, "
              f"{fit['first_pass_used']} people, {'applied' if fit['first_pass_applied'] else 'not applied'}")
    print("targets: with LiDAR grounding median <= 0.25 m, p90 <= 0.6 m, < 5% not placed, in every case; calibrated pitch within 0.5 deg")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
