"""The closed-loop experiment of issue 11 at small size: bench/closed_loop.py builds a dataset
from generated bags, trains the four recipes and scores them with `salsa eval`. Its
directions are printed, not asserted: this checks that every row is measured."""

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]


def test_closed_loop_experiment_scores_every_recipe(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "closed_loop.py"), "--bags", "2", "--seconds", "10", "--epochs", "1", "--keep", str(tmp_path)],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.splitlines()
    rows = {name: line for line in lines for name in ("recorded", "behaviour cloning", "stage 1 only", "stage 2 only", "both stages") if line.startswith(name)}
    assert len(rows) == 5, r.stdout
    for name, line in rows.items():
        frames = int(line[len(name):].split()[0])
        assert frames > 0, line
    assert any(l.startswith("stage 1 raises CF-Acc") for l in lines) and any(l.startswith("stage 2 lowers") for l in lines)
    for recipe in ("bc", "stage1", "stage2", "both"):
        assert (tmp_path / f"run-{recipe}" / "eval.json").exists()
