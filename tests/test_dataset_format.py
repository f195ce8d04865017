"""The dataset reads with the stock Python `mcap` reader and `mcap-ros1-support` decoders
alone (no salsa code), carries the camera's JPEG bytes untouched, and its metadata says what
built it from which bags."""

from __future__ import annotations

import hashlib
import json
import math

from conftest import inspect_frames, run_salsa
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory
from rosbags.rosbag1 import Reader


def test_stock_reader_decodes_every_channel(make_bag, tmp_path):
    bag = make_bag("fmt-lz4", robot="jackal", compression="lz4", seconds=6.0)
    run_salsa("label", bag, "--out", tmp_path / "ds")
    path = tmp_path / "ds" / "frames.mcap"
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding) for c in summary.channels.values()}
        assert topics == {
            "/salsa/camera/compressed": ("ros1", "sensor_msgs/CompressedImage", "ros1msg"),
            "/salsa/frames": ("ros1", "salsa_msgs/Frame", "ros1msg"),
            "/salsa/obstacles": ("ros1", "salsa_msgs/Obstacles", "ros1msg"),
        }
        images, frames, obstacles = {}, {}, {}
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            if channel.topic == "/salsa/camera/compressed":
                assert decoded.format == "jpeg"
                images[message.sequence] = (decoded.header.stamp.to_nsec(), bytes(decoded.data))
            elif channel.topic == "/salsa/obstacles":
                obstacles[message.sequence] = decoded
            else:
                frames[message.sequence] = decoded
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert set(images) == set(frames) and len(frames) >= 5
    # Obstacles for exactly the frames with a scan, within the radius, as many x as y.
    assert set(obstacles) == {s for s, f in frames.items() if f.scan_stamp_ns >= 0} and obstacles
    for s, o in obstacles.items():
        assert (o.bag, o.index) == (frames[s].bag, frames[s].index) and len(o.x) == len(o.y) > 0
        assert max(x * x + y * y for x, y in zip(o.x, o.y)) <= o.radius_m ** 2 + 1e-3

    # The JPEG bytes are the source bag's, byte for byte.
    with Reader(bag) as r:
        conn = [c for c in r.connections if c.topic == "/camera/rgb/image_raw/compressed"]
        source = {}
        from salsa_testkit.scandgen.bag import typestore

        ts = typestore()
        for c, t, raw in r.messages(connections=conn):
            source[t] = hashlib.sha256(bytes(ts.deserialize_ros1(raw, c.msgtype).data)).hexdigest()
    for seq, (stamp, jpeg) in images.items():
        assert frames[seq].stamp_ns == stamp
        assert hashlib.sha256(jpeg).hexdigest() == source[stamp]
        assert jpeg[:2] == b"\xff\xd8"

    # The decoded frames say what `salsa inspect` says.
    by_index = {f["index"]: f for f in inspect_frames(tmp_path / "ds")}
    for d in frames.values():
        j = by_index[d.index]
        assert j["stamp_ns"] == d.stamp_ns
        assert [[w.x, w.y, w.yaw] for w in d.waypoints] == j["waypoints"]
        if j["clearance"] is None:
            assert math.isnan(d.clearance) and d.tier == -1 and d.oracle_index == -1 and len(d.target) == 0
        else:
            assert d.clearance == j["clearance"]
            assert d.tier == {"NORMAL": 0, "SLOW_AVOID": 1, "STOP": 2, None: -1}[j["tier"]]

    m = meta["salsa.dataset"]
    assert m["format_version"] == "3.1" and m["status"] == "complete" and m["tool_version"].startswith("salsa ")
    bags = json.loads(m["bags"])
    assert bags[0]["name"] == bag.name and bags[0]["size"] == bag.stat().st_size
    import blake3  # noqa: F401  (installed with the test extras)

    assert bags[0]["blake3"] == blake3.blake3(bag.read_bytes()).hexdigest()
    assert json.loads(m["config"])["label"]["rate_hz"] == 3.0
    assert json.loads(m["failed_bags"]) == []


