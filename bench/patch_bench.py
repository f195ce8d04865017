"""Benchmark of format 2.1 (each edit stored as a patch) against 1.1 (each edited image whole),
issue 12: the same generated 1280x720 bag built both ways, side by side in one run.

    python bench/patch_bench.py [--seconds 10] [--keep DIR] [--fetches 20]

Per format:
  bytes per pair      pairs.mcap's pair messages (record, image, mask) over the pairs, with
                      the stock mcap reader; and the whole file over the pairs
  result bytes/item   what a work result brought back over zenoh, mean over the items
                      (`salsa build -v` result events)
  build wall          `salsa build --workers 2` from the work's first item to its last result,
                      and the whole command (labelling and model loading included)
  reader pairs/s      salsa_workers.reader over every pair, original, edited and mask decoded
                      to arrays (the best of 3 passes)
  fetch by id         `salsa fetch salsa/NAME/pair/ID` against `salsa serve` on loopback, the
                      command's wall time (process start, query, checks, files written), p50

Checks (the run fails if one does not hold): the same pair ids in both; for every pair the
rebuilt edited pixels inside the 2.1 patch are the 1.1 edited pixels, the masks and originals
the same; and 2.1's edited scene is its original outside the patch exactly.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from salsa_testkit.people import default_video
from salsa_testkit.scandgen import generate
from salsa_workers import _codec

# Identity variants take people from the test kit's vtest person bank, as in the tests.
os.environ.setdefault("SALSA_PERSON_BANK", str(default_video()))

ROOT = Path(__file__).resolve().parents[1]
SALSA = ROOT / "target" / "release" / "salsa"
CURRENT = _codec.FORMAT_VERSION
FORMATS = ("1.1", CURRENT)
PAIR_TOPICS = ("/salsa/pairs", "/salsa/pairs/patch", "/salsa/pairs/edited", "/salsa/pairs/mask")


def build(bag: Path, out: Path, fmt: str, all_relevant: bool = False) -> dict:
    cfg = out.parent / f"v{fmt}.toml"
    # Every person relevant: the path rule looks a few metres along the robot's next moves,
    # so without it people 6-15 m ahead make no pairs to measure.
    relevance = "[worker.relevance]\nmax_path_distance_m = 1000.0\nmax_range_m = 1000.0\n" if all_relevant else ""
    cfg.write_text(f'[build]\njob = "patch{fmt.replace(".", "")}"\npair_format = "{fmt}"\n{relevance}')
    t0 = time.perf_counter()
    r = subprocess.run([str(SALSA), "build", str(bag), "--out", str(out), "--workers", "2", "-v", "--config", str(cfg)], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        sys.exit(f"salsa build (pair_format {fmt}) failed ({r.returncode}):\n{r.stderr[-3000:]}")
    events = [json.loads(line) for line in r.stderr.splitlines() if line.startswith("{")]
    sends = [e["t"] for e in events if e["event"] == "send"]
    results = [e for e in events if e["event"] == "result"]
    return {"wall_s": wall, "window_s": max(e["t"] for e in results) - min(sends), "items": len(results),
            "result_bytes": statistics.mean(e["bytes_received"] for e in results)}


def stored_bytes(ds: Path) -> tuple[dict[str, int], dict[str, int]]:
    """pair id -> bytes of its messages in pairs.mcap (record, image, mask), with the stock
    reader; and the bytes of each of those topics over all pairs."""
    from mcap.reader import make_reader

    ids, total, topics = {}, {}, {}
    with open(ds / "pairs.mcap", "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=list(PAIR_TOPICS)):
            total[m.sequence] = total.get(m.sequence, 0) + len(m.data)
            topics[ch.topic] = topics.get(ch.topic, 0) + len(m.data)
            if ch.topic == "/salsa/pairs":
                n = int.from_bytes(m.data[:4], "little")  # the record's first field: the pair id
                ids[m.sequence] = m.data[4:4 + n].decode()
    return {ids[s]: total[s] for s in ids}, topics


# Box heights (px) of the tallest edited person: SCAND's pedestrians that matter, 8-14 m ahead,
# are 80-130 px tall at 1280x720.
HEIGHT_BANDS = ((0, 80, "under 80 px"), (80, 130, "80-130 px"), (130, 200, "130-200 px"), (200, 350, "200-350 px"), (350, 10_000, "350 px and more"))


def by_person_height(ds: Path, old: dict[str, int], new: dict[str, int]) -> list[tuple[str, int, float, float]]:
    """(tallest edited person's box height band, pairs, 2.1 bytes a pair, 2.1 bytes / 1.1
    bytes): an edit's bytes follow its area."""
    out = subprocess.run([str(SALSA), "inspect", "pairs", str(ds), "--json"], capture_output=True, text=True, check=True).stdout
    bands: dict[int, list[int]] = {}
    for line in out.splitlines():
        p = json.loads(line)
        tallest = max(b[3] - b[1] for b in p["boxes"])
        k = next(i for i, (lo, hi, _) in enumerate(HEIGHT_BANDS) if lo <= tallest < hi)
        band = bands.setdefault(k, [0, 0, 0])
        band[0] += 1
        band[1] += old[p["pair_id"]]
        band[2] += new[p["pair_id"]]
    return [(HEIGHT_BANDS[k][2], n, b / n, b / a) for k, (n, a, b) in sorted(bands.items())]


