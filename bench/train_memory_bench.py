"""What the reference trainer holds in memory (issue 25): the same run on one dataset with
every decoded image kept (`--cache-mb` large, as the trainer loaded datasets before) and with
none kept (streamed through the DataLoader's workers at each use), printed side by side: the
images' size at the policy's resolution, the trainer process's peak memory, the time, and
whether the two runs learnt the same (predictions byte for byte).

    python bench/train_memory_bench.py DATASET [--epochs 2]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from salsa_workers.reader import open_dataset
from salsa_workers.train.trainer import IMAGE_HW


def run(dataset: str, out: Path, epochs: int, cache_mb: float) -> tuple[float, float, int]:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "salsa_workers.train", dataset, "--out", str(out), "--stage1-epochs", str(epochs),
                        "--stage2-epochs", str(epochs), "--cache-mb", str(cache_mb), "--no-probe"], capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(r.stderr[-2000:])
    m = re.search(r"images: (\d+) decoded.*peak memory (\d+) MiB", r.stderr)
    assert m, r.stderr[-500:]
    return time.perf_counter() - t0, float(m[2]), int(m[1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--epochs", type=int, default=2)
    a = ap.parse_args()
    ds = open_dataset(a.dataset)
    kinds = [p["kind"] for p in ds.pairs().metadata()]
    images = len(ds.frames()) + 2 * kinds.count("object") + kinds.count("appearance")
    size_mb = images * 3 * IMAGE_HW[0] * IMAGE_HW[1] * 4 / 2**20
    with tempfile.TemporaryDirectory() as tmp:
        kept = run(a.dataset, Path(tmp) / "kept", a.epochs, 1e6)
        streamed = run(a.dataset, Path(tmp) / "streamed", a.epochs, 0)
        same = (Path(tmp) / "kept" / "predictions.jsonl").read_bytes() == (Path(tmp) / "streamed" / "predictions.jsonl").read_bytes()
    print(f"{a.dataset}: {images} images, {size_mb:.0f} MiB at the policy's {IMAGE_HW[1]}x{IMAGE_HW[0]} (float32)")
    print(f"{'':24} {'decoded':>8} {'peak MiB':>9} {'seconds':>8}")
    for name, (seconds, peak, decoded) in (("every image kept", kept), ("streamed, none kept", streamed)):
        print(f"{name:24} {decoded:>8} {peak:>9.0f} {seconds:>8.1f}")
    print(f"same predictions: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
