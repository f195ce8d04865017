"""Benchmark of `salsa label` against the plain Python implementation of the same semantics
(salsa_testkit.label_reference: rosbags + numpy), in one run, on generated SCAND-sized bags:
30 Hz 1280x720 JPEG, 10 Hz VLP-16 clouds of 28,800 points, 50 Hz odometry, lz4 chunks.

    python bench/label_bench.py [--seconds 60] [--lengths 20,60,120] [--repeat 3] [--before OTHER_SALSA]

Prints wall time of each, the speed-up, throughput in bag MB/s next to `cat BAG > /dev/null`
(page cache warm), and peak RSS of salsa for each bag length. Bags are cached in bench/out/.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"


def bag_for(seconds: float) -> Path:
    p = OUT / f"scand-{int(seconds)}s-lz4.bag"
    if not p.exists():
        # In a child process: this one stays small, since a forked child's peak RSS (what
        # wait4 reports) starts from the parent's size.
        t = time.time()
        env = dict(os.environ, PYTHONPATH=str(ROOT / "workers"))
        subprocess.run([sys.executable, "-m", "salsa_testkit.scandgen", str(p), "--robot", "jackal", "--scenario", "sidewalk",
                        "--seconds", str(seconds), "--compression", "lz4", "--lidar", "points", "--camera-rate", "30", "--noise", "0.01"],
                       check=True, env=env, stdout=subprocess.DEVNULL)
        print(f"generated {p.name}: {p.stat().st_size / 1e6:.0f} MB in {time.time() - t:.0f} s", flush=True)
    return p


def run(cmd: list[str]) -> tuple[float, int]:
    """Wall seconds and peak RSS (bytes) of one command."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    err = proc.stderr.read().decode()
    proc.stderr.close()
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {code}: {err}")
    return wall, ru.ru_maxrss * 1024


def best(cmd, n):
    runs = [run(cmd) for _ in range(n)]
    return min(r[0] for r in runs), max(r[1] for r in runs)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--lengths", default="20,60,120", help="bag lengths (s) for the peak RSS series")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--salsa", default=str(ROOT / "target" / "release" / "salsa"))
    ap.add_argument("--before", help="another salsa binary (e.g. an earlier commit's) to time beside it, in the same run")
    a = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    bag = bag_for(a.seconds)
    mb = bag.stat().st_size / 1e6
    ds = OUT / "bench-ds"

    _, floor_rss = run(["true"])
    cat_s, _ = best(["sh", "-c", f"cat '{bag}' > /dev/null"], a.repeat)  # also warms the page cache
    salsa_s, salsa_rss = best([a.salsa, "label", str(bag), "--out", str(ds)], a.repeat)
    before = best([a.before, "label", str(bag), "--out", str(ds)], a.repeat) if a.before else None
    peer_s, peer_rss = best([sys.executable, "-m", "salsa_testkit.label_reference", str(bag)], 1)

    print(f"bag: {bag.name}, {mb:.0f} MB, {a.seconds:.0f} s (30 Hz 1280x720 JPEG, 10 Hz 28.8k-point clouds, 50 Hz odometry, lz4)")
    print(f"{'':28}{'wall s':>9}{'MB/s':>9}{'peak RSS MB':>13}")
    print(f"{'cat BAG > /dev/null':28}{cat_s:9.3f}{mb / cat_s:9.0f}{'':>13}")
    print(f"{'salsa label':28}{salsa_s:9.3f}{mb / salsa_s:9.0f}{salsa_rss / 1e6:13.0f}")
    if before:
        print(f"{'salsa label (--before)':28}{before[0]:9.3f}{mb / before[0]:9.0f}{before[1] / 1e6:13.0f}")
    print(f"{'python peer (rosbags+numpy)':28}{peer_s:9.3f}{mb / peer_s:9.0f}{peer_rss / 1e6:13.0f}")
    print(f"speed-up of salsa over the python peer: {peer_s / salsa_s:.1f}x (target >= 10x)")

    print(f"(peak RSS as wait4 reports it; `true` measures {floor_rss / 1e6:.0f} MB here)")
    print("salsa peak RSS by bag length (target < 300 MB, not growing):")
    for secs in [float(x) for x in a.lengths.split(",") if x]:
        b = bag_for(secs)
        subprocess.run(["sh", "-c", f"cat '{b}' > /dev/null"], check=True)
        w, rss = best([a.salsa, "label", str(b), "--out", str(ds)], 1)
        print(f"  {secs:5.0f} s bag, {b.stat().st_size / 1e6:6.0f} MB: {rss / 1e6:6.0f} MB peak RSS, {w:.3f} s")


if __name__ == "__main__":
    main()
