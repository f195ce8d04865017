"""Benchmark of serving and reading a dataset, each against its peer in the same run:

- fetch latency of one pair from `salsa serve` (p50, p99) against a bare zenoh get of the
  same bytes from a zenoh-python queryable that holds them in memory, same client code,
  both over TCP on loopback (zenoh's shared memory off in the Python peers, as salsa has none);
- pairs/s fetched by 4 concurrent client processes (`salsa/NAME/pairs`, all pairs each);
- the Python reader (salsa_workers.reader) against what a user would write without it: the
  stock `mcap` reader and its ros1 decoder over both files, images decoded with OpenCV.
  Sequential pairs/s (all three images decoded to arrays), and random access by pair id
  (record and image bytes, undecoded): the reader looks the id up, the stock reader scans.

    python bench/serve_bench.py [--dataset DIR] [--seconds 12] [--gets 300]

Without --dataset a bag is generated and built with two local workers first.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import random
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from salsa_testkit.people import default_video

# Identity variants take people from the test kit's vtest person bank, as in the tests.
os.environ.setdefault("SALSA_PERSON_BANK", str(default_video()))

ROOT = Path(__file__).resolve().parents[1]
SALSA = ROOT / "target" / "release" / "salsa"
PY = ROOT / ".venv" / "bin" / "python"


# The pair channels of either format: 2.0 stores patches, 1.x whole edited images.
IMAGE_TOPICS = ("/salsa/pairs/patch", "/salsa/pairs/edited")
PAIR_TOPICS = ["/salsa/pairs", *IMAGE_TOPICS, "/salsa/pairs/mask"]

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session(endpoint):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("scouting/multicast/enabled", "false")
    # Both peers over TCP: zenoh-python would otherwise move large payloads between two
    # Python processes through shared memory, which salsa (built without it) does not.
    c.insert_json5("transport/shared_memory/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(c)


def get_all(s, selector):
    import zenoh

    return [r.ok.payload.to_bytes() for r in s.get(selector, timeout=30.0, consolidation=zenoh.ConsolidationMode.NONE) if r.ok is not None]


def latencies(s, selectors, n):
    out = []
    for i in range(n):
        t = time.perf_counter()
        got = get_all(s, selectors[i % len(selectors)])
        out.append(time.perf_counter() - t)
        assert len(got) == 1
    return out


def pct(v, q):
    v = sorted(v)
    return v[min(len(v) - 1, int(q * len(v)))]


def bare_server(endpoint, payload_file, ready):
    """A zenoh queryable answering `bare/pair` with fixed bytes: the floor of a fetch."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([endpoint]))
    payload = Path(payload_file).read_bytes()
    with zenoh.open(c) as s:
        queryable = s.declare_queryable("bare/pair", lambda q: q.reply("bare/pair", payload))
        ready.set()
        time.sleep(3600)
        queryable.undeclare()


def client_worker(endpoint, name, rounds, out):
    with session(endpoint) as s:
        n = 0
        for _ in range(rounds):
            n += len(get_all(s, f"salsa/{name}/pairs"))
        out.put(n)


