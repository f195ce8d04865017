"""Benchmark of `salsa label` against the plain Python implementation of the same semantics
(salsa_testkit.label_reference: rosbags + numpy), in one run, on generated SCAND-sized bags:
30 Hz 1280x720 JPEG, 10 Hz VLP-16 clouds of 28,800 points, 50 Hz odometry, lz4 chunks.

    python bench/label_bench.py [--seconds 60] [--lengths 20,60,120] [--repeat 3] [--before OTHER_SALSA]

Prints wall time of each, the speed-up, throughput in bag MB/s next to `cat BAG > /dev/null`
(page cache warm), the bytes each read from files (the kernel's `rchar`: one pass over the bag
reads about its size), and peak RSS of salsa for each bag length. Two encodings of the same
recording: lz4 chunks as `rosbag record` writes them and as rosbags' own writer does.
Bags are cached in bench/out/.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"


def bag_for(seconds: float, compression: str = "lz4") -> Path:
    p = OUT / f"scand-{int(seconds)}s-{compression}.bag"
    if not p.exists():
        # In a child process: this one stays small, since a forked child's peak RSS (what
        # wait4 reports) starts from the parent's size.
        t = time.time()
        env = dict(os.environ, PYTHONPATH=str(ROOT / "workers"))
        subprocess.run([sys.executable, "-m", "salsa_testkit.scandgen", str(p), "--robot", "jackal", "--scenario", "sidewalk",
                        "--seconds", str(seconds), "--compression", compression, "--lidar", "points", "--camera-rate", "30", "--noise", "0.01"],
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


def bytes_read(cmd: list[str]) -> int:
    """Bytes the command read from files (`rchar`): a shell's /proc/PID/io counts its
    children's reads once it has waited for them."""
    quoted = " ".join(f"'{c}'" for c in cmd)
    out = subprocess.run(["sh", "-c", f"{quoted} >/dev/null 2>&1 || exit 1; cat /proc/$$/io"], check=True, capture_output=True, text=True).stdout
    return int(next(line.split()[1] for line in out.splitlines() if line.startswith("rchar:")))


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
    ds = OUT / "bench-ds"
    _, floor_rss = run(["true"])
    measured = {}
    for compression, how in [("lz4", "independent 1 MiB blocks, as `rosbag record`"), ("lz4-rosbags", "linked 64 KiB blocks, rosbags' writer")]:
        bag = bag_for(a.seconds, compression)
        mb = bag.stat().st_size / 1e6
        cat_s, _ = best(["sh", "-c", f"cat '{bag}' > /dev/null"], a.repeat)  # also warms the page cache
        salsa_cmd = [a.salsa, "label", str(bag), "--out", str(ds)]
        salsa_s, salsa_rss = best(salsa_cmd, a.repeat)
        before_cmd = [a.before, "label", str(bag), "--out", str(ds)] if a.before else None
        before = best(before_cmd, a.repeat) if before_cmd else None
        peer_cmd = [sys.executable, "-m", "salsa_testkit.label_reference", str(bag)]
        peer_s, peer_rss = best(peer_cmd, 1)

        print(f"bag: {bag.name}, {mb:.0f} MB, {a.seconds:.0f} s (30 Hz 1280x720 JPEG, 10 Hz 28.8k-point clouds, 50 Hz odometry; lz4, {how})")
        print(f"{'':28}{'wall s':>9}{'MB/s':>9}{'peak RSS MB':>13}{'read MB':>9}{'x bag':>7}")
        print(f"{'cat BAG > /dev/null':28}{cat_s:9.3f}{mb / cat_s:9.0f}")
        rows = [("salsa label", salsa_s, salsa_rss, salsa_cmd)]
        if before and before_cmd:
            rows.append(("salsa label (--before)", before[0], before[1], before_cmd))
        rows.append(("python peer (rosbags+numpy)", peer_s, peer_rss, None))
        for name, wall, rss, cmd in rows:
            n = bytes_read(cmd) if cmd else 0
            read = f"{n / 1e6:9.0f}{n / bag.stat().st_size:7.2f}" if cmd else ""
            print(f"{name:28}{wall:9.3f}{mb / wall:9.0f}{rss / 1e6:13.0f}{read}")
        measured[compression] = {"gb_per_s": mb / salsa_s / 1e3, "bag_mb_per_recorded_s": mb / a.seconds}
        print(f"speed-up of salsa over the python peer: {peer_s / salsa_s:.1f}x (target >= 10x); "
              f"salsa at {mb / salsa_s / 1e3:.2f} GB/s (target >= 1.2)\n")

    (OUT / "label_bench.json").write_text(json.dumps(measured, indent=1))  # for bench/paper_scale.py
    print(f"(peak RSS as wait4 reports it; `true` measures {floor_rss / 1e6:.0f} MB here)")
    print("salsa peak RSS by bag length (target < 300 MB, not growing):")
    for secs in [float(x) for x in a.lengths.split(",") if x]:
        b = bag_for(secs)
        subprocess.run(["sh", "-c", f"cat '{b}' > /dev/null"], check=True)
        w, rss = best([a.salsa, "label", str(b), "--out", str(ds)], 1)
        print(f"  {secs:5.0f} s bag, {b.stat().st_size / 1e6:6.0f} MB: {rss / 1e6:6.0f} MB peak RSS, {w:.3f} s")


if __name__ == "__main__":
    main()