def reader_rate(ds: Path) -> tuple[float, int]:
    from salsa_workers.reader import open_dataset

    pairs = open_dataset(ds).pairs()
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        n = sum(1 for p in pairs if p["edited"].shape == (720, 1280, 3))
        best = min(best, time.perf_counter() - t)
    return n / best, n


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fetch_latency(ds: Path, ids: list[str], work: Path) -> float:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = subprocess.Popen([str(SALSA), "serve", str(ds), "--listen", endpoint, "--name", "bench"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        while "ready" not in server.stderr.readline():
            assert server.poll() is None, "salsa serve exited"
        took = []
        for i, pid in enumerate(ids):
            out = work / f"fetch-{i}"
            t = time.perf_counter()
            subprocess.run([str(SALSA), "fetch", f"salsa/bench/pair/{pid}", "--connect", endpoint, "--out", str(out)], check=True, capture_output=True)
            took.append(time.perf_counter() - t)
            shutil.rmtree(out)
        return statistics.median(took)
    finally:
        server.terminate()
        server.wait(timeout=30)


def same_pixels(v1: Path, v2: Path) -> tuple[int, int]:
    """Every pair's rebuilt pixels compared; returns (pairs compared, patch pixels compared)."""
    from salsa_workers.reader import open_dataset

    a, b = open_dataset(v1).pairs(), open_dataset(v2).pairs()
    if a.ids() != b.ids():
        sys.exit(f"pair ids differ: {len(set(a.ids()) ^ set(b.ids()))} not in both")
    pixels = 0
    for start in range(0, len(b), 16):
        positions = range(start, min(start + 16, len(b)))
        for pa, pb in zip(a.batch(positions), b.batch(positions)):
            x, y, w, h = (pb["meta"]["patch"][k] for k in ("x", "y", "width", "height"))
            outside = np.ones(pb["mask"].shape, bool)
            outside[y:y + h, x:x + w] = False
            ok = (np.array_equal(pa["edited"][y:y + h, x:x + w], pb["edited"][y:y + h, x:x + w]) and np.array_equal(pa["mask"], pb["mask"])
                  and np.array_equal(pa["original"], pb["original"]) and np.array_equal(pb["edited"][outside], pb["original"][outside]))
            if not ok:
                sys.exit(f"pair {pb['pair_id']}: the rebuilt pixels differ between 1.1 and {CURRENT}")
            pixels += w * h
    return len(b), pixels


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--fetches", type=int, default=20)
    ap.add_argument("--keep", help="keep the bag and datasets in this folder (an existing bag is reused)")
    ap.add_argument("--scenario", default="sidewalk", help="scandgen world: sidewalk (people 2-5 m away) or scand (most 6-15 m ahead)")
    ap.add_argument("--all-relevant", action="store_true", help="every detected person relevant (pairs of people far ahead of the path)")
    a = ap.parse_args()
    if not SALSA.exists():
        sys.exit(f"{SALSA} missing: run bash scripts/setup.sh")
    work = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="salsa-patch-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    bag = work / "bench.bag"
    if not bag.exists():
        generate(bag, robot="jackal", scenario=a.scenario, seconds=a.seconds, compression="lz4", camera_rate=10.0)
    rows = {}
    for fmt in FORMATS:
        ds = work / f"ds-{fmt}"
        shutil.rmtree(ds, ignore_errors=True)
        row = build(bag, ds, fmt, a.all_relevant)
        row["stored"], row["topics"] = stored_bytes(ds)
        row["pairs"], row["pair_bytes"] = len(row["stored"]), sum(row["stored"].values())
        row["file_bytes"] = (ds / "pairs.mcap").stat().st_size
        row["reader_pps"], _ = reader_rate(ds)
        rows[fmt] = row
    from salsa_workers.reader import open_dataset

    ids = open_dataset(work / f"ds-{CURRENT}").pairs().ids()
    sample = [ids[(i * 7919) % len(ids)] for i in range(a.fetches)]
    for fmt in FORMATS:
        rows[fmt]["fetch_s"] = fetch_latency(work / f"ds-{fmt}", sample, work)
    compared, pixels = same_pixels(work / "ds-1.1", work / f"ds-{CURRENT}")

    old, new = rows["1.1"], rows[CURRENT]
    print(f"bag {bag.name} ({a.scenario}{', every person relevant' if a.all_relevant else ''}): {a.seconds:g} s, 1280x720 at 10 Hz, {old['items']} frames; {new['pairs']} pairs in both formats")
    print(f"{'':28}{'format 1.1 (whole)':>20}{'format 2.1 (patch)':>20}{'2.1 / 1.1':>12}   target")
    table = [
        ("bytes per pair, messages", "pair_bytes_per", lambda r: r["pair_bytes"] / r["pairs"], lambda v: f"{v / 1e3:,.1f} kB", "<= 0.10"),
        ("bytes per pair, whole file", "file_per", lambda r: r["file_bytes"] / r["pairs"], lambda v: f"{v / 1e3:,.1f} kB", ""),
        ("result bytes per item", "result", lambda r: r["result_bytes"], lambda v: f"{v / 1e3:,.1f} kB", "<= 0.10"),
        ("build wall, work (2 workers)", "window", lambda r: r["window_s"], lambda v: f"{v:.1f} s", ""),
        ("build wall, whole command", "wall", lambda r: r["wall_s"], lambda v: f"{v:.1f} s", ""),
        ("reader pairs/s, decoded", "reader", lambda r: r["reader_pps"], lambda v: f"{v:.1f}", ">= 2"),
        (f"salsa fetch by id, p50 of {a.fetches}", "fetch", lambda r: r["fetch_s"], lambda v: f"{1e3 * v:.1f} ms", ""),
    ]
    for label, _, get, fmt_value, target in table:
        o, n = get(old), get(new)
        print(f"{label:28}{fmt_value(o):>20}{fmt_value(n):>20}{n / o:>12.3f}   {target}")
    print("bytes per pair by the tallest edited person (box height):")
    for name, n, per, ratio in by_person_height(work / f"ds-{CURRENT}", old["stored"], new["stored"]):
        print(f"  {name:18}{n:6d} pairs   2.1: {per / 1e3:8.1f} kB a pair   2.1 / 1.1: {ratio:.3f}")
    print("where a pair's bytes go (kB a pair):")
    for topic in PAIR_TOPICS:
        o, n = old["topics"].get(topic, 0) / old["pairs"], new["topics"].get(topic, 0) / new["pairs"]
        if o or n:
            print(f"  {topic:24}{o / 1e3:10.1f}{n / 1e3:10.1f}")
    print(f"checks: identical pair ids; rebuilt pixels identical inside every patch ({compared} pairs, {pixels / compared / 1e3:.1f} k pixels a patch "
          f"on average, {100 * pixels / compared / (1280 * 720):.1f}% of the frame); 2.1 edited = original outside every patch")


if __name__ == "__main__":
    main()
