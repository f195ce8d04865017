"""Issue 24 on a real recording: KITTI's object sample 000000 (tests/fixtures/kitti/: the real
image, the real returns of a pedestrian 8.7 m ahead in mid-stride, the real calibration and
its 3D label), written into a Jackal-profile bag and built with the embedded CPU pipeline.
The pedestrian is placed by the LiDAR within 0.25 m of the label, with the camera's own
mount and with the profile's; without the bag's CameraInfo the 16:9 profile model does not
fit the 1224x370 image and the build says so, where before it stretched the model."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import cv2
import pytest
from conftest import inspect_frames, run_salsa

from salsa_testkit.kitti import write_bag

TESTS = Path(__file__).resolve().parent
FIXTURE = TESTS / "fixtures" / "kitti"


def iou(a, b) -> float:
    w, h = min(a[2], b[2]) - max(a[0], b[0]), min(a[3], b[3]) - max(a[1], b[1])
    inter = max(0.0, w) * max(0.0, h)
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def the_pedestrian(dataset: Path, label_box) -> list[dict]:
    """The people records, one per frame, of the detection that is the labelled pedestrian."""
    found = []
    for f in inspect_frames(dataset):
        matches = [p for p in f["people"] or [] if iou(p["box"], label_box) > 0.6]
        assert len(matches) == 1, (f["index"], f["people"])
        found.append(matches[0])
    return found


@pytest.mark.parametrize("mount", ["calibrated", "profile"])
def test_a_real_walker_is_placed_by_the_lidar_within_a_quarter_metre(tmp_path, mount):
    bag = tmp_path / "kitti-000000.bag"
    truth = write_bag(FIXTURE, bag)
    args = ["build", bag, "--out", tmp_path / "ds", "--workers", "1"]
    if mount == "calibrated":
        cfg = tmp_path / "mount.toml"
        m = truth["camera"]["mount"]
        cfg.write_text(f"[robot.jackal.camera.mount]\nxyz = {json.dumps(m['xyz'])}\nrpy = {json.dumps(m['rpy'])}\n")
        args += ["--config", cfg]
    run_salsa(*args)
    people = the_pedestrian(tmp_path / "ds", truth["box"])
    assert len(people) >= 3
    for p in people:
        # With the mount given, the bag's intrinsics make the model calibrated and its feet
        # confirm the LiDAR; the profile's mount is an assumption that confirms nothing.
        assert p["ground_source"] == "lidar" and p["placement"] == ("lidar_confirmed" if mount == "calibrated" else "lidar"), p
        assert p["reason"] != "unplaced", p
        error = math.hypot(p["ground"][0] - truth["ground"][0], p["ground"][1] - truth["ground"][1])
        assert error <= 0.25, (error, p["ground"], truth["ground"])
    # The intrinsics the build used are the bag's: the camera distance of the feet is within
    # half a metre of the label with the right mount (the profile's puts the camera 1.4 m low).
    if mount == "calibrated":
        assert all(abs(p["camera_distance"] - p["lidar_distance"]) < 0.5 for p in people), people


def test_without_its_camera_info_the_image_does_not_fit_the_profile_and_the_build_says_so(tmp_path):
    bag = tmp_path / "kitti-000000-no-info.bag"
    write_bag(FIXTURE, bag, camera_info=False)
    r = run_salsa("build", bag, "--out", tmp_path / "ds", "--workers", "1", check=False)
    assert r.returncode != 0
    for said in (bag.name, "/camera/rgb/image_raw/compressed", "1224x370", "1280x720", "aspect ratios differ"):
        assert said in r.stderr, (said, r.stderr)
    # The labelled frames are kept: only the build refused.
    assert (tmp_path / "ds" / "frames.mcap").exists()


@pytest.mark.parametrize("case", ["a wrong mount given", "wrong intrinsics given", "the camera alone through the profile's mount"])
def test_with_a_wrong_camera_model_the_real_walker_is_unplaced_not_relevant(tmp_path, case):
    """Issue 24, item 4, on the real recording: where the only placement is a guess, or the
    LiDAR and a camera model the user vouches for disagree, the walker is `unplaced`: never
    relevant, never given an object, and the report counts them."""
    bag = tmp_path / "kitti-000000.bag"
    truth = write_bag(FIXTURE, bag, camera_info=case != "wrong intrinsics given")
    cfg = tmp_path / "wrong.toml"
    m, cam = truth["camera"]["mount"], truth["camera"]
    if case == "wrong intrinsics given":
        # The right mount, focal lengths 0.6 of the real ones: the box makes the walker too
        # tall for the LiDAR's cluster and the feet back-project 3.4 m too close, where the
        # LiDAR sees through to the street behind.
        given = [f"{k} = {cam[k]}" for k in ("width", "height", "cx", "cy")] + [f"{k} = {0.6 * cam[k]:.3f}" for k in ("fx", "fy")]
        cfg.write_text("[robot.jackal.camera]\n" + "\n".join(given) + f"\n[robot.jackal.camera.mount]\nxyz = {json.dumps(m['xyz'])}\n"
                       f"rpy = {json.dumps(m['rpy'])}\n")
        want = {"placement": "disagreement", "ground_source": "camera"}
    elif case == "a wrong mount given":
        # The right pitch and roll, but the camera said to be 1.2 m lower than it is: its feet
        # back-project about three times too close, the LiDAR says 8.7 m.
        low = [m["xyz"][0], m["xyz"][1], m["xyz"][2] - 1.2]
        cfg.write_text(f"[robot.jackal.camera.mount]\nxyz = {json.dumps(low)}\nrpy = {json.dumps(m['rpy'])}\n")
        want = {"placement": "disagreement", "ground_source": "lidar"}
    else:
        cfg.write_text("[worker.relevance]\nlidar_grounding = false\n")
        want = {"placement": "assumed_camera", "ground_source": "camera"}
    run_salsa("build", bag, "--out", tmp_path / "ds", "--workers", "1", "--config", cfg)
    people = the_pedestrian(tmp_path / "ds", truth["box"])
    assert len(people) >= 3
    for p in people:
        assert {k: p[k] for k in want} == want and (p["relevant"], p["reason"], p["path_distance"]) == (False, "unplaced", None), p
        assert not p.get("objects"), p
    everyone = [p for f in inspect_frames(tmp_path / "ds") for p in f["people"] or []]
    assert not any(p["relevant"] for p in everyone if p["placement"] in ("disagreement", "assumed_camera"))
    pairs = run_salsa("inspect", "pairs", tmp_path / "ds", "--json").stdout.splitlines()
    assert not [json.loads(line) for line in pairs if json.loads(line)["kind"] == "object"]
    # A build without a single relevant person fails the report's checks; the page still says why.
    run_salsa("report", tmp_path / "ds", "--out", tmp_path / "report", check=False)
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["detections_rejected"]["unplaced"] >= len(people) and report["placements"][want["placement"]] >= len(people), report
    assert f"{report['detections_rejected']['unplaced']} unplaced" in (tmp_path / "report" / "index.html").read_text()


def test_feet_hidden_behind_a_bush_are_not_visible_feet(tmp_path):
    """Issue 24, item 5, on the real recording: the walker's legs hidden behind a bush (a
    crop of the photo's own hedge pasted over them; the LiDAR still has their returns), with
    the right camera model. The mask stops 70 px above the ground row where the LiDAR stands
    the walker, so their feet are not visible and no object is drawn on top of the bush;
    the photo as it is keeps them."""
    folder = tmp_path / "kitti"
    shutil.copytree(FIXTURE, folder)
    img = cv2.imread(str(FIXTURE / "000000.png"))
    img[235:310, 690:840] = cv2.resize(img[150:250, 95:300], (150, 75))
    cv2.imwrite(str(folder / "000000.png"), img)
    cfg = tmp_path / "right.toml"
    for name, source in (("hidden", folder), ("plain", FIXTURE)):
        bag = tmp_path / f"kitti-{name}.bag"
        truth = write_bag(source, bag)
        m = truth["camera"]["mount"]
        cfg.write_text(f"[robot.jackal.camera.mount]\nxyz = {json.dumps(m['xyz'])}\nrpy = {json.dumps(m['rpy'])}\n"
                       + (TESTS / "fixtures" / "worker_everyone_relevant.toml").read_text().replace("[relevance]", "[worker.relevance]"))
        run_salsa("build", bag, "--out", tmp_path / name, "--workers", "1", "--config", cfg)
        frames = inspect_frames(tmp_path / name)
        walker = [max(f["people"] or [{"box": [0, 0, 1, 1]}], key=lambda p: iou(p["box"], truth["box"])) for f in frames]
        walker = [p for p in walker if iou(p["box"], truth["box"]) > 0.2]
        assert len(walker) >= 3, frames
        for p in walker:
            if name == "hidden":
                assert (p["relevant"], p["reason"], p["feet_visible"], p["ground_source"]) == (False, "feet_not_visible", False, "lidar"), p
                assert not p.get("objects"), p
            else:
                assert p["relevant"] and p["feet_visible"] and p["placement"] == "lidar_confirmed", p
