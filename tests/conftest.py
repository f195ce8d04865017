"""Shared fixtures: the built `salsa` binary, generated bags (made once per session), and a
helper to run the CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "workers"))
sys.path.insert(0, str(ROOT / "tests"))

from salsa_testkit.people import default_video  # noqa: E402
from salsa_testkit.scandgen import generate  # noqa: E402

# The person bank of identity variants, for every worker the tests start (they inherit it).
os.environ.setdefault("SALSA_PERSON_BANK", str(default_video()))


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: torch, the production backends, network namespaces, a fresh virtual environment or npm "
                            "(left out by `bash scripts/test.sh --fast`)")


def salsa_bin() -> Path:
    p = Path(os.environ.get("SALSA_BIN", ROOT / "target" / "release" / "salsa"))
    if not p.exists():
        pytest.exit(f"{p} not built: run `cargo build --release` (scripts/test.sh does)", 2)
    return p


def run_salsa(*args, check=True) -> subprocess.CompletedProcess:
    r = subprocess.run([str(salsa_bin()), *map(str, args)], capture_output=True, text=True, timeout=600)
    if check and r.returncode != 0:
        raise AssertionError(f"salsa {' '.join(map(str, args))} exited {r.returncode}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr}")
    return r


def inspect_frames(dataset) -> list[dict]:
    out = run_salsa("inspect", "frames", dataset, "--json").stdout
    return [json.loads(line) for line in out.splitlines()]


@pytest.fixture(scope="session")
def bag_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("bags")


class BagFactory:
    """Generates each distinct bag once per test session."""

    def __init__(self, root: Path):
        self.root = root
        self.cache: dict[str, Path] = {}

    def __call__(self, name: str, **kw) -> Path:
        key = name + json.dumps(kw, sort_keys=True)
        if key not in self.cache:
            kw.setdefault("seconds", 8.0)
            kw.setdefault("camera_rate", 10.0)
            path = self.root / f"{name}.bag"
            generate(path, **kw)
            self.cache[key] = path
        return self.cache[key]


@pytest.fixture(scope="session")
def make_bag(bag_dir) -> BagFactory:
    return BagFactory(bag_dir)


# The 8 s Jackal sidewalk bag the build, multi-host, access-control and wheel tests build.
BAG = dict(robot="jackal", scenario="sidewalk", seconds=8.0, camera_rate=10.0, compression="lz4")


@pytest.fixture(scope="session")
def clean_build(make_bag, tmp_path_factory) -> tuple[Path, Path, str]:
    """BAG built with two local workers and the defaults, once for every module that compares
    a build against it: (the bag, the dataset, salsa's stdout)."""
    bag = make_bag("build", **BAG)
    out = tmp_path_factory.mktemp("clean") / "ds"
    r = run_salsa("build", bag, "--out", out, "--workers", "2")
    assert "pairs:" in r.stdout
    return bag, out, r.stdout


@pytest.fixture(scope="session")
def built_dataset(make_bag, tmp_path_factory) -> Path:
    """An 8 s Jackal sidewalk bag built with two local CPU workers (for report and eval), its
    identity variants from a bank of its own people (as the demo builds)."""
    bag = make_bag("built", **BAG)
    out = tmp_path_factory.mktemp("built") / "ds"
    config = out.parent / "salsa.toml"
    config.write_text('[worker.bank]\nsource = "dataset"\n')
    run_salsa("build", bag, "--out", out, "--workers", "2", "--config", config)
    return out
