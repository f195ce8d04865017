"""`salsa label` against an independent implementation of the semantics, on generated bags of
known geometry, in every compression and LiDAR form."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from conftest import inspect_frames, run_salsa
from mcap.reader import make_reader

REFERENCE = ["-m", "salsa_testkit.label_reference"]


def reference(bag, *args) -> list[dict]:
    out = subprocess.run([sys.executable, *REFERENCE, str(bag), *args], capture_output=True, text=True, check=True, timeout=600)
    return [json.loads(line) for line in out.stdout.splitlines()]


def assert_agree(ours: list[dict], ref: list[dict], tol=0.01):
    assert len(ours) == len(ref) > 0
    for a, b in zip(ours, ref):
        where = f"{a['bag']} frame {a['index']}"
        assert (a["index"], a["stamp_ns"]) == (b["index"], b["stamp_ns"]), where
        for wa, wb in zip(a["waypoints"], b["waypoints"]):
            assert max(abs(x - y) for x, y in zip(wa, wb)) < 1e-6, where
        for k in ("clearance", "future_min_clearance"):
            assert (a[k] is None) == (b[k] is None), f"{where}: {k} {a[k]} vs {b[k]}"
            if a[k] is not None:
                assert abs(a[k] - b[k]) < tol, f"{where}: {k} {a[k]} vs {b[k]}"
        assert a["tier"] == b["tier"], where
        assert a["near_collision"] == b["near_collision"], where
        if a["oracle_index"] != b["oracle_index"]:
            # Only a near-tie between candidates may pick another one.
            cands = b["_cands"]
            assert abs(cands[a["oracle_index"]] - max(cands)) < tol, f"{where}: oracle {a['oracle_index']} vs {b['oracle_index']}"
        else:
            assert a["target"] is None and b["target"] is None or max(
                abs(x - y) for ta, tb in zip(a["target"], b["target"]) for x, y in zip(ta, tb)) < 1e-6, where
        assert a["weight"] == b["weight"], where


CASES = {
    "jackal-points-lz4": dict(robot="jackal", compression="lz4", lidar="points"),
    "jackal-packets-bz2": dict(robot="jackal", compression="bz2", lidar="packets"),
    "jackal-dual-packets-lz4": dict(robot="jackal", compression="lz4", lidar="packets-dual"),
    "spot-points-none": dict(robot="spot", compression="none", lidar="points"),
    "jackal-notf-none": dict(robot="jackal", compression="none", lidar="points", tf=False, noise=0.01),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_labels_agree_with_the_reference(case, make_bag, tmp_path):
    bag = make_bag(case, **CASES[case])
    run_salsa("label", bag, "--out", tmp_path / "ds")
    ours = inspect_frames(tmp_path / "ds")
    ref = reference(bag)
    assert_agree(ours, ref)
    tiers = {f["tier"] for f in ours}
    assert "NORMAL" in tiers and tiers & {"SLOW_AVOID", "STOP"}, f"the sidewalk should have danger frames: {tiers}"


def test_inspect_fields_are_exactly_the_spec(make_bag, tmp_path):
    bag = make_bag("jackal-points-lz4", **CASES["jackal-points-lz4"])
    run_salsa("label", bag, "--out", tmp_path / "ds")
    frames = inspect_frames(tmp_path / "ds")
    # The foundation's fields, and `people` (null until the dataset is built).
    keys = {"bag", "index", "stamp_ns", "waypoints", "clearance", "future_min_clearance", "tier", "near_collision", "oracle_index", "target", "weight", "people"}
    for f in frames:
        assert set(f) == keys and f["people"] is None
        assert len(f["waypoints"]) == 8 and all(len(w) == 3 for w in f["waypoints"])
        assert all(-math.pi <= w[2] < math.pi for w in f["waypoints"])
    stamps = [f["stamp_ns"] for f in frames]
    assert stamps == sorted(stamps)
    # The last 3 frames have fewer than 3 following frames: no tier.
    assert [f["tier"] for f in frames[-3:]] == [None] * 3
    assert [f["future_min_clearance"] for f in frames[-3:]] == [None] * 3
    # Frames are at least round(1e9/3) ns apart.
    assert min(b - a for a, b in zip(stamps, stamps[1:])) >= round(1e9 / 3)
    for f in frames:
        if f["tier"] == "STOP":
            assert f["target"] == [[0.0, 0.0, 0.0]] * 8 and f["weight"] == 5.0
        if f["tier"] == "NORMAL":
            assert f["target"] == f["waypoints"] and f["weight"] == 1.0


def test_corridor_clearance_is_the_wall_distance(make_bag, tmp_path):
    """A straight path 1.0 m from a wall and nothing else: every clearance is 1.0 m."""
    bag = make_bag("corridor", scenario="corridor", compression="lz4")
    run_salsa("label", bag, "--out", tmp_path / "ds")
    frames = [f for f in inspect_frames(tmp_path / "ds") if f["clearance"] is not None]
    assert len(frames) >= 10
    for f in frames:
        assert abs(f["clearance"] - 1.0) < 0.01, f
        assert f["near_collision"] is False
    assert {f["tier"] for f in frames} - {None} == {"NORMAL"}
    # The wall is on the left (y = +1): the best rotation turns the path right, away from it.
    assert all(f["oracle_index"] in range(1, 12) for f in frames), [f["oracle_index"] for f in frames]


def test_panel_gives_slow_avoid_before_it(make_bag, tmp_path):
    """A fence panel 0.2 m right of a straight path (x = 7.5 to 8.5): clearances are the
    distance from the waypoints to the panel, and the frames whose next three frames pass it
    are SLOW_AVOID."""
    bag = make_bag("panel", scenario="panel", seconds=10.0)
    run_salsa("label", bag, "--out", tmp_path / "ds")
    frames = inspect_frames(tmp_path / "ds")
    t0 = json.loads((bag.parent / (bag.name + ".world.json")).read_text())["start_ns"]

    def to_panel(x, y):
        dx = max(7.5 - x, 0.0, x - 8.5)
        return math.hypot(dx, y + 0.2)

    checked = 0
    for f in frames:
        if f["clearance"] is None:
            continue
        x_robot = 1.2 * (f["stamp_ns"] - t0) / 1e9
        pts = [(x_robot + w[0], w[1]) for w in f["waypoints"]]
        expect = min(to_panel(x, y) for x, y in pts)
        # The LiDAR samples the panel's face, so no clearance is below the true distance; where
        # the nearest waypoint is alongside the face (not past its corner) it is the distance
        # to within the spacing of the rays on a face seen at a grazing angle (0.2 degrees of
        # azimuth at ~2 m: hits up to ~15 cm apart along it, so up to ~1.5 cm off).
        assert f["clearance"] >= expect - 0.01, (f["index"], f["clearance"], expect)
        alongside = [to_panel(x, y) for x, y in pts if 7.5 <= x <= 8.5]
        if alongside and min(alongside) == expect:
            assert abs(f["clearance"] - expect) < 0.02, (f["index"], f["clearance"], expect)
            checked += 1
    assert checked >= 3
    tiers = [f["tier"] for f in frames]
    assert "SLOW_AVOID" in tiers and "STOP" not in tiers, tiers
    for f in frames:
        if f["tier"] != "SLOW_AVOID":
            continue
        assert 0.15 <= f["future_min_clearance"] < 0.3
        assert f["weight"] == 5.0
        # The panel is on the right: the oracle turns left (k > 12), and the target is it
        # scaled by 0.3 (its first waypoint 0.3 of a 0.4 m step).
        assert f["oracle_index"] > 12
        assert abs(math.hypot(*f["target"][0][:2]) - 0.3 * 0.4) < 0.01


def test_packets_and_points_give_the_same_labels(make_bag, tmp_path):
    """The same world recorded as points, as strongest-return packets and as dual-return
    packets: decoding by return mode and firing time puts the returns where the points are."""
    forms = {"points": "cmp-points", "packets": "cmp-packets", "packets-dual": "cmp-dual"}
    frames = {}
    for lidar, name in forms.items():
        run_salsa("label", make_bag(name, robot="jackal", lidar=lidar), "--out", tmp_path / name)
        frames[lidar] = inspect_frames(tmp_path / name)
    fa = frames["points"]
    for lidar in ("packets", "packets-dual"):
        fb = frames[lidar]
        assert len(fa) == len(fb)
        for x, y in zip(fa, fb):
            assert (x["clearance"] is None) == (y["clearance"] is None)
            if x["clearance"] is not None:
                # Packets carry ranges in 2 mm steps and azimuths in 0.01 degree.
                assert abs(x["clearance"] - y["clearance"]) < 0.005, (lidar, x["index"])
            assert x["tier"] == y["tier"], (lidar, x["index"])
    assert [f["clearance"] for f in frames["packets"]] == [f["clearance"] for f in frames["packets-dual"]]


def test_same_bags_give_the_same_bytes(make_bag, tmp_path):
    a = make_bag("jackal-points-lz4", **CASES["jackal-points-lz4"])
    b = make_bag("spot-points-none", **CASES["spot-points-none"])
    run_salsa("label", a, b, "--out", tmp_path / "x")
    run_salsa("label", b, a, "--out", tmp_path / "y")
    assert (tmp_path / "x" / "frames.mcap").read_bytes() == (tmp_path / "y" / "frames.mcap").read_bytes()
    assert not list((tmp_path / "x").glob(".spool*")) and not list((tmp_path / "x").glob("*.partial"))


def test_rate_flag_and_config_file(make_bag, tmp_path):
    bag = make_bag("jackal-points-lz4", **CASES["jackal-points-lz4"])
    run_salsa("label", bag, "--out", tmp_path / "r5", "--rate", "5")
    frames = inspect_frames(tmp_path / "r5")
    assert min(b["stamp_ns"] - a["stamp_ns"] for a, b in zip(frames, frames[1:])) >= round(1e9 / 5)
    assert_agree(frames, reference(bag, "--rate", "5"))
    cfg = tmp_path / "c.toml"
    cfg.write_text("[label]\ndanger_weight = 8.0\n")
    run_salsa("label", bag, "--out", tmp_path / "c", "--config", cfg)
    weights = {f["tier"]: f["weight"] for f in inspect_frames(tmp_path / "c") if f["tier"]}
    assert weights.get("STOP", 8.0) == 8.0 and weights["NORMAL"] == 1.0
    cfg.write_text("[label]\ndanger_weight = 11.0\n")
    r = run_salsa("label", bag, "--out", tmp_path / "c2", "--config", cfg, check=False)
    assert r.returncode != 0 and "danger_weight" in r.stderr


def test_robot_override_and_detection(make_bag, tmp_path):
    bag = make_bag("spot-points-none", **CASES["spot-points-none"])
    r = run_salsa("label", bag, "--out", tmp_path / "s")
    assert "(spot)" in r.stdout
    r = run_salsa("label", bag, "--out", tmp_path / "j", "--robot", "jackal", check=False)
    assert r.returncode == 1 and "missing topic" in r.stdout + r.stderr and "camera" in r.stderr


def test_generator_profiles_match_the_orchestrator():
    from salsa_testkit.scandgen.profiles import PROFILES

    cfg = json.loads(run_salsa("config", "--json").stdout)
    for name, p in PROFILES.items():
        assert cfg["robot"][name] == p


# The quirks of recorded bags, each in a bag of the same world as QUIRK_BASE: it must label
# exactly as the plain bag does, and as the reference does.
QUIRK_BASE = dict(robot="jackal", compression="lz4", chunk_threshold=256 * 1024)
QUIRKS = {
    "tf1": dict(tf_type="tf/tfMessage"),
    "two-camera-connections": dict(camera_connections=2),
    "image-transport-format": dict(camera_format="rgb8; jpeg compressed bgr8"),
    "late-odometry-overlapping-chunks": dict(late_odometry_s=0.6),
}


def chunk_ranges(bag) -> list[tuple[int, int]]:
    from rosbags.rosbag1 import Reader

    with Reader(bag) as r:
        return [(c.start_time, c.end_time) for c in r.chunk_infos]


@pytest.mark.parametrize("quirk", sorted(QUIRKS))
def test_recorded_bag_quirks_label_as_the_plain_bag(quirk, make_bag, tmp_path):
    plain = make_bag("quirk-plain", **QUIRK_BASE)
    bag = make_bag(f"quirk-{quirk}", **QUIRK_BASE, **QUIRKS[quirk])
    if quirk == "late-odometry-overlapping-chunks":
        ranges = chunk_ranges(bag)
        assert any(b[0] < a[1] for a, b in zip(ranges, ranges[1:])), "the chunks should overlap in time"
    run_salsa("label", plain, "--out", tmp_path / "plain")
    r = run_salsa("label", bag, "--out", tmp_path / "quirk")
    assert "no tf" not in r.stdout + r.stderr, "tf should be read whatever its type"
    ours = inspect_frames(tmp_path / "quirk")
    expected = inspect_frames(tmp_path / "plain")
    for f in ours + expected:
        f.pop("bag")
    assert ours == expected
    assert_agree([dict(f, bag=bag.name) for f in ours], reference(bag))
    if quirk == "image-transport-format":
        with open(tmp_path / "quirk" / "frames.mcap", "rb") as f:
            formats = {CompressedImageFormat.of(m.data) for _, ch, m in make_reader(f).iter_messages() if ch.topic == "/salsa/camera/compressed"}
        assert formats == {"rgb8; jpeg compressed bgr8"}


class CompressedImageFormat:
    @staticmethod
    def of(data: bytes) -> str:
        """The `format` field of a ROS1 sensor_msgs/CompressedImage (after the header)."""
        frame_len = int.from_bytes(data[12:16], "little")
        at = 16 + frame_len
        n = int.from_bytes(data[at : at + 4], "little")
        return data[at + 4 : at + 4 + n].decode()


def test_a_camera_message_that_is_no_image_is_a_located_error(make_bag, tmp_path):
    bag = make_bag("quirk-not-an-image", robot="jackal", seconds=4.0)
    # Every JPEG's start marker turned into something else (the bag is uncompressed).
    raw = bag.read_bytes().replace(b"\xff\xd8\xff\xe0\x00\x10JFIF", b"XYZ\xe0\x00\x10JFIF")
    broken = tmp_path / "broken.bag"
    broken.write_bytes(raw)
    r = run_salsa("label", broken, "--out", tmp_path / "ds", check=False)
    assert r.returncode == 1
    err = r.stdout + r.stderr
    assert "camera data is neither JPEG nor PNG" in err and "/camera/rgb/image_raw/compressed" in err and "record time" in err, err
