"""What checking every chunk's CRC32 costs a dataset's open (issue 22: the reader verifies the
summary's and each chunk's CRC where the file has them).

    python bench/open_bench.py [--seconds 60] [--rate 30] [--repeat 5] [--salsa target/release/salsa] [--before OTHER_SALSA]

Labels a generated SCAND-sized bag (30 Hz 1280x720 JPEG; cached in bench/out/) at --rate frames
per second (default every camera frame, for a file of some size) into a dataset
and prints, page cache warm, the best of --repeat runs of `salsa inspect meta` (open: map the
files, check the CRCs, index every message, print the metadata) beside its peers in the same
run: `cat frames.mcap > /dev/null` (reading every byte once) and Python's zlib.crc32 over the
file (CRC32 in C). `--before` times another salsa binary (one that checks no CRC) as well.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import zlib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from label_bench import OUT, ROOT, bag_for  # noqa: E402


def best(cmd: list[str], n: int) -> float:
    times = []
    for _ in range(n):
        t = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t)
    return min(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--salsa", default=str(ROOT / "target" / "release" / "salsa"))
    ap.add_argument("--before", help="another salsa binary to time beside this one")
    a = ap.parse_args()
    bag = bag_for(a.seconds)
    ds = OUT / f"open-{int(a.seconds)}s-{a.rate:g}hz"
    if not (ds / "frames.mcap").exists():
        subprocess.run([a.salsa, "label", str(bag), "--out", str(ds), "--rate", str(a.rate)], check=True, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
    frames = ds / "frames.mcap"
    size = frames.stat().st_size
    subprocess.run(["cat", str(frames)], check=True, stdout=subprocess.DEVNULL)  # warm the page cache
    rows = [("salsa inspect meta (open, CRCs checked)", best([a.salsa, "inspect", "meta", str(ds)], a.repeat))]
    if a.before:
        rows.append(("--before salsa inspect meta", best([a.before, "inspect", "meta", str(ds)], a.repeat)))
    rows.append(("cat frames.mcap > /dev/null", best(["cat", str(frames)], a.repeat)))
    t = []
    for _ in range(a.repeat):
        s = time.perf_counter()
        zlib.crc32(frames.read_bytes())
        t.append(time.perf_counter() - s)
    rows.append(("python zlib.crc32(file) (incl. read)", min(t)))
    print(f"frames.mcap: {size / 1e6:.0f} MB ({a.seconds:.0f} s of 1280x720 at {a.rate:g} Hz), best of {a.repeat}, page cache warm")
    print(f"{'what':44s} {'seconds':>8s} {'GB/s':>7s}")
    for what, s in rows:
        print(f"{what:44s} {s:8.3f} {size / s / 1e9:7.2f}")


if __name__ == "__main__":
    main()
