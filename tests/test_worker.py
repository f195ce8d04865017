"""The worker process over real zenoh sessions on loopback: readiness through its liveliness
token, a real work item from a labelled bag in and pairs out, bad items answered with an error
result (never a crash), and the token gone when the worker dies. Also the local mode."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
import pytest
import zenoh
from conftest import ROOT, run_salsa
from mcap.reader import make_reader

from salsa_testkit.scandgen.profiles import PROFILES
from salsa_workers import _codec
from salsa_workers.relevance import RelevanceConfig
from salsa_workers.worker import zenoh_config

JOB = "test"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture()
def hub():
    """The test's own zenoh session, listening on a loopback port the worker connects to."""
    port = free_port()
    session = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    yield session, f"tcp/127.0.0.1:{port}"
    session.close()


def start_worker(endpoint: str, worker_id: str):
    env = dict(os.environ, PYTHONPATH=str(ROOT / "workers"))
    return subprocess.Popen([sys.executable, "-m", "salsa_workers", "worker", "--connect", endpoint, "--job", JOB, "--id", worker_id],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, text=True)


def alive(session) -> set[str]:
    return {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in session.liveliness().get(f"salsa/{JOB}/alive/*", timeout=2.0) if r.ok}


def wait_alive(session, worker_id: str, proc, timeout=60.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        assert proc.poll() is None, "the worker exited"
        if worker_id in alive(session):
            return
        time.sleep(0.2)
    raise AssertionError(f"{worker_id} never became ready")


def ask(session, worker_id: str, payload: bytes, timeout=120.0) -> dict:
    replies = list(session.get(f"salsa/{JOB}/worker/{worker_id}/work", payload=payload, timeout=timeout))
    assert len(replies) == 1 and replies[0].ok, replies
    return _codec.decode_work_result(replies[0].ok.payload.to_bytes())


@pytest.fixture(scope="module")
def work_items(make_bag, tmp_path_factory):
    """Work items of a labelled generated bag, as the orchestrator makes them."""
    bag = make_bag("worker", robot="jackal", scenario="sidewalk", seconds=8.0, compression="lz4")
    out = tmp_path_factory.mktemp("w") / "ds"
    run_salsa("label", bag, "--out", out)
    cam = PROFILES["jackal"]["camera"]
    # The generator renders through the profile's camera, so here it is known to be right:
    # given as the user's config would give it, the camera alone places the people (the
    # items carry no LiDAR points).
    camera = {"width": cam["width"], "height": cam["height"], "fx": cam["fx"], "fy": cam["fy"], "cx": cam["cx"], "cy": cam["cy"],
              "mount_xyz": cam["mount"]["xyz"], "mount_rpy": cam["mount"]["rpy"], "base_height_m": PROFILES["jackal"]["base_height_m"],
              "intrinsics_source": "config", "mount_source": "config"}
    images, frames = {}, {}
    with open(out / "frames.mcap", "rb") as f:
        for _, ch, m in make_reader(f).iter_messages():
            if ch.topic == "/salsa/frames":
                frames[m.sequence] = _codec.decode_frame(m.data)
            elif ch.topic == "/salsa/camera/compressed":
                images[m.sequence] = m.data
    items = []
    for seq, fr in sorted(frames.items()):
        # The image message's data field is its last: a uint32 length and the JPEG bytes.
        raw = images[seq]
        jpeg = raw[raw.index(b"\xff\xd8"):]
        items.append({"item_id": f"{fr['bag']}/{fr['index']}", "bag": fr["bag"], "frame_index": fr["index"], "stamp_ns": fr["stamp_ns"],
                      "dataset_seed": 7, "waypoints": fr["waypoints"], "camera": camera, "image_format": "jpeg", "image": jpeg, "options_json": "{}",
                      "obstacles_x": [], "obstacles_y": [], "nearby": []})
    # Each item's nearby frames as the orchestrator picks them (SPEC.md, "Work protocol"): the
    # frames nearest -1, +1, -2 and +2 s, so the worker's removals see past its walkers.
    for it in items:
        chosen: list = []
        for offset in (-1e9, 1e9, -2e9, 2e9):
            near = [o for o in items if o is not it and abs(o["stamp_ns"] - it["stamp_ns"]) <= 2e9 and o not in chosen]
            if near:
                chosen.append(min(near, key=lambda o: (abs(o["stamp_ns"] - it["stamp_ns"] - offset), o["stamp_ns"])))
        it["nearby"] = [{"stamp_ns": o["stamp_ns"], "image_format": "jpeg", "image": o["image"]} for o in sorted(chosen, key=lambda o: o["stamp_ns"])]
    return items


def test_worker_makes_pairs_survives_bad_items_and_its_token_dies_with_it(hub, work_items):
    session, endpoint = hub
    proc = start_worker(endpoint, "w1")
    try:
        wait_alive(session, "w1", proc)
        # A frame with a relevant pedestrian (the standing person the path passes).
        results = [ask(session, "w1", _codec.encode_work_item(it)) for it in work_items[4:10]]
        with_pairs = [r for r in results if r["status"] == 0]
        assert with_pairs, [(r["status"], r["reason"]) for r in results]
        r = with_pairs[0]
        assert r["worker_id"] == "w1" and r["item_id"] in {it["item_id"] for it in work_items}
        assert len(r["pairs"]) == 14
        verified = [p for p in r["pairs"] if p["verified"]]
        assert len(verified) >= 7
        for p in verified:
            patch = cv2.imdecode(np.frombuffer(p["patch_png"], np.uint8), cv2.IMREAD_COLOR)
            mask = cv2.imdecode(np.frombuffer(p["mask_png"], np.uint8), cv2.IMREAD_GRAYSCALE)
            x, y, w, h = p["patch"]
            assert patch.shape == (h, w, 3) and mask.shape == (h, w) and set(np.unique(mask)) <= {0, 255}
            assert 0 <= x and x + w <= 1280 and 0 <= y and y + h <= 720 and w * h < 1280 * 720 / 4
            # The patch holds every edited person's box.
            for x0, y0, x1, y1 in p["boxes"]:
                assert x <= x0 and y <= y0 and x1 <= x + w and y1 <= y + h
        for p in r["pairs"]:
            assert p["verified"] or p["drop_reason"]
        people = r["people"]
        assert any(d["relevant"] for d in people)
        # Every verdict and drawn object is typed and names the pair it belongs to.
        variants = {p["variant"] for p in r["pairs"]}
        assert all(v["variant"] in variants and v["role"] in _codec.JUDGE_ROLES for d in people for v in d["judged"])
        assert all(o["variant"] in variants and o["category"] in _codec.OBJECT_CATEGORIES for d in people for o in d["objects"])
        # The worker's identity, as `python -m salsa_workers.identity` computes it for the same
        # (default) configuration, is among its backends: every pair id derives from it.
        mine = json.loads(subprocess.run([sys.executable, "-m", "salsa_workers.identity"], capture_output=True, text=True, check=True).stdout)
        backends = json.loads(r["backends_json"])
        assert {"detector", "segmenter", "editor", "identity"} == set(backends)
        assert backends["identity"] == {"name": "worker", "version": mine["digest"], "weights": None}
        no = [x for x in results if x["status"] in (1, 2)]
        assert all(x["reason"] in ("no_people", "no_relevant_people") and x["pairs"] == [] for x in no)

        # An item of a build whose workers grow the hole by another share: refused, naming the
        # key, rather than answered with this worker's pixels.
        other = json.loads(json.dumps(mine["identity"]))
        other["config"]["editor"]["removal_grow"] = 0.1
        refused = ask(session, "w1", _codec.encode_work_item({**work_items[5], "options_json": json.dumps({"identity": other})}))
        assert refused["status"] == 3 and refused["reason"].startswith(_codec.IDENTITY_MISMATCH), refused["reason"]
        assert "config.editor.removal_grow: 0.05 here, 0.1 in the build" in refused["reason"], refused["reason"]
        same = ask(session, "w1", _codec.encode_work_item({**work_items[5], "options_json": json.dumps({"identity": mine["identity"]})}))
        assert same["status"] != 3, same["reason"]

        # Malformed bytes, then an undecodable image: error results, and the worker goes on.
        bad = ask(session, "w1", b"\x00\x01garbage")
        assert bad["status"] == 3 and "malformed work item" in bad["reason"]
        broken = dict(work_items[5], image=b"\xff\xd8 not really a jpeg")
        bad = ask(session, "w1", _codec.encode_work_item(broken))
        assert bad["status"] == 3 and "does not decode" in bad["reason"] and bad["item_id"] == broken["item_id"]
        again = ask(session, "w1", _codec.encode_work_item(work_items[4 + results.index(r)]))
        assert again["status"] == 0 and [p["pair_id"] for p in again["pairs"]] == [p["pair_id"] for p in r["pairs"]]
        # Same item, same pixels.
        assert [(p["patch"], p["patch_png"]) for p in again["pairs"]] == [(p["patch"], p["patch_png"]) for p in r["pairs"]]
        # The nearby frames' bytes left out, as the orchestrator sends them (SPEC.md, "Work
        # protocol"): the worker asks for each on `salsa/J/nearby` as it removes someone, and
        # makes the same pixels (that the frames then fill holes, test_clean_plate.py's build
        # shows); an answer refused is an error result that names the frame.
        item = work_items[4 + results.index(r)]
        asked: list[str] = []
        refuse = []

        def serve_nearby(q):
            request = q.payload.to_bytes().decode()
            asked.append(request)
            item_id, k = request.rsplit("/", 1)
            if refuse:
                q.reply_err(f"no frame for {request}")
                return
            q.reply(q.key_expr, next(i for i in work_items if i["item_id"] == item_id)["nearby"][int(k)]["image"])

        nearby_queryable = session.declare_queryable(f"salsa/{JOB}/nearby", serve_nearby)
        try:
            bare = {**item, "nearby": [{**n, "image": b""} for n in item["nearby"]]}
            fetched = ask(session, "w1", _codec.encode_work_item(bare))
            assert sorted(asked) == [f"{item['item_id']}/{k}" for k in range(len(item["nearby"]))] and len(item["nearby"]) == 4
            assert [(p["pair_id"], p["patch_png"], p["real_fill_share"]) for p in fetched["pairs"]] == \
                [(p["pair_id"], p["patch_png"], p["real_fill_share"]) for p in r["pairs"]]
            refuse.append(True)
            refused_nearby = ask(session, "w1", _codec.encode_work_item(bare))
            assert refused_nearby["status"] == 3 and f"nearby frame {item['item_id']}/0: the orchestrator says: no frame" in refused_nearby["reason"], \
                refused_nearby["reason"]
            # An item nobody is removed from (a calibration pass's: decisions only) asks for nothing.
            asked.clear()
            refuse.clear()
            quiet = ask(session, "w1", _codec.encode_work_item({**bare, "options_json": json.dumps({"people_only": True})}))
            assert quiet["status"] == 0 and quiet["pairs"] == [] and asked == [], (quiet["status"], asked)
        finally:
            nearby_queryable.undeclare()
        # The same thresholds as work options (SPEC.md, "Work protocol": `relevance`): the same
        # result, the leftover-limbs check and every other setting of the worker kept.
        defaults = json.loads(json.dumps(asdict(RelevanceConfig())))
        item = work_items[4 + results.index(r)]
        optioned = ask(session, "w1", _codec.encode_work_item({**item, "options_json": json.dumps({"relevance": defaults})}))
        assert optioned["people"] == r["people"] and any(v["role"] == "remains" for d in r["people"] for v in d["judged"])
        assert [(p["pair_id"], p["patch_png"], p["verified"], p["drop_reason"]) for p in optioned["pairs"]] == \
            [(p["pair_id"], p["patch_png"], p["verified"], p["drop_reason"]) for p in r["pairs"]]
        assert proc.poll() is None
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    deadline = time.time() + 20
    while "w1" in alive(session) and time.time() < deadline:
        time.sleep(0.2)
    assert "w1" not in alive(session)


def test_worker_heartbeats_name_the_item_in_progress_and_stop_with_the_worker(hub, work_items):
    """SPEC.md, "Work protocol": beats every HEARTBEAT_SECS on salsa/J/progress/W, naming the
    item while it is processed and nothing between items; none once the worker is killed."""
    session, endpoint = hub
    beats: list[tuple[float, str]] = []
    sub = session.declare_subscriber(f"salsa/{JOB}/progress/w2", lambda s: beats.append((time.time(), s.payload.to_bytes().decode())))
    proc = start_worker(endpoint, "w2")
    try:
        wait_alive(session, "w2", proc)
        time.sleep(2.5 * _codec.HEARTBEAT_SECS)
        idle = [b for _, b in beats]
        assert idle and set(idle) == {""}, idle
        item = work_items[5]
        ask(session, "w2", _codec.encode_work_item(item))
        named = [b for _, b in beats if b]
        assert named and set(named) == {item["item_id"]}, named
        time.sleep(1.5 * _codec.HEARTBEAT_SECS)
        assert beats[-1][1] == "", "between items the beats name nothing"
        gaps = [b - a for (a, _), (b, _) in zip(beats, beats[1:])]
        assert max(gaps) < 3 * _codec.HEARTBEAT_SECS, gaps
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    time.sleep(0.5)
    n = len(beats)
    time.sleep(2.5 * _codec.HEARTBEAT_SECS)
    assert len(beats) == n, "a killed worker does not beat"
    sub.undeclare()


def test_worker_needs_an_endpoint():
    r = subprocess.run([sys.executable, "-m", "salsa_workers", "worker"], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT / "workers")))
    assert r.returncode != 0 and "--connect" in r.stderr


