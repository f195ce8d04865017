"""`salsa calibrate` on a build of a bag whose camera is pitched and higher than the profile
says: the fitted pitch is the generator's true one, the fragment it writes is a config `salsa`
takes, and a build can make the same fit per bag in a first pass."""

from __future__ import annotations

import json
import math
import statistics

import pytest
from conftest import inspect_frames, run_salsa

from salsa_testkit.scandgen.profiles import PROFILES

TRUE_PITCH_DEG = 3.0


def true_mount() -> dict:
    x, y, z = PROFILES["jackal"]["camera"]["mount"]["xyz"]
    return {"xyz": [x, y, z + 0.10], "rpy": [0.0, math.radians(TRUE_PITCH_DEG), 0.0]}


@pytest.fixture(scope="module")
def pitched(make_bag, tmp_path_factory):
    """The pitched bag and its build with the profile's camera (both tests read it)."""
    bag = make_bag("calibrate-pitched", robot="jackal", compression="lz4", camera_mount=true_mount())
    ds = tmp_path_factory.mktemp("pitched") / "ds"
    run_salsa("build", bag, "--out", ds, "--workers", "2")
    return bag, ds


def test_calibrate_recovers_the_true_pitch(pitched, tmp_path):
    bag, ds = pitched
    labelled = tmp_path / "labelled"
    run_salsa("label", bag, "--out", labelled)
    r = run_salsa("calibrate", labelled, check=False)
    assert r.returncode != 0 and "salsa build" in r.stderr + r.stdout  # no people before a build
    fit = json.loads(run_salsa("calibrate", ds, "--json").stdout.splitlines()[-1])["jackal"]
    assert abs(math.degrees(fit["pitch_rad"]) - TRUE_PITCH_DEG) < 0.5, fit
    assert fit["used"] >= 8 and fit["rms_px"] < fit["profile_rms_px"], fit
    # How well each is determined: the pitch to a fraction of a degree, the height to
    # centimetres; the principal point's row not at all apart from the pitch.
    s = fit["uncertainty"]
    assert 0 < s["pitch_deg"] < 0.5 and 0 < s["mount_z_m"] < 0.05 and (s["fx"] is None) == (not fit["fitted_focal"]), s
    assert abs(s["cy_pitch_correlation"]) > 0.9 and s["cy_px"] > 10 * s["cx_px"], s
    frag = tmp_path / "camera.toml"
    human = run_salsa("calibrate", ds, "--write", frag).stdout
    assert "LiDAR-placed people" in human and f"wrote {frag}" in human and "principal point not fitted" in human
    cfg = json.loads(run_salsa("config", "--json", "--config", frag).stdout)
    assert math.isclose(cfg["robot"]["jackal"]["camera"]["mount"]["rpy"][1], fit["pitch_rad"], abs_tol=1e-5)


def build_metadata(ds) -> dict:
    from mcap.reader import make_reader

    with open(ds / "pairs.mcap", "rb") as f:
        return next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "salsa.build")


def camera_disagreement(ds) -> float:
    """Median distance between where the camera and the LiDAR place the same people."""
    d = [p["disagreement"] for f in inspect_frames(ds) for p in f["people"] or [] if p.get("disagreement") is not None]
    assert len(d) >= 8, d
    return statistics.median(d)


def test_a_build_calibrates_each_bag_in_a_first_pass(pitched, tmp_path):
    """With `calibrate_per_bag`, the build fits the bag's camera before making pairs: the fit is
    the true pitch, recorded in the build's metadata, and the work items carry it, so that the
    camera now places people where the LiDAR does."""
    bag, plain = pitched
    true_z = true_mount()["xyz"][2]
    calibrated = tmp_path / "calibrated"
    cfg = tmp_path / "build.toml"
    cfg.write_text("[build]\ncalibrate_per_bag = true\ncalibration_frames = 60\ncalibration_min_people = 8\n")
    r = run_salsa("build", bag, "--out", calibrated, "--workers", "2", "--config", cfg)
    assert "calibration: " in r.stderr and not (calibrated / ".build").exists(), r.stderr
    fit = json.loads(build_metadata(calibrated)["calibration"])[bag.name]
    assert fit["applied"] and fit["used"] >= 8, fit
    assert abs(math.degrees(fit["pitch_rad"]) - TRUE_PITCH_DEG) < 0.5 and abs(fit["mount_z_m"] - true_z) < 0.08, fit
    build = json.loads(build_metadata(calibrated)["identity"])["build"]
    assert (build["calibrate_per_bag"], build["calibration_frames"], build["calibration_min_people"]) == (True, 60, 8), build
    before, after = camera_disagreement(plain), camera_disagreement(calibrated)
    assert after < 0.5 * before, (before, after)
    # The fitted camera is calibrated: it confirms the LiDAR's placements, where the
    # profile's assumed one confirms none and places nobody on its own.
    def placements(ds) -> set[str]:
        return {p["placement"] for f in inspect_frames(ds) for p in f["people"] or [] if p.get("placement")}

    assert "lidar_confirmed" in placements(calibrated) and placements(plain) <= {"lidar", "assumed_camera"}, (placements(plain), placements(calibrated))
