"""The closed-loop experiment of issue 11: build a dataset from generated bags, train the
reference policy with and without each stage of the SALSA objective, and score each with
`salsa eval` on the held-out bag(s), next to the recorded trajectories.

    python bench/closed_loop.py [--bags 4] [--seconds 20] [--epochs 6] [--keep DIR]

Rows: behaviour cloning only (stage 1's L_bc), stage 1 only (L_bc + L_cf + L_inv), stage 2
only (L_bc, then the weighted regression to the hindsight targets), both. The expected
directions, printed as found (they are not tuned to): stage 1 raises CF-Acc and the
differential clearance over behaviour cloning; stage 2 lowers the near collisions on danger
frames (danger frames not resolved).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from salsa_testkit.people import default_video
from salsa_testkit.scandgen import generate

# Identity variants take people from the test kit's vtest person bank, as in the tests.
os.environ.setdefault("SALSA_PERSON_BANK", str(default_video()))

ROOT = Path(__file__).resolve().parents[1]
SALSA = ROOT / "target" / "release" / "salsa"
PY = ROOT / ".venv" / "bin" / "python"
RECIPES = (("bc", "behaviour cloning"), ("stage1", "stage 1 only"), ("stage2", "stage 2 only"), ("both", "both stages"))


def run(cmd: list[str]) -> str:
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return r.stdout


def row(name: str, m: dict) -> str:
    f = lambda v, d=3: "-" if v is None else f"{v:.{d}f}"  # noqa: E731
    unresolved = m["danger_frames"] - m["danger_resolved"]
    return (f"{name:<20}{m['frames']:>7}{m['nc_count']:>9}{f(m['mean_min_clearance']):>11}{unresolved:>5}/{m['danger_frames']:<5}"
            f"{m['new_nc_on_safe']:>6}/{m['safe_frames']:<5}{m['pairs']:>7}{f(m['cf_acc']):>8}{f(m['diff_clearance']):>10}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bags", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--epochs", type=int, default=6, help="epochs of each stage")
    ap.add_argument("--keep", help="the folder for bags, dataset and runs (kept; existing bags and a built dataset are reused)")
    a = ap.parse_args(argv)
    if not SALSA.exists():
        sys.exit(f"{SALSA} missing: run bash scripts/setup.sh")
    work = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="salsa-closed-loop-"))
    work.mkdir(parents=True, exist_ok=True)
    bags = []
    for seed in range(1, a.bags + 1):
        bag = work / f"sidewalk-{seed:02d}.bag"
        if not bag.exists():
            generate(bag, robot="jackal", scenario="sidewalk", seconds=a.seconds, compression="lz4", camera_rate=10.0, seed=seed)
        bags.append(bag)
    ds = work / "dataset"
    subprocess.run([str(SALSA), "build", *map(str, bags), "--out", str(ds), "--workers", "2"], check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    scores = {}
    for recipe, _ in RECIPES:
        out = work / f"run-{recipe}"
        if out.exists():
            subprocess.run(["rm", "-rf", str(out)], check=True)
        run([PY, "-m", "salsa_workers.train", ds, "--out", out, "--recipe", recipe, "--stage1-epochs", a.epochs, "--stage2-epochs", a.epochs])
        run([SALSA, "eval", "--dataset", ds, "--predictions", out / "predictions.jsonl", "--out", out / "eval.json"])
        scores[recipe] = json.loads((out / "eval.json").read_text())
    held = json.loads((work / "run-both" / "config.json").read_text())
    print(f"{len(bags)} generated bags of {a.seconds:g} s ({', '.join(b.name for b in bags)}); held out: the last quarter by name; "
          f"{a.epochs} epochs a stage; seed {held['seed']}")
    print(f"{'':20}{'frames':>7}{'nc':>9}{'min_clear':>11}{'danger nc':>11}{'new nc safe':>12}{'pairs':>7}{'cf_acc':>8}{'diff_clr':>10}")
    print(row("recorded", scores["both"]["baseline"]))
    for recipe, name in RECIPES:
        print(row(name, scores[recipe]))
    bc, s1, s2 = scores["bc"], scores["stage1"], scores["stage2"]

    def better(x, y, higher=True):
        if x is None or y is None:
            return "not measurable (no held-out pair or frame of that kind)"
        return "holds" if (x > y if higher else x < y) else "does not hold"

    danger_nc = lambda m: m["danger_frames"] - m["danger_resolved"] if m["danger_frames"] else None  # noqa: E731
    print(f"stage 1 raises CF-Acc over behaviour cloning: {better(s1['cf_acc'], bc['cf_acc'])}; "
          f"the differential clearance: {better(s1['diff_clearance'], bc['diff_clearance'])}")
    print(f"stage 2 lowers near collisions on danger frames: {better(danger_nc(s2), danger_nc(bc), higher=False)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