def test_local_mode_writes_pairs_for_a_video_frame(tmp_path):
    cam = {"width": 768, "height": 576, "fx": 700.0, "fy": 700.0, "cx": 384.0, "cy": 288.0, "mount_xyz": [0, 0, 7.0], "mount_rpy": [0, 0.5, 0],
           "base_height_m": 0.0}
    r = subprocess.run([sys.executable, "-m", "salsa_workers", "local", str(ROOT.parent / "shared" / "data" / "vtest.avi"), "--frame", "0",
                        "--out", str(tmp_path), "--camera", json.dumps(cam), "--waypoints", json.dumps([[2.0 * i, 0, 0] for i in range(1, 9)]),
                        "--config", str(ROOT / "tests" / "fixtures" / "worker_everyone_relevant.toml")],
                       capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT / "workers")), timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["pairs"] >= 10
    frame = json.loads((tmp_path / "frame.json").read_text())
    dirs = [d for d in tmp_path.iterdir() if d.is_dir()]
    assert len(dirs) == summary["pairs"] == len(frame["pairs"])
    for d in dirs:
        meta = json.loads((d / "pair.json").read_text())
        assert meta["pair_id"] == d.name and meta["verified"]
        for f in ("original.png", "edited.png", "mask.png"):
            assert cv2.imread(str(d / f)) is not None


