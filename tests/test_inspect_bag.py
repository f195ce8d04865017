"""`salsa inspect bag` on recorded bags nobody here made (`../shared/data/real/`), with the
expected figures written from what their README says they hold and counted by `rosbags`
(a reader that is not ours), and on generated SCAND bags, renamed ones and damaged ones."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import pytest
from bagtools import chunks
from conftest import ROOT, inspect_frames, run_salsa
from rosbags.rosbag1 import Reader

REAL = ROOT.parent / "shared" / "data" / "real"


def inspect(*bags, check=True, extra=()) -> list[dict]:
    r = run_salsa("inspect", "bag", *bags, "--json", *extra, check=check)
    return [json.loads(line) for line in r.stdout.splitlines()]


def topics(info: dict) -> dict[str, dict]:
    return {t["topic"]: t for t in info["topics"]}


def counted_by_rosbags(bag: Path) -> dict:
    """Per topic: messages, connections, types and md5s; the first and last record times."""
    with Reader(bag) as r:
        per_topic = Counter(conn.topic for conn, _, _ in r.messages())
        times = [t for _, t, _ in r.messages()]
        conns: dict[str, list] = {}
        for c in r.connections:
            conns.setdefault(c.topic, []).append(c)
    return {
        "topics": {t: {"messages": per_topic[t], "connections": len(cs), "type": cs[0].msgtype.replace("/msg/", "/"), "md5sum": cs[0].digest}
                   for t, cs in conns.items()},
        "start_ns": min(times),
        "end_ns": max(times),
    }


def assert_matches_rosbags(info: dict, bag: Path):
    ref = counted_by_rosbags(bag)
    assert info["start_ns"] == ref["start_ns"] and info["end_ns"] == ref["end_ns"]
    assert math.isclose(info["duration_s"], (ref["end_ns"] - ref["start_ns"]) / 1e9)
    assert info["size_bytes"] == bag.stat().st_size and info["version"] == "2.0"
    ours = topics(info)
    assert set(ours) == set(ref["topics"])
    for t, r in ref["topics"].items():
        o = ours[t]
        assert (o["messages"], o["connections"], o["type"], o["md5sum"]) == (r["messages"], r["connections"], r["type"], r["md5sum"]), t


@pytest.mark.parametrize("name,compression", [("rosbagjs_example.bag", "none"), ("rosbagjs_example-bz2.bag", "bz2"),
                                              ("rosbagjs_example-lz4.bag", "lz4")])
def test_rosbagjs_turtlesim_recording(name, compression):
    bag = REAL / name
    [info] = inspect(bag, extra=["--check"])
    # The README: the same 8,647 messages in each; /tf in the old tf/tfMessage type, split over
    # two connections in the uncompressed one; /tf_static tf2_msgs/TFMessage.
    assert info["messages"] == 8647
    assert set(info["chunks"]["by_compression"]) == {compression}
    t = topics(info)
    assert t["/tf"]["type"] == "tf/tfMessage" and t["/tf_static"]["type"] == "tf2_msgs/TFMessage"
    if compression == "none":
        assert t["/tf"]["connections"] == 2
    assert {"/rosout", "/turtle1/cmd_vel", "/turtle1/pose"} <= set(t)
    assert t["/turtle1/cmd_vel"]["type"] == "geometry_msgs/Twist"
    assert_matches_rosbags(info, bag)
    # /tf's rate is its messages over its span.
    span = (info["end_ns"] - info["start_ns"]) / 1e9
    assert 0.9 * (t["/tf"]["messages"] - 1) / span <= t["/tf"]["mean_rate_hz"]
    # Not a SCAND bag: no profile, and nothing to rename into one (no camera, no odometry).
    r = info["robot"]
    assert r["matches"] is None and r["detected"] is None and not r["suggestions"]
    assert any("no camera topic of any name" in x for x in r["lacking"]) and any("no odometry topic" in x for x in r["lacking"])


def test_unsorted_chunks():
    bag = REAL / "rosbagjs_example-unsorted-chunks.bag"
    [info] = inspect(bag, extra=["--check"])
    assert info["messages"] == 3 and topics(info)["foo"]["type"] == "std_msgs/String"
    assert info["chunks"]["count"] == 3 and info["chunks"]["out_of_order"] >= 1
    assert_matches_rosbags(info, bag)
    human = run_salsa("inspect", "bag", bag).stdout
    assert "start before it" in human


def test_embag_pointclouds_and_odometry():
    bag = REAL / "embag_test.bag"
    [info] = inspect(bag, extra=["--check"])
    # The README: lz4 chunks, 5 PointCloud2 on /luminar_pointcloud, 5 LaserScan, 5 Odometry.
    assert set(info["chunks"]["by_compression"]) == {"lz4"}
    by_type = Counter()
    for t in info["topics"]:
        by_type[t["type"]] += t["messages"]
    assert by_type == {"sensor_msgs/PointCloud2": 5, "sensor_msgs/LaserScan": 5, "nav_msgs/Odometry": 5}
    assert topics(info)["/luminar_pointcloud"]["type"] == "sensor_msgs/PointCloud2"
    assert_matches_rosbags(info, bag)
    r = info["robot"]
    assert r["matches"] is None and any("no camera topic of any name" in x for x in r["lacking"])


def test_nebula_packets():
    bag = REAL / "nebula_vlp16_velodynescan.bag"
    [info] = inspect(bag, extra=["--check"])
    assert info["messages"] == 4 and info["chunks"]["by_compression"] == {"none": 1}
    assert topics(info)["/velodyne_packets"]["type"] == "velodyne_msgs/VelodyneScan"
    assert_matches_rosbags(info, bag)


def test_generated_scand_bag_fits_its_profile(make_bag):
    bag = make_bag("inspect-jackal", robot="jackal", lidar="packets", compression="lz4")
    truth = json.loads(Path(str(bag) + ".world.json").read_text())
    [info] = inspect(bag, extra=["--check"])
    assert_matches_rosbags(info, bag)
    r = info["robot"]
    assert r["detected"] == r["matches"] == "jackal"
    fit = next(p for p in r["profiles"] if p["robot"] == "jackal")
    assert (fit["camera"], fit["odometry"], fit["lidar"]) == (truth["topics"]["camera"], truth["topics"]["odometry"], "/velodyne_packets")
    human = run_salsa("inspect", "bag", bag).stdout
    assert "robot:       jackal" in human and "/velodyne_packets" in human


def renamed(bag: Path, out: Path, renames: dict[str, str]) -> Path:
    """The bag with topics renamed in place (same length; the bag is uncompressed, so every
    connection record, in chunks and in the index, is rewritten)."""
    raw = bag.read_bytes()
    for a, b in renames.items():
        assert len(a) == len(b) and a.encode() in raw
        raw = raw.replace(a.encode(), b.encode())
    out.write_bytes(raw)
    return out


def test_a_bag_that_fits_no_profile_is_pointed_to_the_settings_that_label_it(make_bag, tmp_path):
    bag = make_bag("inspect-renamed-src", robot="jackal", compression="none")
    odd = renamed(bag, tmp_path / "renamed.bag", {"/jackal_velocity_controller/odom": "/wheel_velocity_controller/odom1",
                                                  "/camera/rgb/image_raw/compressed": "/front_cam/rgb/image/compressedX"})
    r = run_salsa("label", odd, "--out", tmp_path / "none", check=False)
    assert r.returncode == 1 and "salsa inspect bag" in r.stdout + r.stderr

    [info] = inspect(odd)
    rb = info["robot"]
    assert rb["matches"] is None and rb["detected"] is None and not rb["lacking"]
    jackal = next(s for s in rb["suggestions"] if s["robot"] == "jackal")
    assert jackal["args"] == "--robot jackal"
    assert 'odometry_topics = ["/wheel_velocity_controller/odom1"]' in jackal["config"]
    assert 'camera_topics = ["/front_cam/rgb/image/compressedX"]' in jackal["config"]
    human = run_salsa("inspect", "bag", odd).stdout
    assert "to label it as a jackal: salsa label BAG --robot jackal --config FILE" in human

    # The suggestion does what it says: the renamed bag labels as the original does.
    cfg = tmp_path / "robot.toml"
    cfg.write_text(jackal["config"])
    run_salsa("label", odd, "--out", tmp_path / "ds", "--robot", "jackal", "--config", cfg)
    run_salsa("label", bag, "--out", tmp_path / "orig")
    a, b = inspect_frames(tmp_path / "ds"), inspect_frames(tmp_path / "orig")
    assert [dict(f, bag=None) for f in a] == [dict(f, bag=None) for f in b] and a


def test_damaged_bags_are_located_and_the_others_still_shown(make_bag, tmp_path):
    good = make_bag("inspect-good", robot="jackal", compression="lz4")
    buf = bytearray(good.read_bytes())
    truncated = tmp_path / "truncated.bag"
    truncated.write_bytes(bytes(buf[: len(buf) * 2 // 3]))
    off, _, _, data_off, data_len = chunks(good)[2]
    for i in range(data_off + 40, data_off + min(data_len, 400)):
        buf[i] ^= 0x5A
    corrupt = tmp_path / "corrupt.bag"
    corrupt.write_bytes(bytes(buf))

    r = run_salsa("inspect", "bag", truncated, good, "--json", check=False)
    assert r.returncode == 1
    out = [json.loads(line) for line in r.stdout.splitlines()]
    assert "truncated" in out[0]["error"] and "truncated.bag" in out[0]["error"] and "past the end" in out[0]["error"]
    assert out[1]["robot"]["matches"] == "jackal"
    # The index of the corrupt bag is intact: only --check, which decompresses, finds it,
    # where `salsa label` would.
    assert inspect(corrupt)[0]["messages"] == inspect(good)[0]["messages"]
    [bad] = inspect(corrupt, check=False, extra=["--check"])
    assert "corrupt chunk" in bad["error"] and f"byte {off}" in bad["error"] and "lz4" in bad["error"], bad
