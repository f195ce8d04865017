"""Bad input: each gets a clear error naming the bag and the place, the other bags of the run
are still labelled, the dataset records the failed bags, and the exit status is 1."""

from __future__ import annotations

import json
import shutil
import struct

import pytest
from bagtools import chunks, records
from conftest import inspect_frames, run_salsa
from rosbags.rosbag1 import Writer

GOOD = dict(robot="jackal", compression="lz4", lidar="points", seconds=6.0, camera_rate=6.0)


@pytest.fixture(scope="module")
def good(make_bag):
    return make_bag("good-lz4", **GOOD)


def damaged(good, tmp_path, name, edit):
    p = tmp_path / name
    buf = bytearray(good.read_bytes())
    edit(buf)
    p.write_bytes(bytes(buf))
    return p


def label_with_good(good, bad, tmp_path):
    """Labels a good and a bad bag together; returns (result, metadata, frames)."""
    out = tmp_path / "ds"
    r = run_salsa("label", good, bad, "--out", out, check=False)
    assert r.returncode == 1, (r.stdout, r.stderr)
    meta = json.loads(run_salsa("inspect", "meta", out, "--json").stdout)
    assert meta["status"] == "partial"
    assert [b["name"] for b in meta["bags"]] == [good.name]
    assert [f["name"] for f in meta["failed_bags"]] == [bad.name]
    frames = inspect_frames(out)
    assert frames and {f["bag"] for f in frames} == {good.name}
    human = run_salsa("inspect", "meta", out).stdout
    assert f"failed bag {bad.name}" in human
    return r, meta, frames


