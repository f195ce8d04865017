"""The edit classifier (`salsa_workers.detectability`, issue 23 item 5) against the truth, on
generated bags whose true background is known: the same world rendered again without its
pedestrians.

    python bench/oracle_bench.py [--scenarios crossing,sidewalk] [--seconds 10] [--keep DIR]

Each scenario's bag (scandgen: Jackal, 10 Hz camera, lz4, seed 0) is built by `salsa build`
with two local workers on the embedded defaults (nearby frames as a build gives them). Over
its object pairs the classifier's held-out ROC AUC (fitted, as the module fits it, on every pair
of the build) is printed three ways, each with its 90% interval over resampled frames:

  judge         as `python -m salsa_workers.detectability` scores them: each edit against the
                pair's own recording at the same place
  vs truth      each edit against the recording with the removed people truly gone (their hole
                taken from the world rendered without pedestrians, JPEG-compressed at the
                bag's quality): how well the fills pass for the background
  perfect fill  the judge given edits whose fill is that true background (the object kept):
                the judge's floor, 0.5 for a judge that only sees the fill

and the check that the world was rendered again as recorded: the mean difference, in grey
levels, between each re-rendered frame (its people included) and the recorded one.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "workers"), str(ROOT / "testkit")]

from salsa_testkit.people import default_video, person_bank  # noqa: E402
from salsa_testkit.scandgen.bag import generate  # noqa: E402
from salsa_testkit.scandgen.camera import Camera  # noqa: E402
from salsa_testkit.scandgen.world import World  # noqa: E402
from salsa_workers.detectability import Sample, detectability, samples_of, shared_removals  # noqa: E402

SALSA = ROOT / "target" / "release" / "salsa"
JPEG_QUALITY = 85  # scandgen's default, which the bags are written at
SEED = 0


def rendered(truth: dict, people: bool):
    """A function of a stamp (ns) giving the bag's camera frame rendered again, as recorded
    (decoded from JPEG at the bag's quality), with or without the world's pedestrians."""
    world = World.from_json(truth["world"])
    if not people:
        world.pedestrians = []
    camera = Camera(truth["profile"], world, truth["seconds"], person_bank(None), SEED, mount=truth["camera_mount"])

    def at(stamp_ns: int) -> np.ndarray:
        img = camera.render((stamp_ns - truth["start_ns"]) / 1e9)
        ok, jpeg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        assert ok
        return cv2.imdecode(jpeg, cv2.IMREAD_COLOR)

    return at


def object_auc(samples: list[Sample]) -> tuple[float | None, list | None, int]:
    r = detectability(samples)
    return r["auc"].get("object"), r["auc_interval"].get("object"), r["pairs"]


def measure(scenario: str, seconds: float, work: Path) -> dict:
    bag = work / f"{scenario}.bag"
    truth = generate(bag, robot="jackal", scenario=scenario, seconds=seconds, compression="lz4", camera_rate=10.0, seed=SEED,
                     jpeg_quality=JPEG_QUALITY)
    out = work / f"{scenario}-ds"
    subprocess.run([str(SALSA), "build", str(bag), "--out", str(out), "--workers", "2"], check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    stamps = {}
    for line in subprocess.run([str(SALSA), "inspect", "pairs", str(out), "--json"], check=True, capture_output=True, text=True).stdout.splitlines():
        if line.strip():
            row = json.loads(line)
            stamps[row["pair_id"]] = row["stamp_ns"]
    everything = samples_of(out)
    samples = [s for s in everything if s.kind == "object"]
    others = [s for s in everything if s.kind != "object"]
    with_people, background = rendered(truth, True), rendered(truth, False)
    frames: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for s in samples:
        t = stamps[s.pair_id]
        if t not in frames:
            frames[t] = (with_people(t), background(t))
    reproduction = float(np.mean([np.abs(frames[stamps[s.pair_id]][0].astype(np.int16) - s.unedited).mean() for s in samples])) if samples else None
    shared = shared_removals(samples)
    vs_truth, perfect = [], []
    for k, s in enumerate(samples):
        bg = frames[stamps[s.pair_id]][1]
        hole, objects = shared.get(k, (s.mask > 0, np.zeros(s.mask.shape, bool)))
        truth_img = np.where(hole[..., None], bg, s.unedited)
        vs_truth.append(Sample(s.pair_id, s.kind, s.variant, s.category, s.frame, s.edited, truth_img, s.mask, s.people))
        fill = np.where((hole & ~objects)[..., None], bg, s.edited)
        perfect.append(Sample(s.pair_id, s.kind, s.variant, s.category, s.frame, fill, s.unedited, s.mask, s.people))
    return {"scenario": scenario, "object_pairs": len(samples), "shared_removal": len(shared), "reproduction_levels": reproduction,
            "judge": object_auc(everything), "vs_truth": object_auc(vs_truth + others), "perfect_fill": object_auc(perfect + others)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", default="crossing,sidewalk")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--keep", type=Path, help="build here and keep the bags and datasets")
    a = ap.parse_args()
    if not SALSA.exists():
        sys.exit(f"{SALSA} missing: run bash scripts/setup.sh")
    os.environ.setdefault("SALSA_PERSON_BANK", str(default_video()))
    work = a.keep or Path(tempfile.mkdtemp(prefix="oracle-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        print(f"{'scenario':10s} {'object pairs':>12s} {'shared':>7s} {'render':>7s}   {'judge':>20s} {'vs truth':>20s} {'perfect fill':>20s}")
        for scenario in a.scenarios.split(","):
            r = measure(scenario, a.seconds, work)

            def fmt(v) -> str:
                auc, interval, n = v
                return "-" if auc is None else f"{auc:.3f} [{interval[0]:.2f}, {interval[1]:.2f}]"

            rep = "-" if r["reproduction_levels"] is None else f"{r['reproduction_levels']:.2f}"
            print(f"{scenario:10s} {r['object_pairs']:12d} {r['shared_removal']:7d} {rep:>7s}   {fmt(r['judge']):>20s} {fmt(r['vs_truth']):>20s} "
                  f"{fmt(r['perfect_fill']):>20s}", flush=True)
    finally:
        if a.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
