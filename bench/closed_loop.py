"""The closed-loop experiment of issues 11 and 25: build a dataset from generated bags, train
the reference policy with and without each stage of the SALSA objective, over several training
seeds, and score each run with `salsa eval` on the held-out bag(s), next to the recorded
trajectories.

    python bench/closed_loop.py [--bags 4] [--seconds 20] [--epochs 6] [--seeds 3] [--keep DIR] [--ewc-sweep 10,100]

Rows: behaviour cloning only (stage 1's L_bc), stage 1 only (L_bc + L_cf + L_inv), stage 2
only (L_bc, then the weighted regression to the hindsight targets), both, and both without
EWC; each the mean and standard deviation over the seeds. The paper's claims, printed as found
(they are not tuned to), each "holds" only when the difference of the means exceeds the larger
of the two standard deviations: stage 1 raises CF-Acc and the differential clearance over
behaviour cloning; stage 2 lowers the near collisions on danger frames (danger frames not
resolved); with EWC, CF-Acc after both stages stays within one standard deviation of stage 1's,
and without EWC it does not.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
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
# (row, the trainer's recipe, extra arguments, the row's name)
RECIPES = (("bc", "bc", [], "behaviour cloning"), ("stage1", "stage1", [], "stage 1 only"), ("stage2", "stage2", [], "stage 2 only"),
           ("both", "both", [], "both stages"), ("both-no-ewc", "both", ["--no-ewc"], "both, no EWC"))
# eval.json's figures in the table, each with its column's heading and decimals.
COLUMNS = (("nc_count", "nc", 1), ("mean_min_clearance", "min_clear", 3), ("danger_nc", "danger nc", 1), ("new_nc_on_safe", "new nc safe", 1),
           ("cf_acc", "cf_acc", 3), ("diff_clearance", "diff_clr", 3))


def run(cmd: list[str]) -> str:
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return r.stdout


def figures(m: dict) -> dict:
    """eval.json's figures of the table; danger_nc: danger frames the run did not resolve."""
    out = {k: m.get(k) for k, _, _ in COLUMNS}
    out["danger_nc"] = m["danger_frames"] - m["danger_resolved"] if m["danger_frames"] else None
    return out


def spread(values: list) -> tuple[float, float] | None:
    """Mean and sample standard deviation (0 for one value); None when any run could not measure it."""
    if not values or any(v is None for v in values):
        return None
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


NAME_WIDTH, WIDTH = 24, 16  # the row names; a column: "mean ±sd"


def row(name: str, runs: list[dict]) -> str:
    cells = []
    for key, _, d in COLUMNS:
        ms = spread([r[key] for r in runs])
        cells.append("-" if ms is None else f"{ms[0]:.{d}f} ±{ms[1]:.{d}f}")
    return name.ljust(NAME_WIDTH) + "".join(c.rjust(WIDTH) for c in cells)


def beyond(x: tuple | None, y: tuple | None, higher: bool = True) -> str:
    """Whether mean x exceeds mean y (or falls below it) by more than the larger standard deviation."""
    if x is None or y is None:
        return "not measurable (no held-out pair or frame of that kind)"
    d = x[0] - y[0] if higher else y[0] - x[0]
    margin = max(x[1], y[1])
    verdict = "holds" if d > margin else "does not hold" if d <= 0 else "within the seeds' spread"
    return f"{verdict} ({x[0]:.3f} ±{x[1]:.3f} against {y[0]:.3f} ±{y[1]:.3f})"


