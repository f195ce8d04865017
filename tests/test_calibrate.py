"""`salsa calibrate` on a build of a bag whose camera is pitched and higher than the profile
says: the fitted pitch is the generator's true one, and the fragment it writes is a config
`salsa` takes."""

from __future__ import annotations

import json
import math

from conftest import run_salsa

from salsa_testkit.scandgen.profiles import PROFILES

TRUE_PITCH_DEG = 3.0


def test_calibrate_recovers_the_true_pitch(make_bag, tmp_path):
    x, y, z = PROFILES["jackal"]["camera"]["mount"]["xyz"]
    mount = {"xyz": [x, y, z + 0.10], "rpy": [0.0, math.radians(TRUE_PITCH_DEG), 0.0]}
    bag = make_bag("calibrate-pitched", robot="jackal", compression="lz4", camera_mount=mount)
    labelled = tmp_path / "labelled"
    run_salsa("label", bag, "--out", labelled)
    r = run_salsa("calibrate", labelled, check=False)
    assert r.returncode != 0 and "salsa build" in r.stderr + r.stdout  # no people before a build
    ds = tmp_path / "ds"
    run_salsa("build", bag, "--out", ds, "--workers", "2")
    fit = json.loads(run_salsa("calibrate", ds, "--json").stdout.splitlines()[-1])["jackal"]
    assert abs(math.degrees(fit["pitch_rad"]) - TRUE_PITCH_DEG) < 0.5, fit
    assert fit["used"] >= 8 and fit["rms_px"] < fit["profile_rms_px"], fit
    frag = tmp_path / "camera.toml"
    human = run_salsa("calibrate", ds, "--write", frag).stdout
    assert "LiDAR-placed people" in human and f"wrote {frag}" in human
    cfg = json.loads(run_salsa("config", "--json", "--config", frag).stdout)
    assert math.isclose(cfg["robot"]["jackal"]["camera"]["mount"]["rpy"][1], fit["pitch_rad"], abs_tol=1e-5)