def stock_sequential(ds: Path) -> tuple[int, float]:
    """All pairs with the stock reader: originals from frames.mcap, images through OpenCV."""
    import cv2
    import numpy as np
    from mcap.reader import make_reader
    from mcap_ros1.decoder import DecoderFactory

    t = time.perf_counter()
    jpegs, seq_key = {}, {}
    with open(ds / "frames.mcap", "rb") as f:
        for _, ch, m, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/salsa/frames", "/salsa/camera/compressed"]):
            if ch.topic == "/salsa/frames":
                seq_key[m.sequence] = (d.bag, d.index)
            else:
                jpegs[m.sequence] = bytes(d.data)
    originals = {seq_key[s]: j for s, j in jpegs.items()}
    parts, n = {}, 0
    with open(ds / "pairs.mcap", "rb") as f:
        for _, ch, m, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=PAIR_TOPICS):
            p = parts.setdefault(m.sequence, {})
            p["image" if ch.topic in IMAGE_TOPICS else ch.topic] = d
            if len(p) == 3:
                rec = p["/salsa/pairs"]
                o = cv2.cvtColor(cv2.imdecode(np.frombuffer(originals[(rec.bag, rec.frame_index)], np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
                patch = cv2.cvtColor(cv2.imdecode(np.frombuffer(bytes(p["image"].data), np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
                k = cv2.imdecode(np.frombuffer(bytes(p["/salsa/pairs/mask"].data), np.uint8), cv2.IMREAD_UNCHANGED)
                # SPEC.md, "Patches": the edited scene is the original with the patch pasted
                # (a 1.x record has no patch fields: its image is the whole frame).
                x, y = getattr(rec, "patch_x", 0), getattr(rec, "patch_y", 0)
                e, mask = o.copy(), np.zeros(o.shape[:2], np.uint8)
                e[y:y + patch.shape[0], x:x + patch.shape[1]] = patch
                mask[y:y + k.shape[0], x:x + k.shape[1]] = k
                assert o.shape == e.shape
                n += 1
                del parts[m.sequence]
    return n, time.perf_counter() - t


def stock_by_id(ds: Path, pair_id: str) -> float:
    """One pair's record and image bytes by id with the stock reader: a scan of pairs.mcap
    (and of frames.mcap for the original)."""
    from mcap.reader import make_reader
    from mcap_ros1.decoder import DecoderFactory

    t = time.perf_counter()
    found, seq = None, None
    with open(ds / "pairs.mcap", "rb") as f:
        for _, ch, m, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=PAIR_TOPICS):
            if ch.topic == "/salsa/pairs" and d.pair_id == pair_id:
                found, seq, imgs = d, m.sequence, {}
            elif seq is not None and m.sequence == seq:
                imgs[ch.topic] = bytes(d.data)
                if len(imgs) == 2:
                    break
    with open(ds / "frames.mcap", "rb") as f:
        want = None
        for _, ch, m, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/salsa/frames", "/salsa/camera/compressed"]):
            if ch.topic == "/salsa/frames" and (d.bag, d.index) == (found.bag, found.frame_index):
                want = m.sequence
            if ch.topic == "/salsa/camera/compressed" and m.sequence == want:
                break
    return time.perf_counter() - t


def build_dataset(work: Path, seconds: float) -> Path:
    """A generated Jackal sidewalk bag built with two local workers: the dataset's folder."""
    bag = work / "bench.bag"
    subprocess.run([str(PY), "-m", "salsa_testkit.scandgen", str(bag), "--robot", "jackal", "--scenario", "sidewalk", "--seconds", str(seconds),
                    "--compression", "lz4", "--camera-rate", "10"], check=True, stdout=subprocess.DEVNULL)
    ds = work / "ds"
    subprocess.run([str(SALSA), "build", str(bag), "--out", str(ds), "--workers", "2"], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return ds


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset")
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--gets", type=int, default=300)
    a = ap.parse_args()
    sys.path.insert(0, str(ROOT / "workers"))
    work = Path(tempfile.mkdtemp(prefix="salsa-serve-bench-"))
    ds = Path(a.dataset) if a.dataset else build_dataset(work, a.seconds)
    from salsa_workers.reader import open_dataset

    reader = open_dataset(ds)
    ids = reader.pairs().ids()
    print(f"dataset {ds}: {len(ids)} pairs, {len(reader.frames())} frames")

    port, bare_port = free_port(), free_port()
    endpoint, bare_endpoint = f"tcp/127.0.0.1:{port}", f"tcp/127.0.0.1:{bare_port}"
    server = subprocess.Popen([str(SALSA), "serve", str(ds), "--listen", endpoint, "--name", "bench"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    while "ready" not in server.stderr.readline():
        assert server.poll() is None
    try:
        with session(endpoint) as s:
            payload = get_all(s, f"salsa/bench/pair/{ids[0]}")[0]
            (work / "payload").write_bytes(payload)
            ctx = mp.get_context("spawn")  # no fork of a process with a zenoh runtime in it
            ready = ctx.Event()
            bare = ctx.Process(target=bare_server, args=(bare_endpoint, str(work / "payload"), ready), daemon=True)
            bare.start()
            ready.wait(30)
            with session(bare_endpoint) as b:
                latencies(b, ["bare/pair"], 20)
                latencies(s, [f"salsa/bench/pair/{i}" for i in ids], 20)  # warm both
                bare_l = latencies(b, ["bare/pair"], a.gets)
                salsa_l = latencies(s, [f"salsa/bench/pair/{ids[0]}"], a.gets)
                salsa_any = latencies(s, [f"salsa/bench/pair/{i}" for i in random.Random(0).sample(ids, len(ids))], a.gets)
            bare.terminate()
        print(f"fetch one pair ({len(payload) / 1e3:.0f} kB), {a.gets} gets each, one client:")
        print(f"  bare zenoh get of the same bytes  p50 {1e3 * pct(bare_l, 0.5):7.3f} ms  p99 {1e3 * pct(bare_l, 0.99):7.3f} ms")
        print(f"  salsa serve, the same pair        p50 {1e3 * pct(salsa_l, 0.5):7.3f} ms  p99 {1e3 * pct(salsa_l, 0.99):7.3f} ms"
              f"  ({pct(salsa_l, 0.5) / pct(bare_l, 0.5):.2f}x / {pct(salsa_l, 0.99) / pct(bare_l, 0.99):.2f}x of bare; target within 1.5x)")
        print(f"  salsa serve, pairs in random order p50 {1e3 * pct(salsa_any, 0.5):7.3f} ms  p99 {1e3 * pct(salsa_any, 0.99):7.3f} ms")

        rounds = 3
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        procs = [ctx.Process(target=client_worker, args=(endpoint, "bench", rounds, q)) for _ in range(4)]
        t = time.perf_counter()
        for p in procs:
            p.start()
        total = sum(q.get(timeout=300) for _ in procs)
        for p in procs:
            p.join()
        wall = time.perf_counter() - t
        print(f"4 concurrent clients, salsa/bench/pairs x{rounds} each: {total} pairs in {wall:.2f} s = {total / wall:.0f} pairs/s"
              f" ({total * len(payload) / wall / 1e6:.0f} MB/s)")
    finally:
        server.terminate()
        server.wait(timeout=30)

    every = reader.pairs()
    t = time.perf_counter()
    n = sum(1 for p in every if p["original"].shape[:2] == p["mask"].shape)
    ours = time.perf_counter() - t
    n_stock, stock = stock_sequential(ds)
    assert n == n_stock == len(ids)
    print(f"sequential, all {n} pairs with their 3 images decoded to arrays:")
    print(f"  stock mcap + mcap_ros1 + OpenCV  {n_stock / stock:7.1f} pairs/s")
    print(f"  salsa_workers.reader             {n / ours:7.1f} pairs/s  ({stock / ours:.2f}x; target >= 2x)")

    h = reader.handle
    rng = random.Random(1)
    sample = [rng.choice(ids) for _ in range(200)]
    by_id = []
    for pid in sample:
        t = time.perf_counter()
        i = h.pair_index(pid)
        h.pair_meta(i)
        h.pair_raw(i)
        by_id.append(time.perf_counter() - t)
    stock_ids = [stock_by_id(ds, pid) for pid in sample[:20]]
    print("random access by pair id (record and image bytes, undecoded):")
    print(f"  stock reader (scan)              p50 {1e3 * statistics.median(stock_ids):8.3f} ms over 20")
    print(f"  salsa_workers reader (index)     p50 {1e3 * statistics.median(by_id):8.3f} ms over 200 (target < 1 ms)")


if __name__ == "__main__":
    main()
