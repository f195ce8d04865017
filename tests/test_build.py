"""`salsa build` with real worker processes over zenoh on loopback, and its faults: workers
killed with SIGKILL mid-build (once, and again and again), a worker that freezes, one that
answers malformed bytes, results delivered twice, workers three times slower than the
heartbeat timeout, the orchestrator killed and started again. Each build must end with the
same pair ids and content hashes as a clean build of the same bag: nothing lost, nothing
doubled. The faults that turn on time (a frozen worker, a killed one, workers slower than the
heartbeat timeout) are tested with every core kept busy by other processes (`busy_machine`):
no test depends on a frame finishing within a fixed time."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import BAG, inspect_frames, run_salsa, salsa_bin
from mcap.reader import make_reader
from test_worker import free_port


def stored_pairs(dataset, image_topic="/salsa/pairs/patch") -> dict[str, tuple[bytes, bytes]]:
    """pair_id -> (the stored patch PNG, or the whole edited PNG of a 1.x file; the mask PNG),
    read with the stock reader."""
    ids, images, masks = {}, {}, {}
    with open(dataset / "pairs.mcap", "rb") as f:
        for _, ch, m in make_reader(f).iter_messages():
            if ch.topic == "/salsa/pairs":
                # The record's first field: a uint32 length, then the pair id.
                n = int.from_bytes(m.data[:4], "little")
                ids[m.sequence] = m.data[4:4 + n].decode()
            elif ch.topic in (image_topic, "/salsa/pairs/mask"):
                png = bytes(m.data[m.data.index(b"\x89PNG"):])
                (masks if ch.topic.endswith("mask") else images)[m.sequence] = png
    assert set(ids) == set(images) == set(masks)
    out = {ids[s]: (images[s], masks[s]) for s in ids}
    assert len(out) == len(ids), "a pair id appears twice"
    return out


def pair_content(dataset) -> dict[str, tuple[str, str]]:
    """pair_id -> (sha256 of the patch PNG, sha256 of the mask PNG)."""
    return {k: (hashlib.sha256(p).hexdigest(), hashlib.sha256(m).hexdigest()) for k, (p, m) in stored_pairs(dataset).items()}


def decoded(png: bytes, flags):
    import cv2
    import numpy as np

    return cv2.imdecode(np.frombuffer(png, np.uint8), flags)


def config(tmp_path, **build) -> str:
    lines = ["[build]"] + [f"{k} = {json.dumps(v)}" for k, v in build.items()]
    p = tmp_path / "salsa.toml"
    p.write_text("\n".join(lines) + "\n")
    return str(p)


def start_build(bag, out, *args, env=None):
    return subprocess.Popen([str(salsa_bin()), "build", str(bag), "--out", str(out), *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


@pytest.fixture
def busy_machine():
    """Every core kept busy by another process for the test's length (each stops by itself
    after 20 minutes at the latest): what a shared CI machine or a training host looks like."""
    burn = "import time\nend = time.time() + 1200\nwhile time.time() < end:\n    pass\n"
    burners = [subprocess.Popen([sys.executable, "-c", burn]) for _ in range(os.cpu_count() or 2)]
    try:
        yield
    finally:
        for b in burners:
            b.kill()
            b.wait()


def events_of(stderr: str) -> list[dict]:
    return [json.loads(line) for line in stderr.splitlines() if line.startswith("{")]


def hand_worker(endpoint, job, wid, fault):
    """A real worker with a fault (salsa_testkit.faulty_worker), started by hand."""
    return subprocess.Popen([sys.executable, "-m", "salsa_testkit.faulty_worker", fault, "--connect", endpoint, "--job", job, "--id", wid],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def finish(proc, timeout=600):
    out, err = proc.communicate(timeout=timeout)
    if proc.returncode != 0:
        events = [l for l in err.splitlines() if l.startswith("{") and '"event":"send"' not in l and '"event":"result"' not in l]
        text = [l for l in err.splitlines() if not l.startswith("{")]
        raise AssertionError(f"exit {proc.returncode}\nstdout:\n{out}\nstderr:\n" + "\n".join(text[-30:] + events[-40:]))
    return out, err


def journaled(out) -> int:
    d = out / ".build" / "results"
    return len(list(d.glob("*.result"))) if d.exists() else 0


def wait_journaled(out, n, proc, timeout=300):
    """Until n frames are journaled (or the build ends, or the time is up)."""
    deadline = time.time() + timeout
    while journaled(out) < n and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)


@pytest.fixture(scope="module")
def bag(make_bag):
    return make_bag("build", **BAG)


@pytest.fixture(scope="module")
def clean(clean_build):
    """The clean build of `bag`: (dataset, pair content, stdout)."""
    _, out, stdout = clean_build
    content = pair_content(out)
    assert len(content) >= 20
    return out, content, stdout


@pytest.fixture(scope="module")
def short_bag(make_bag):
    """Four frames with people: enough for a fault to strike mid-build, and a quarter of the
    8 s bag's model time on each of the many builds the fault tests make."""
    return make_bag("short", robot="jackal", scenario="sidewalk", seconds=4.0, camera_rate=10.0, compression="lz4")


