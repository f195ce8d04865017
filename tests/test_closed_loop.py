"""The closed-loop experiment of issues 11 and 25 at small size: bench/closed_loop.py builds a
dataset from generated bags, trains every recipe and scores each with `salsa eval`. Its
directions are printed as found, not asserted; this checks that every row is measured and
printed as `salsa eval` scored it, and the spread rule the verdicts use on hand-made values."""

import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def closed_loop(monkeypatch):
    """The bench as a module. Importing it sets SALSA_PERSON_BANK; the fixture gives the
    variable back as it was, so that no other test sees it."""
    monkeypatch.delenv("SALSA_PERSON_BANK", raising=False)
    monkeypatch.syspath_prepend(str(ROOT / "bench"))
    return importlib.import_module("closed_loop")


def test_a_claim_holds_only_beyond_the_seeds_spread(closed_loop):
    assert closed_loop.spread([0.8, 0.9, 1.0]) == pytest.approx((0.9, 0.1))
    assert closed_loop.spread([0.5]) == (0.5, 0.0)
    assert closed_loop.spread([0.5, None]) is None
    assert closed_loop.beyond((0.9, 0.05), (0.6, 0.1)).startswith("holds")
    assert closed_loop.beyond((0.65, 0.05), (0.6, 0.1)).startswith("within the seeds' spread")
    assert closed_loop.beyond((0.5, 0.05), (0.6, 0.1)).startswith("does not hold")
    # Lower is better for near collisions.
    assert closed_loop.beyond((2.0, 1.0), (14.0, 0.0), higher=False).startswith("holds")
    assert closed_loop.beyond(None, (0.6, 0.1)).startswith("not measurable")
    assert closed_loop.within((0.88, 0.02), (0.9, 0.05)) and not closed_loop.within((0.43, 0.2), (0.9, 0.05))
    danger = closed_loop.figures({"danger_frames": 17, "danger_resolved": 15, "nc_count": 4, "cf_acc": None})
    assert danger["danger_nc"] == 2 and danger["cf_acc"] is None


@pytest.mark.slow
def test_closed_loop_experiment_scores_every_recipe(closed_loop, tmp_path):
    pytest.importorskip("torch")
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "closed_loop.py"), "--bags", "2", "--seconds", "6", "--epochs", "1", "--seeds", "1",
                        "--keep", str(tmp_path)], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.splitlines()
    titles = {name: title for name, _, _, title in closed_loop.RECIPES}
    rows = {name: next((line for line in lines if line.startswith(title)), None) for name, title in titles.items()}
    assert all(rows.values()), r.stdout
    heads = [head for _, head, _ in closed_loop.COLUMNS]
    for name, line in rows.items():
        scored = closed_loop.figures(json.loads((tmp_path / f"run-{name}-seed1" / "eval.json").read_text()))
        at = closed_loop.NAME_WIDTH
        cells = [line[at + k * closed_loop.WIDTH:at + (k + 1) * closed_loop.WIDTH].strip() for k in range(len(heads))]
        for (key, _, decimals), cell in zip(closed_loop.COLUMNS, cells):
            expected = "-" if scored[key] is None else f"{scored[key]:.{decimals}f} ±{0.0:.{decimals}f}"
            assert cell == expected, (name, key, line)
    for claim in ("stage 1 raises CF-Acc", "stage 1 raises the differential clearance", "stage 2 lowers near collisions", "EWC keeps more CF-Acc",
                  "EWC keeps CF-Acc through stage 2"):
        assert any(line.startswith(claim) for line in lines), (claim, r.stdout)
    # Its two-bag dataset through the GNM export: the loaders' split files put each bag, and
    # every pair made from it, on one side only.
    out = tmp_path / "gnm"
    subprocess.run([sys.executable, "-m", "salsa_workers.gnm_export", str(tmp_path / "dataset"), "--out", str(out)], check=True, capture_output=True)
    index = json.loads((out / "index.json").read_text())
    bag_of = {t["name"]: t["bag"] for t in index["trajectories"]}
    sides = {side: (out / "data_splits" / "scand" / side / "traj_names.txt").read_text().splitlines() for side in ("train", "test")}
    assert sorted(sides["train"] + sides["test"]) == sorted(bag_of) and sides["test"]
    assert not {bag_of[n] for n in sides["train"]} & {bag_of[n] for n in sides["test"]}
    assert all((out / n / "traj_data.pkl").exists() for n in sides["test"])
