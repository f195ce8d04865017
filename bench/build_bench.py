"""Benchmark of `salsa build` on this machine: frames/s with 1 and with 2 local workers (the
embedded CPU models), and what the orchestration costs per work item as a share of the
worker's own time.

    python bench/build_bench.py [--seconds 30] [--keep DIR]

One generated SCAND-format Jackal bag (real vtest.avi pedestrians, 10 Hz camera, lz4) is
built from scratch with `--workers 1` and `--workers 2` (default settings) and `-v` logs.
Throughput is frames over the time from the first work item sent to the last result
journaled: labelling and model loading (the same for any run length) are left out and
printed apart.

With the default two items in flight per worker, a round trip also holds the time an item
waits behind the worker's current one, so the orchestration cost is measured in a third
build, one worker with one item in flight, where the round trip is all transport. Per item,
from the `result` events of the logs:
  encode          the orchestrator builds the work item from frames.mcap
  transport       round trip of the zenoh query minus the worker's `handle` time (the
                  worker's decode, models, PNG encoding and result building); what is left
                  is zenoh both ways, the worker's final encode and its queue poll
  decode+write    the orchestrator decodes the result and journals it (file + rename)
and the share is their sum over the worker's `handle` time.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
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


def build(bag: Path, out: Path, workers: int, job: str, in_flight: int = 2) -> tuple[float, list[dict]]:
    cfg = out.parent / f"{job}.toml"
    cfg.write_text(f'[build]\njob = "{job}"\nmax_in_flight = {in_flight}\n')
    t0 = time.perf_counter()
    r = subprocess.run([str(SALSA), "build", str(bag), "--out", str(out), "--workers", str(workers), "-v", "--config", str(cfg)],
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        sys.exit(f"salsa build --workers {workers} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    events = [json.loads(line) for line in r.stderr.splitlines() if line.startswith("{")]
    return wall, events


def summarize(workers: int, wall: float, events: list[dict]) -> dict:
    sends = [e["t"] for e in events if e["event"] == "send"]
    results = [e for e in events if e["event"] == "result"]
    ready = [e["t"] for e in events if e["event"] == "worker_ready"]
    window = max(e["t"] for e in results) - min(sends)
    per = {k: [e[k] for e in results] for k in ("encode_s", "round_trip_s", "worker_handle_s", "decode_write_s")}
    transport = [rt - h for rt, h in zip(per["round_trip_s"], per["worker_handle_s"])]
    overhead = [a + b + c for a, b, c in zip(per["encode_s"], transport, per["decode_write_s"])]
    handle = sum(per["worker_handle_s"])
    return {
        "workers": workers, "frames": len(results), "wall_s": wall, "window_s": window,
        "frames_per_s": len(results) / window, "startup_s": min(sends), "first_ready_s": min(ready),
        "encode_ms": 1e3 * statistics.mean(per["encode_s"]), "transport_ms": 1e3 * statistics.mean(transport),
        "decode_write_ms": 1e3 * statistics.mean(per["decode_write_s"]), "overhead_ms": 1e3 * statistics.mean(overhead),
        "handle_ms": 1e3 * handle / len(results), "overhead_share": sum(overhead) / handle,
        "bytes_sent": statistics.mean(e["bytes_sent"] for e in results), "bytes_received": statistics.mean(e["bytes_received"] for e in results),
        "pairs": sum(e["pairs"] for e in results),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--keep", help="keep the bag and datasets in this folder")
    a = ap.parse_args()
    if not SALSA.exists():
        sys.exit(f"{SALSA} missing: run bash scripts/setup.sh")
    work = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="salsa-build-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    bag = work / "bench.bag"
    if not bag.exists():
        subprocess.run([str(PY), "-m", "salsa_testkit.scandgen", str(bag), "--robot", "jackal", "--scenario", "sidewalk",
                        "--seconds", str(a.seconds), "--compression", "lz4", "--camera-rate", "10"], check=True, stdout=subprocess.DEVNULL)
    rows = []
    for n, in_flight in ((1, 2), (2, 2), (1, 1)):
        out = work / f"ds-{n}-{in_flight}"
        shutil.rmtree(out, ignore_errors=True)
        wall, events = build(bag, out, n, f"bench{n}x{in_flight}", in_flight)
        rows.append(summarize(n, wall, events) | {"in_flight": in_flight})
    one, two, serial = rows
    print(f"salsa build, {a.seconds:g} s Jackal bag, {one['frames']} frames, embedded CPU models, {len(__import__('os').sched_getaffinity(0))} cores")
    print(f"{'workers':>7} {'in flight':>9} {'frames/s':>9} {'window s':>9} {'wall s':>7} {'start s':>8} {'pairs':>6} {'worker ms/item':>15} "
          f"{'encode ms':>10} {'transport ms':>13} {'dec+write ms':>13} {'overhead':>9}")
    for r in rows:
        print(f"{r['workers']:>7} {r['in_flight']:>9} {r['frames_per_s']:>9.3f} {r['window_s']:>9.1f} {r['wall_s']:>7.1f} {r['startup_s']:>8.1f} {r['pairs']:>6} "
              f"{r['handle_ms']:>15.1f} {r['encode_ms']:>10.2f} {r['transport_ms']:>13.2f} {r['decode_write_ms']:>13.2f} {100 * r['overhead_share']:>8.2f}%")
    print(f"speed-up 2 workers / 1 worker: {two['frames_per_s'] / one['frames_per_s']:.2f}x (target >= 1.7x)")
    print(f"orchestration cost per item, 1 worker, 1 in flight: encode {serial['encode_ms']:.2f} ms + transport {serial['transport_ms']:.2f} ms "
          f"+ decode/write {serial['decode_write_ms']:.2f} ms = {serial['overhead_ms']:.2f} ms against {serial['handle_ms']:.1f} ms of worker time: "
          f"{100 * serial['overhead_share']:.2f}% (target < 2%); item {serial['bytes_sent'] / 1e3:.0f} kB out, "
          f"result {serial['bytes_received'] / 1e3:.0f} kB back on average")
    if len({r["pairs"] for r in rows}) != 1:
        sys.exit(f"different pair counts: {[r['pairs'] for r in rows]}")
    if not a.keep:
        shutil.rmtree(work)


if __name__ == "__main__":
    main()