@pytest.fixture(scope="module")
def short_clean(short_bag, tmp_path_factory):
    """The short bag's clean build with two local workers: (dataset, pair content, frames)."""
    out = tmp_path_factory.mktemp("short-clean") / "ds"
    r = run_salsa("build", short_bag, "--out", out, "--workers", "2")
    content = pair_content(out)
    frames = int(r.stdout.split("total: frames ", 1)[1].split(" ", 1)[0])
    assert frames >= 4 and len(content) >= 10, r.stdout
    return out, content, frames


def test_clean_build_writes_pairs_people_and_export(clean, tmp_path):
    out, content, stdout = clean
    assert "frames 14" in stdout and "retries 0" in stdout
    frames = inspect_frames(out)
    assert all(isinstance(f["people"], list) for f in frames)
    relevant = [f for f in frames if any(p["relevant"] for p in f["people"])]
    assert relevant
    pairs = [json.loads(l) for l in run_salsa("inspect", "pairs", out, "--json").stdout.splitlines()]
    assert {p["pair_id"] for p in pairs} == set(content)
    need = {"pair_id", "kind", "bag", "frame_index", "stamp_ns", "category", "attributes", "contrast", "boxes", "path_distance",
            "saliency", "prompt_id", "backends", "seed", "psnr_outside_mask", "verified"}
    for p in pairs:
        assert need <= set(p) and p["verified"] and p["kind"] in ("object", "appearance", "contrast")
        assert (p["category"] is None) == (p["kind"] != "object")
        assert (p["contrast"] is None) == (p["kind"] != "contrast")
        assert {"detector", "segmenter", "editor"} <= set(p["backends"])
    assert {(p["bag"], p["frame_index"]) for p in pairs} <= {(f["bag"], f["index"]) for f in relevant}
    exp = tmp_path / "export"
    run_salsa("export", out, "--out", exp, "--kind", "object", "--limit", "5")
    dirs = sorted(exp.iterdir())
    assert len(dirs) == 5
    import cv2
    import numpy as np

    stored = stored_pairs(out)
    for d in dirs:
        meta = json.loads((d / "pair.json").read_text())
        assert meta["kind"] == "object" and meta["pair_id"] == d.name
        o, e, m = (cv2.imread(str(d / f), cv2.IMREAD_UNCHANGED) for f in ("original.png", "edited.png", "mask.png"))
        assert o.shape == e.shape == (720, 1280, 3) and m.shape == (720, 1280)
        # SPEC.md, "Patches": inside the patch the stored pixels (decoded by OpenCV, not by
        # salsa), outside it the original exactly; the mask likewise.
        x, y, w, h = (meta["patch"][k] for k in ("x", "y", "width", "height"))
        patch, patch_mask = decoded(stored[d.name][0], cv2.IMREAD_COLOR), decoded(stored[d.name][1], cv2.IMREAD_GRAYSCALE)
        assert patch.shape[:2] == (h, w) and w * h < 0.25 * 1280 * 720
        assert np.array_equal(e[y:y + h, x:x + w], patch) and np.array_equal(m[y:y + h, x:x + w], patch_mask)
        outside = np.ones((720, 1280), bool)
        outside[y:y + h, x:x + w] = False
        assert np.array_equal(o[outside], e[outside]) and not m[outside].any()
        assert m.any() and not np.array_equal(o, e)