def test_a_patch_holds_every_changed_pixel_the_mask_and_the_boxes():
    """SPEC.md, "Patches": the stored rectangle is the bounding box of the changed pixels (a
    single channel's change counts), of the mask grown by verification's dilation, and of the
    edited people's boxes, clipped to the frame."""
    from salsa_workers.worker import patch_rect

    original = np.random.default_rng(0).integers(0, 255, (72, 128, 3), dtype=np.uint8)
    edited = original.copy()
    edited[10:20, 30:35] = 0
    edited[15, 70, 2] ^= 1  # one channel of one pixel, far right of the rest
    mask = np.zeros((72, 128), np.uint8)
    mask[11:19, 31:34] = 255
    assert patch_rect(original, edited, mask, [[30.5, 10.2, 34.0, 19.0]]) == (27, 7, 47, 16)
    # Nothing changed (the contrast variant "original"): the person's box.
    assert patch_rect(original, original, np.zeros_like(mask), [[100.2, 60.5, 140.0, 80.0]]) == (100, 60, 28, 12)


def test_the_identity_holds_the_workers_own_source(tmp_path):
    """The package's code decides pixels and changes without its version: the identity holds
    the digest of its Python source, which a copy of the files keeps, bytecode caches do not
    change, and an edit does."""
    import shutil

    from salsa_workers import identity

    package = Path(identity.__file__).resolve().parent
    record = identity.worker_identity(None)
    assert record["code"] == identity.source_digest(package)
    copy = tmp_path / "salsa_workers"
    shutil.copytree(package, copy, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    assert identity.source_digest(copy) == record["code"]
    (copy / "__pycache__").mkdir()
    (copy / "__pycache__" / "pairs.cpython-311.pyc").write_bytes(b"a cache")
    assert identity.source_digest(copy) == record["code"]
    edited = copy / "person_edits.py"
    edited.write_text(edited.read_text() + "\n# an edit\n")
    assert identity.source_digest(copy) != record["code"]