def test_stock_reader_decodes_every_channel_of_a_built_dataset(built_dataset):
    """Both files of a built dataset, every channel, with the stock reader and its ros1
    decoder alone: no code of this project."""
    from mcap.reader import make_reader
    from mcap_ros1.decoder import DecoderFactory

    seen = {}
    for name in ("frames.mcap", "pairs.mcap"):
        with open(built_dataset / name, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            channels = {c.topic for c in reader.get_summary().channels.values()}
            for _, ch, _m, msg in reader.iter_decoded_messages():
                seen.setdefault(ch.topic, []).append(msg)
            assert channels == {t for t in seen if t in channels}, (name, channels - set(seen))
    assert set(seen) == {"/salsa/camera/compressed", "/salsa/frames", "/salsa/obstacles", "/salsa/pairs", "/salsa/pairs/patch", "/salsa/pairs/mask", "/salsa/people"}
    assert all(bytes(m.data[:8]) == b"\x89PNG\r\n\x1a\n" for m in seen["/salsa/pairs/patch"] + seen["/salsa/pairs/mask"])
    assert {m.header.frame_id for m in seen["/salsa/pairs/patch"]} == {p.pair_id for p in seen["/salsa/pairs"]}
    # The patch fields, decoded from the schema in the file: a rectangle inside the frame,
    # the size of the patch PNG (IHDR: width and height, big-endian, at bytes 16..24).
    for p, patch in zip(seen["/salsa/pairs"], seen["/salsa/pairs/patch"]):
        size = (int.from_bytes(bytes(patch.data[16:20]), "big"), int.from_bytes(bytes(patch.data[20:24]), "big"))
        assert (p.patch_width, p.patch_height) == size and p.patch_x + p.patch_width <= 1280 and p.patch_y + p.patch_height <= 720
    assert all(p.kind in ("object", "appearance", "contrast") and p.verified for p in seen["/salsa/pairs"])
    assert len(seen["/salsa/people"]) == len(seen["/salsa/frames"])


def test_a_flipped_byte_in_a_chunk_is_located_by_every_reader_path(built_dataset, tmp_path):
    """Issue 22: the chunks' CRC32s are checked. A byte flipped in the middle of a chunk of
    either file (found by the stock mcap reader's chunk index) stops every reader (the CLI
    verbs and the Python reader, all through Dataset::open) with the file and the chunk's
    byte; the same files unflipped read."""
    import shutil

    from salsa_workers.reader import open_dataset

    for name in ("frames.mcap", "pairs.mcap"):
        ds = tmp_path / name.split(".")[0]
        shutil.copytree(built_dataset, ds, ignore=shutil.ignore_patterns(".build"))
        with open(ds / name, "rb") as f:
            chunk = make_reader(f).get_summary().chunk_indexes[0]
        data = bytearray((ds / name).read_bytes())
        data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x01
        (ds / name).write_bytes(bytes(data))
        where = f"byte {chunk.chunk_start_offset}: the chunk's CRC32"
        for verb in (["inspect", "frames", ds], ["inspect", "pairs", ds], ["export", ds, "--out", tmp_path / f"export-{name}"]):
            r = run_salsa(*verb, check=False)
            assert r.returncode != 0 and str(ds / name) in r.stderr and where in r.stderr, (verb, r.stderr[-1000:])
        try:
            open_dataset(ds)
            raise AssertionError("the Python reader read a damaged file")
        except ValueError as e:
            assert where in str(e) and name in str(e), e
        data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x01
        (ds / name).write_bytes(bytes(data))
        assert open_dataset(ds) is not None and run_salsa("inspect", "frames", ds).returncode == 0


def test_a_bag_s_camera_info_is_recorded_with_its_bag(make_bag, tmp_path):
    """Issue 24: the camera's own intrinsics, where the bag has `sensor_msgs/CameraInfo`, are
    the dataset's record of that bag (a build prefers them over the profile's model; the
    Rust test build_items.rs checks the items carry them). Read back with the stock reader
    and compared with what rosbags wrote."""
    info = {"width": 1280, "height": 720, "fx": 905.5, "fy": 903.25, "cx": 652.0, "cy": 371.5, "d": [-0.31, 0.11, 0.0, 0.001, 0.0]}
    bag = make_bag("fmt-camera-info", robot="jackal", seconds=3.0, camera_info=info)
    with Reader(bag) as r:
        [conn] = [c for c in r.connections if c.msgtype == "sensor_msgs/msg/CameraInfo"]
        assert conn.topic == "/camera/rgb/camera_info"
    plain = make_bag("fmt-plain-info", robot="jackal", seconds=3.0)
    run_salsa("label", bag, plain, "--out", tmp_path / "ds")
    with open(tmp_path / "ds" / "frames.mcap", "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    bags = {b["name"]: b for b in json.loads(meta["salsa.dataset"]["bags"])}
    got = bags[bag.name]["camera_info"]
    assert got["topic"] == "/camera/rgb/camera_info" and got["distortion_model"] == "plumb_bob"
    assert {k: got[k] for k in info} == info
    assert "camera_info" not in bags[plain.name]