def within(x: tuple | None, y: tuple | None) -> bool | None:
    """Whether mean x lies within y's standard deviation of mean y (at least its own)."""
    if x is None or y is None:
        return None
    return abs(x[0] - y[0]) <= max(y[1], x[1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bags", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--epochs", type=int, default=6, help="epochs of each stage")
    ap.add_argument("--seeds", type=int, default=3, help="training seeds per recipe (1, 2, ...)")
    ap.add_argument("--keep", help="the folder for bags, dataset and runs (kept; existing bags and a built dataset are reused)")
    ap.add_argument("--ewc-sweep", metavar="LAMBDAS",
                    help="instead of the five recipes: stage 1 only, both without EWC, and both at each EWC weight of this comma-separated list")
    a = ap.parse_args(argv)
    recipes = RECIPES
    if a.ewc_sweep:
        lambdas = [float(v) for v in a.ewc_sweep.split(",")]
        recipes = (RECIPES[1], RECIPES[4], *((f"both-ewc{v:g}", "both", ["--lambda-ewc", str(v)], f"both, lambda_ewc {v:g}") for v in lambdas))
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
    runs: dict[str, list[dict]] = {name: [] for name, _, _, _ in recipes}
    baseline = None
    for seed in range(1, a.seeds + 1):
        for name, recipe, extra, _ in recipes:
            out = work / f"run-{name}-seed{seed}"
            if out.exists():
                subprocess.run(["rm", "-rf", str(out)], check=True)
            run([PY, "-m", "salsa_workers.train", ds, "--out", out, "--recipe", recipe, "--stage1-epochs", a.epochs, "--stage2-epochs", a.epochs,
                 "--seed", seed, *extra])
            run([SALSA, "eval", "--dataset", ds, "--predictions", out / "predictions.jsonl", "--out", out / "eval.json"])
            scores = json.loads((out / "eval.json").read_text())
            runs[name].append(figures(scores))
            baseline = baseline or scores["baseline"]
    print(f"{len(bags)} generated bags of {a.seconds:g} s ({', '.join(b.name for b in bags)}); held out: the last quarter by name; "
          f"{a.epochs} epochs a stage; training seeds 1-{a.seeds}; mean ± standard deviation over the seeds")
    print(" " * NAME_WIDTH + "".join(head.rjust(WIDTH) for _, head, _ in COLUMNS))
    assert baseline is not None
    print(row("recorded", [figures(baseline)]))
    for name, _, _, title in recipes:
        print(row(title, runs[name]))
    stat = {name: {key: spread([r[key] for r in runs[name]]) for key, _, _ in COLUMNS} for name in runs}
    if a.ewc_sweep:
        lost = within(stat["both-no-ewc"]["cf_acc"], stat["stage1"]["cf_acc"])
        print(f"without EWC, CF-Acc after both stages is {'within' if lost else 'outside'} stage 1's spread")
        for name, _, _, title in recipes[2:]:
            kept = within(stat[name]["cf_acc"], stat["stage1"]["cf_acc"])
            print(f"{title}: EWC keeps CF-Acc through stage 2: {'holds' if kept and not lost else 'does not hold'} (CF-Acc "
                  f"{'within' if kept else 'outside'} stage 1's spread); more than no EWC: {beyond(stat[name]['cf_acc'], stat['both-no-ewc']['cf_acc'])}; "
                  f"stage 2 lowers near collisions on danger frames against stage 1: {beyond(stat[name]['danger_nc'], stat['stage1']['danger_nc'], higher=False)}")
        return 0
    bc, s1, s2, both, no_ewc = (stat[n] for n in ("bc", "stage1", "stage2", "both", "both-no-ewc"))
    print(f"stage 1 raises CF-Acc over behaviour cloning: {beyond(s1['cf_acc'], bc['cf_acc'])}")
    print(f"stage 1 raises the differential clearance over behaviour cloning: {beyond(s1['diff_clearance'], bc['diff_clearance'])}")
    print(f"stage 2 lowers near collisions on danger frames: {beyond(s2['danger_nc'], bc['danger_nc'], higher=False)}")
    print(f"EWC keeps more CF-Acc through stage 2 than no EWC: {beyond(both['cf_acc'], no_ewc['cf_acc'])}")
    kept, lost = within(both["cf_acc"], s1["cf_acc"]), within(no_ewc["cf_acc"], s1["cf_acc"])
    if kept is None or lost is None:
        print("EWC keeps CF-Acc through stage 2: not measurable")
    else:
        print(f"EWC keeps CF-Acc through stage 2: {'holds' if kept and not lost else 'does not hold'} (after both stages "
              f"{'within' if kept else 'outside'} stage 1's spread, without EWC {'within' if lost else 'outside'} it)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