def test_same_build_with_one_worker_gives_the_same_pairs(short_bag, short_clean, tmp_path):
    out = tmp_path / "one"
    run_salsa("build", short_bag, "--out", out, "--workers", "1")
    assert pair_content(out) == short_clean[1]
    before = (out / "pairs.mcap").read_bytes()
    again = run_salsa("build", short_bag, "--out", out, "--workers", "1")
    assert "is up to date" in again.stderr
    assert (out / "pairs.mcap").read_bytes() == before
    # From scratch again, one worker of the same id: the same file, byte for byte.
    fresh = tmp_path / "fresh"
    run_salsa("build", short_bag, "--out", fresh, "--workers", "1")
    assert (fresh / "pairs.mcap").read_bytes() == before


def test_a_1_1_build_stores_whole_frames_and_the_same_pairs(short_bag, short_clean, tmp_path):
    """Issue 12: the 1.x layout (`pair_format = "1.1"`) and 2.0 of the same bag have the same
    pair ids; exported, the same original.png, the same edited.png inside every patch, and
    2.0's edited.png is its original outside the patch. Read with the stock reader and
    OpenCV as well as salsa's own readers."""
    import cv2
    import numpy as np

    from salsa_workers.reader import open_dataset

    out = tmp_path / "v1"
    run_salsa("build", short_bag, "--out", out, "--workers", "2", "--config", config(tmp_path, pair_format="1.1"))
    with open(out / "pairs.mcap", "rb") as f:
        r = make_reader(f)
        topics = {ch.topic for ch in r.get_summary().channels.values()}
        build = {m.name: m.metadata for m in r.iter_metadata()}["salsa.build"]
    assert "/salsa/pairs/edited" in topics and "/salsa/pairs/patch" not in topics and build["format_version"] == "1.1"
    v1, v2 = stored_pairs(out, image_topic="/salsa/pairs/edited"), stored_pairs(short_clean[0])
    assert set(v1) == set(v2)
    exports = {}
    for name, ds in (("v1", out), ("v2", short_clean[0])):
        run_salsa("export", ds, "--out", tmp_path / f"export-{name}")
        exports[name] = tmp_path / f"export-{name}"
    for pid in sorted(v2):
        d1, d2 = exports["v1"] / pid, exports["v2"] / pid
        meta = json.loads((d2 / "pair.json").read_text())
        x, y, w, h = (meta["patch"][k] for k in ("x", "y", "width", "height"))
        assert json.loads((d1 / "pair.json").read_text())["patch"] is None
        o1, o2 = (cv2.imread(str(d / "original.png"), cv2.IMREAD_COLOR) for d in (d1, d2))
        e1, e2 = (cv2.imread(str(d / "edited.png"), cv2.IMREAD_COLOR) for d in (d1, d2))
        m1, m2 = (cv2.imread(str(d / "mask.png"), cv2.IMREAD_GRAYSCALE) for d in (d1, d2))
        assert np.array_equal(o1, o2), pid
        assert np.array_equal(e1[y:y + h, x:x + w], e2[y:y + h, x:x + w]) and np.array_equal(m1, m2), pid
        # 1.x stored the whole edited image as it was: the very pixels the export writes.
        assert np.array_equal(e1, decoded(v1[pid][0], cv2.IMREAD_COLOR)), pid
        outside = np.ones(o2.shape[:2], bool)
        outside[y:y + h, x:x + w] = False
        assert np.array_equal(e2[outside], o2[outside]), pid
        # 1.x's edited image outside the patch is the worker's decode of the JPEG.
        assert np.abs(e1[outside].astype(int) - o1[outside].astype(int)).max() <= 12, pid
    # The Python reader rebuilds both alike.
    a, b = open_dataset(out).pairs(), open_dataset(short_clean[0]).pairs()
    for pid in sorted(v2)[:4]:
        pa, pb = a.by_id(pid), b.by_id(pid)
        assert np.array_equal(pa["original"], pb["original"]) and np.array_equal(pa["mask"], pb["mask"])
        x, y, w, h = (pb["meta"]["patch"][k] for k in ("x", "y", "width", "height"))
        assert np.array_equal(pa["edited"][y:y + h, x:x + w], pb["edited"][y:y + h, x:x + w])
    # People: JSON text in 1.1 (the stock reader sees a string), the same typed records through
    # salsa's reader from either layout (1.x lists verdicts and objects in variant order).
    from mcap_ros1.decoder import DecoderFactory

    with open(out / "pairs.mcap", "rb") as f:
        stored = [m for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/salsa/people"])]
    assert stored and all(isinstance(json.loads(m.people_json), list) for m in stored)
    ha, hb = open_dataset(out), open_dataset(short_clean[0])

    def people(ds, key):
        found = ds.handle.frame_people(*key)
        for d in found:
            d["judged"] = sorted(d["judged"], key=lambda v: (v["variant"], v["judge"]))
            d["objects"] = sorted(d["objects"], key=lambda o: o["variant"])
        return found

    keys = hb.frames().keys
    assert ha.frames().keys == keys and any(people(hb, k) for k in keys)
    assert all(people(ha, k) == people(hb, k) for k in keys)
    assert any(d["judged"] for k in keys for d in people(ha, k))
    total = {name: sum(len(p) + len(m) for p, m in pairs.values()) for name, pairs in (("v1", v1), ("v2", v2))}
    # Bytes follow the patch's area (bench/patch_bench.py measures it): these close people's
    # patches cover about a tenth of the frame.
    assert total["v2"] < 0.4 * total["v1"], total


def test_worker_killed_mid_build(short_bag, short_clean, tmp_path, busy_machine):
    out = tmp_path / "killed"
    proc = start_build(short_bag, out, "--workers", "2", "--config", config(tmp_path, job="kill"))
    wait_journaled(out, 1, proc)
    killed = subprocess.run(["pkill", "-KILL", "-f", "--", "--id kill-w0 "], check=False)
    assert killed.returncode == 0, "no worker process matched"
    stdout, _ = finish(proc)
    assert pair_content(out) == short_clean[1]


@pytest.mark.parametrize("fault", ["hang-after:1", "garbage-after:0", "duplicate", "wrong-ids"])
def test_faulty_hand_started_worker(short_bag, short_clean, tmp_path, fault, request):
    if fault.startswith("hang"):
        # Only the frozen worker is found by time (its heartbeats stop): on a busy machine.
        request.getfixturevalue("busy_machine")
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    job = "fault" + fault.split("-")[0].split(":")[0]
    out = tmp_path / "ds"
    # The faulty worker first: it waits for the orchestrator's endpoint and is ready before
    # the good local worker, so for a while it is the only worker there is.
    bad = hand_worker(endpoint, job, "bad", fault)
    # A short heartbeat timeout, so that the frozen worker's items come back soon; the good
    # worker's frames, slow on a busy machine, stay its own however long they take.
    proc = start_build(short_bag, out, "--workers", "1", "--listen", endpoint, "-v", "--config", config(tmp_path, job=job, heartbeat_timeout_secs=8.0))
    try:
        stdout, stderr = finish(proc)
    finally:
        bad.kill()
        bad.wait()
    assert pair_content(out) == short_clean[1]
    events = events_of(stderr)
    kinds = {e["event"] for e in events if e.get("worker") == "bad"}
    assert "worker_ready" in kinds, kinds
    good = [e for e in events if e.get("worker", "bad") != "bad" and e["event"] in ("lost", "worker_benched", "malformed")]
    assert not good, f"the good worker lost items or was benched: {good}"
    assert f"frames {short_clean[2]} (" in stdout and "failed 0" in stdout, stdout
    if fault.startswith("hang"):
        # Its heartbeats stopped with its item: taken back within the timeout, the item it
        # was working on charged one death, the queued one nothing.
        lost = [e for e in events if e.get("worker") == "bad" and e["event"] == "lost"]
        assert lost and {e["cause"] for e in lost} == {"heartbeat_stopped"}, lost
    elif fault.startswith("garbage"):
        assert "malformed" in kinds, kinds
    elif fault == "wrong-ids":
        # Well-formed results with wrong ids: refused as malformed, the worker benched for it.
        assert {"malformed", "worker_benched"} <= kinds, kinds
        assert any("by SPEC.md" in e.get("reason", "") for e in events if e.get("worker") == "bad" and e["event"] == "malformed")
    else:
        assert "duplicate" in kinds or "duplicate replies 0" not in stdout, stdout


def test_workers_killed_again_and_again_lose_no_frame(bag, clean, tmp_path):
    """Issue 27: two local workers, one SIGKILLed every few seconds, four times (within the
    default restarts). Every frame is there and the pairs are a clean build's: an item lost
    with its worker goes back for free, and a frame fails only when three workers died on it."""
    out = tmp_path / "killed-often"
    job = "killmany"
    proc = start_build(bag, out, "--workers", "2", "-v", "--config", config(tmp_path, job=job))
    kills = 0
    try:
        for k in range(4):
            # Each kill once the build has made progress since the last: the victim had work.
            wait_journaled(out, 2 + 2 * k, proc)
            if proc.poll() is not None:
                break
            time.sleep(1.0)
            slot = k % 2
            r = subprocess.run(["pkill", "-KILL", "-f", "--", f"--id {job}-w{slot}"], check=False)
            kills += r.returncode == 0
        stdout, stderr = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert kills == 4, f"only {kills} kills landed before the build ended"
    assert "frames 14 (" in stdout and "failed 0" in stdout, stdout
    assert pair_content(out) == clean[1]
    events = events_of(stderr)
    assert len([e for e in events if e["event"] == "worker_restart"]) >= 4, "every kill took a live worker"
    assert not [e for e in events if e["event"] == "gave_up"]
    lost = [e for e in events if e["event"] == "lost"]
    assert {e["cause"] for e in lost} <= {"worker_died", "heartbeat_stopped"}, lost
    # Each kill charges at most the item in progress.
    assert sum(e["charged"] for e in lost) <= kills, lost


def test_workers_three_times_slower_than_the_heartbeat_timeout_lose_nothing(short_bag, short_clean, tmp_path, busy_machine):
    """Issue 27: every worker takes three heartbeat timeouts over each frame, heartbeating all
    the while: the build completes with every frame, no item lost and no strike."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    job = "slow"
    slow = [hand_worker(endpoint, job, f"slow{n}", "slow:24") for n in range(2)]
    out = tmp_path / "ds"
    proc = start_build(short_bag, out, "--workers", "0", "--listen", endpoint, "-v", "--config",
                       config(tmp_path, job=job, heartbeat_timeout_secs=8.0))
    try:
        stdout, stderr = finish(proc, timeout=900)
    finally:
        for w in slow:
            w.kill()
            w.wait()
    assert pair_content(out) == short_clean[1]
    assert "items lost 0 (none)" in stdout and "strikes 0" in stdout and "failed 0" in stdout, stdout
    events = events_of(stderr)
    results = [e for e in events if e["event"] == "result"]
    assert results and min(e["round_trip_s"] for e in results) >= 24.0, "each item took longer than 3 timeouts"
    assert not [e for e in events if e["event"] in ("lost", "worker_benched", "requeue")]


def workers_running(job: str) -> bool:
    return subprocess.run(["pgrep", "-f", "--", f"--job {job} "], capture_output=True).returncode == 0


def killed_build(bag, out, cfg, job, n=2):
    """A build killed (SIGKILL: a crash, a lost host) once n frames are journaled, and the
    journal's entries once its workers are gone (they notice and exit, even in the middle of
    a frame; at most 20 s is waited for that)."""
    proc = start_build(bag, out, "--workers", "2", "--config", cfg)
    wait_journaled(out, n, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    deadline = time.time() + 20
    while time.time() < deadline and workers_running(job):
        time.sleep(0.2)
    return {p.name: p.read_bytes() for p in (out / ".build" / "results").glob("*.result")}


def test_orchestrator_killed_and_restarted(short_bag, short_clean, tmp_path):
    out = tmp_path / "restart"
    kept = killed_build(short_bag, out, config(tmp_path, job="restart"), "restart")
    assert not (out / "pairs.mcap").exists()
    assert len(kept) >= 2
    assert not workers_running("restart"), "orphaned workers"
    r = run_salsa("build", short_bag, "--out", out, "--workers", "2", "--config", config(tmp_path, job="restart"))
    assert "up to date" in r.stderr
    assert pair_content(out) == short_clean[1]
    assert not (out / ".build").exists()


def test_ctrl_c_stops_cleanly_and_the_rerun_carries_on(bag, clean, tmp_path):
    out = tmp_path / "interrupted"
    cfg = config(tmp_path, job="sigint")
    proc = start_build(bag, out, "--workers", "2", "--config", cfg)
    wait_journaled(out, 3, proc)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, (proc.returncode, stderr[-2000:])
    assert "run the same command to carry on" in stderr
    assert not (out / "pairs.mcap").exists() and not (out / "pairs.mcap.partial").exists()
    kept = journaled(out)
    assert 3 <= kept < 14
    assert not workers_running("sigint"), "workers left running"
    r = run_salsa("build", bag, "--out", out, "--workers", "2", "--config", cfg)
    assert "resuming: the journal" in r.stderr, r.stderr
    assert pair_content(out) == clean[1]
    assert "retries 0" in r.stdout


def test_an_unreadable_frames_file_mid_build_keeps_every_journaled_result(short_bag, short_clean, tmp_path):
    """Issue 22: an error reading the dataset while resuming is a located error; the journal
    (hours of GPU time on a real build) stays as it was, and the build carries on once the
    file is back."""
    out = tmp_path / "damaged"
    cfg = config(tmp_path, job="damaged")
    kept = killed_build(short_bag, out, cfg, "damaged")
    assert len(kept) >= 2
    frames = out / "frames.mcap"
    good = frames.read_bytes()
    frames.write_bytes(good[: len(good) // 2])
    r = run_salsa("build", short_bag, "--out", out, "--workers", "2", "--config", cfg, check=False)
    assert r.returncode != 0
    assert str(frames) in r.stderr and "nothing was removed" in r.stderr, r.stderr
    assert {p.name: p.read_bytes() for p in (out / ".build" / "results").glob("*.result")} == kept
    frames.write_bytes(good)
    r = run_salsa("build", short_bag, "--out", out, "--workers", "2", "--config", cfg)
    assert "resuming: the journal" in r.stderr, r.stderr
    assert pair_content(out) == short_clean[1]


def test_a_changed_worker_setting_is_reported_and_rebuilt_under_new_ids(short_bag, short_clean, tmp_path):
    """Issue 22: the effective configuration is the build's identity. Resuming with another
    removal growth says what changed and starts over, and every pair id derives from the new
    identity, so no pair of the old settings can pass as one of the new."""
    out = tmp_path / "changed"
    kept = killed_build(short_bag, out, config(tmp_path, job="changed"), "changed")
    assert kept
    changed = tmp_path / "changed.toml"
    changed.write_text('[build]\njob = "changed"\n[worker.editor]\nremoval_grow = 0.06\n')
    r = run_salsa("build", short_bag, "--out", out, "--workers", "2", "--config", changed)
    assert "starting the pairs over: workers.config.editor.removal_grow: 0.05 -> 0.06" in r.stderr, r.stderr
    new = pair_content(out)
    assert new and set(new).isdisjoint(short_clean[1])
    with open(out / "pairs.mcap", "rb") as f:
        meta = next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "salsa.build")
    assert json.loads(meta["identity"])["workers"]["config"]["editor"]["removal_grow"] == 0.06


def test_local_workers_that_cannot_start_fail_the_build_with_their_error(bag, tmp_path):
    """As a new user would: `cargo build --release`, then `salsa build` with a Python that has
    no salsa_workers. The build must end at once (its workers' identity cannot be computed
    with that Python, before any labelling), quote Python's own error and say how to fix it.
    (When the workers start and then die, the scheduler's unit tests show the build ending
    with their log.)"""
    bare = tmp_path / "bare-venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(bare)], check=True)
    cfg = config(tmp_path, job="nomodule", python=str(bare / "bin" / "python"), max_restarts=1)
    r = subprocess.run([str(salsa_bin()), "build", str(bag), "--out", str(tmp_path / "ds"), "--workers", "2", "--config", cfg],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert "No module named 'salsa_workers'" in r.stderr, r.stderr[-3000:]
    assert "scripts/setup.sh" in r.stderr and str(bare / "bin" / "python") in r.stderr, r.stderr[-3000:]
    assert not (tmp_path / "ds" / "pairs.mcap").exists()


def test_a_misspelt_worker_key_fails_the_build_naming_it_and_salsa_config_prints_every_worker_default(bag, tmp_path):
    """Issue 22: the workers' sections are checked like the others, before any work."""
    typo = tmp_path / "typo.toml"
    typo.write_text('[worker.detector]\nscor_threshold = 0.4\n')
    r = subprocess.run([str(salsa_bin()), "build", str(bag), "--out", str(tmp_path / "ds"), "--config", str(typo)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode != 0
    assert "unknown key detector.scor_threshold" in r.stderr and "score_threshold" in r.stderr, r.stderr[-2000:]
    assert not (tmp_path / "ds" / ".build" / "results").exists()
    import tomllib

    from salsa_workers.identity import effective_config

    printed = tomllib.loads(run_salsa("config").stdout)["worker"]
    want = {s: {k: v for k, v in keys.items() if v is not None} for s, keys in effective_config(None).items()}
    assert printed == json.loads(json.dumps(want)), "salsa config prints what the workers resolve"
    assert printed["detector"]["tile_px"] == 384 and printed["editor"]["removal_grow"] == 0.05
    r = run_salsa("config", "--config", typo, check=False)
    assert r.returncode != 0 and "unknown key detector.scor_threshold" in r.stderr


def instant_workers(endpoint, job, n=2, pairs_every=3, delay_s=0.1):
    """Test-kit workers that answer without models (salsa_testkit.instant_worker), started by
    hand; each item takes `delay_s`, so that a build can be stopped halfway."""
    return [subprocess.Popen([sys.executable, "-m", "salsa_testkit.instant_worker", "--pairs-every", str(pairs_every), "--delay", str(delay_s),
                              "--connect", endpoint,
                              "--job", job, "--id", f"instant{k}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for k in range(n)]


def test_instant_workers_build_and_a_build_stopped_at_half_resumes_to_the_same_pairs(bag, tmp_path):
    """The scale bench's path (issue 26): the orchestrator accepts the instant workers' results
    as a real worker's (ids, seeds and patches SPEC.md's), every frame gets one, and a build
    interrupted at half its frames carries on to the same pairs.mcap content as one that was
    not, read with the stock mcap reader."""
    run_salsa("label", bag, "--out", tmp_path / "labels")
    frames = len(inspect_frames(tmp_path / "labels"))

    def build(out, job, stop_at=None):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        workers = instant_workers(endpoint, job)
        proc = start_build(bag, out, "--workers", "0", "--listen", endpoint, "--config", config(tmp_path, job=job))
        try:
            if stop_at is None:
                return finish(proc, timeout=300)
            wait_journaled(out, stop_at, proc)
            proc.send_signal(signal.SIGINT)
            proc.communicate(timeout=120)
            assert proc.returncode == 130, proc.returncode
            return None
        finally:
            for w in workers:
                w.kill()
                w.wait()

    whole = tmp_path / "whole"
    stdout, _ = build(whole, "instantwhole")
    content = pair_content(whole)
    assert content and len(content) % 11 == 0, len(content)  # 11 pairs on each frame that has any
    assert "failed 0" in stdout and "items lost 0" in stdout, stdout

    halves = tmp_path / "halves"
    build(halves, "instanthalf", stop_at=frames // 2)
    kept = journaled(halves)
    assert 0 < kept < frames, (kept, frames)
    build(halves, "instanthalf")
    assert pair_content(halves) == content


def test_the_orchestrator_answers_for_nearby_frames_and_names_what_is_not_there(short_bag, tmp_path):
    """SPEC.md, "Work protocol": work items leave their nearby frames' bytes out, and the
    orchestrator answers `salsa/J/nearby` (`<item id>/<k>`) with the k-th one's stored bytes;
    a request for what is not there gets an error reply that says what. Asked of a real build
    waiting for workers, over a real zenoh session."""
    import zenoh

    from salsa_workers.worker import zenoh_config

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "ds"
    proc = start_build(short_bag, out, "--workers", "0", "--listen", endpoint, "-v", "--config", config(tmp_path, job="lend"))
    session = zenoh.open(zenoh_config(connect=[endpoint]))

    def ask(request: str, timeout=5.0) -> list:
        return list(session.get("salsa/lend/nearby", payload=request.encode(), timeout=timeout))

    try:
        item = f"{short_bag.name}/0"
        deadline = time.time() + 300
        replies = ask(f"{item}/0")
        while not replies and time.time() < deadline and proc.poll() is None:
            time.sleep(0.5)
            replies = ask(f"{item}/0")
        got = [replies]
        while len(got) < 8 and all(x.ok is not None for x in got[-1]):
            got.append(ask(f"{item}/{len(got)}"))
        # A bag's first frame has its nearby frames after it only: asked one past the last,
        # the orchestrator says how many there are.
        *found, past = got
        assert len(found) >= 2 and all(len(r) == 1 and r[0].ok is not None for r in found), got
        assert len(past) == 1 and past[0].err is not None, past
        assert f"the item has {len(found)} nearby frames" in past[0].err.payload.to_bytes().decode()
        images = [r[0].ok.payload.to_bytes() for r in found]
        # Each is the stored JPEG of another frame of the bag, none twice, none the item's own.
        stored = {}
        with open(out / "frames.mcap", "rb") as f:
            for _, ch, m in make_reader(f).iter_messages():
                if ch.topic == "/salsa/camera/compressed":
                    stored[m.sequence] = m.data[m.data.index(b"\xff\xd8"):]
        frames = [next(seq for seq, jpeg in stored.items() if jpeg == image) for image in images]
        assert len(set(frames)) == len(found) and 0 not in frames, frames
        for request, says in [(f"{short_bag.name}/99999/0", "no frame 99999"), ("nonsense", "not <bag>/<frame index>/<k>")]:
            r = ask(request)
            assert len(r) == 1 and r[0].err is not None and says in r[0].err.payload.to_bytes().decode(), (request, r)
    finally:
        session.close()
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    assert sum(e["event"] == "nearby_refused" for e in events_of(stderr)) == 3