def test_truncated_bag_names_the_offset(good, tmp_path):
    size = good.stat().st_size
    bad = damaged(good, tmp_path, "truncated.bag", lambda b: b.__delitem__(slice(size * 2 // 3, None)))
    r, meta, _ = label_with_good(good, bad, tmp_path)
    err = meta["failed_bags"][0]["error"]
    assert "truncated" in err and "truncated.bag" in err and "past the end" in err, err
    # The index position from the bag header is named.
    (_, _, h, _, _) = next(records(good))
    index_pos = struct.unpack("<Q", h["index_pos"])[0]
    assert f"byte {index_pos}" in err, err
    assert "truncated.bag" in r.stderr


def test_corrupt_chunk_names_the_chunk(good, tmp_path):
    off, _, _, data_off, data_len = chunks(good)[3]

    def edit(b):
        for i in range(data_off + 40, data_off + min(data_len, 400)):
            b[i] ^= 0x5A

    bad = damaged(good, tmp_path, "corrupt.bag", edit)
    _, meta, _ = label_with_good(good, bad, tmp_path)
    err = meta["failed_bags"][0]["error"]
    assert "corrupt chunk" in err and f"byte {off}" in err and "lz4" in err, err


def test_unknown_compression_names_the_chunk(good, tmp_path):
    off, _, h, _, _ = chunks(good)[0]

    def edit(b):
        i = b.index(b"compression=lz4", off)
        b[i : i + 15] = b"compression=zst"

    bad = damaged(good, tmp_path, "zst.bag", edit)
    _, meta, _ = label_with_good(good, bad, tmp_path)
    err = meta["failed_bags"][0]["error"]
    assert '"zst"' in err and f"byte {off}" in err and "none, bz2 or lz4" in err, err


def test_missing_topic_names_what_was_expected(good, tmp_path):
    def rename(old, new):
        def edit(b):
            assert len(old) == len(new)
            n = bytes(b).count(old)
            assert n > 0
            b[:] = bytes(b).replace(old, new)
        return edit

    bad = damaged(good, tmp_path, "nocam.bag", rename(b"/camera/rgb/image_raw/compressed", b"/camera/rgb/image_raw/compresseX"))
    _, meta, _ = label_with_good(good, bad, tmp_path)
    err = meta["failed_bags"][0]["error"]
    assert "missing topic" in err and "/camera/rgb/image_raw/compressed" in err and "camera" in err, err
    # Without its odometry topic the robot cannot be told.
    bad = damaged(good, tmp_path, "noodom.bag", rename(b"/jackal_velocity_controller/odom", b"/jackal_velocity_controller/odoX"))
    r = run_salsa("label", bad, "--out", tmp_path / "x", check=False)
    assert r.returncode == 1 and "cannot tell the robot" in r.stderr and "--robot" in r.stderr
    r = run_salsa("label", bad, "--out", tmp_path / "y", "--robot", "jackal", check=False)
    assert r.returncode == 1 and "missing topic" in r.stderr and "odometry" in r.stderr


def test_empty_bags(good, tmp_path):
    empty = tmp_path / "empty.bag"
    w = Writer(empty)
    w.open()
    w.close()
    _, meta, _ = label_with_good(good, empty, tmp_path)
    err = meta["failed_bags"][0]["error"]
    assert "empty.bag" in err and "empty bag" in err, err
    zero = tmp_path / "zero.bag"
    zero.write_bytes(b"")
    r = run_salsa("label", zero, "--out", tmp_path / "z", check=False)
    assert r.returncode == 1 and "0 bytes" in r.stderr
    notbag = tmp_path / "text.bag"
    notbag.write_text("hello, not a bag at all")
    r = run_salsa("label", notbag, "--out", tmp_path / "t", check=False)
    assert r.returncode == 1 and "not a ROS1 bag" in r.stderr


def test_non_monotonic_odometry(make_bag, good, tmp_path):
    bad = make_bag("backwards", **{**GOOD, "odom_stamp_jump_at": 3.0})
    shutil.copy(bad, tmp_path / "backwards.bag")
    _, meta, _ = label_with_good(good, tmp_path / "backwards.bag", tmp_path)
    err = meta["failed_bags"][0]["error"]
    assert "not monotonic" in err and "/jackal_velocity_controller/odom" in err and "backwards.bag" in err, err


def test_malformed_message_names_topic_and_time(good, tmp_path):
    """An uncompressed bag whose first odometry message is cut short inside its record."""
    from conftest import BagFactory

    BagFactory(tmp_path)("plain", **{**GOOD, "compression": "none"})
    src = tmp_path / "plain.bag"
    buf = bytearray(src.read_bytes())
    off, _, _, data_off, data_len = chunks(src)[0]
    # Find the first message record of connection 0 (odometry) and shorten its length field
    # to 8 bytes, keeping the chunk's framing: the decoder sees a truncated Odometry.
    pos = data_off
    while pos < data_off + data_len:
        (hl,) = struct.unpack_from("<I", buf, pos)
        from bagtools import fields

        h = fields(bytes(buf[pos + 4 : pos + 4 + hl]))
        (dl,) = struct.unpack_from("<I", buf, pos + 4 + hl)
        if h["op"][0] == 0x02 and struct.unpack("<I", h["conn"])[0] == 0:
            break
        pos += 8 + hl + dl
    struct.pack_into("<I", buf, pos + 4 + hl, 8)
    bad = tmp_path / "malformed.bag"
    bad.write_bytes(bytes(buf))
    r = run_salsa("label", bad, "--out", tmp_path / "m", check=False)
    assert r.returncode == 1
    assert "malformed nav_msgs/Odometry" in r.stderr and "/jackal_velocity_controller/odom" in r.stderr, r.stderr
    assert f"chunk at byte {off}" in r.stderr, r.stderr


def test_nan_points_are_dropped_and_counted(good, tmp_path):
    r = run_salsa("label", good, "--out", tmp_path / "n")
    assert "point_non_finite" in r.stdout
    meta = json.loads(run_salsa("inspect", "meta", tmp_path / "n", "--json").stdout)
    assert meta["bags"][0]["skipped"]["point_non_finite"] > 1000
    frames = inspect_frames(tmp_path / "n")
    assert all(f["clearance"] is None or f["clearance"] == f["clearance"] for f in frames)
    assert sum(f["clearance"] is not None for f in frames) >= len(frames) - 2


def test_interrupted_run_leaves_no_complete_looking_dataset(good, tmp_path):
    import signal
    import subprocess

    from conftest import salsa_bin

    big = tmp_path / "copies"
    big.mkdir()
    bags = []
    for i in range(6):
        p = big / f"copy{i}.bag"
        shutil.copy(good, p)
        bags.append(p)
    out = tmp_path / "ds"
    proc = subprocess.Popen([str(salsa_bin()), "label", *map(str, bags), "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    # Kill it as soon as its partial file exists.
    import time

    deadline = time.time() + 30
    while time.time() < deadline and not (out / "frames.mcap.partial").exists():
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert not (out / "frames.mcap").exists()
    r = run_salsa("inspect", "frames", out, check=False)
    assert r.returncode != 0 and "incomplete" in r.stderr
