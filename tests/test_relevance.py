"""The relevance filter: camera geometry, and its decisions on generated bags where the
pedestrians' true positions and the robot's path are known."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_salsa
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory

from salsa_testkit.bodies import body_points, walker
from salsa_testkit.scandgen.profiles import PROFILES
from salsa_workers.relevance import CameraModel, RelevanceConfig, RelevanceFilter, distance_to_path

ROOT = Path(__file__).resolve().parents[1]


def given(cam: CameraModel) -> CameraModel:
    """The model as if the user's config had given it: calibrated, so the camera alone places
    people (for the tests of rules other than placement, and of worlds rendered through it)."""
    return CameraModel(**{**cam.__dict__, "intrinsics_source": "config", "mount_source": "config"})


def given_camera(robot: str) -> CameraModel:
    return given(CameraModel.from_profile(PROFILES[robot]))


@pytest.mark.parametrize("robot", ["jackal", "spot"])
@pytest.mark.parametrize("pitch", [0.0, 0.15])
def test_ground_points_round_trip_through_the_camera(robot, pitch):
    cam = CameraModel.from_profile(PROFILES[robot])
    cam = CameraModel(**{**cam.__dict__, "mount_rpy": (0.0, pitch, 0.0)})
    for x, y in [(2.0, 0.0), (4.0, 1.5), (9.0, -2.0), (15.0, 0.5)]:
        uv = cam.project(np.array([x, y, -cam.base_height_m]))
        assert uv is not None
        g = cam.ground_point(*uv)
        assert g is not None and math.hypot(g[0] - x, g[1] - y) < 1e-6, (x, y, g)
    # Above the horizon the ray never meets the ground.
    assert cam.ground_point(cam.cx, 0.0) is None


def test_distance_to_path_is_to_the_polyline_from_the_origin():
    wps = [[1.0 * i, 0.0, 0.0] for i in range(1, 9)]
    assert distance_to_path(4.0, 0.5, wps) == pytest.approx(0.5)
    assert distance_to_path(-1.0, 0.0, wps) == pytest.approx(1.0)  # behind the origin
    assert distance_to_path(10.0, 0.0, wps) == pytest.approx(2.0)  # past the last waypoint
    # ...unless the path goes on along the last heading: 10 m ahead of a robot turning left.
    turning = [[1.0 * i, 0.0, 0.0] for i in range(1, 8)] + [[8.0, 0.0, math.pi / 2]]
    assert distance_to_path(10.0, 0.0, wps, 10.0) == pytest.approx(0.0)
    assert distance_to_path(8.0, 5.0, turning, 10.0) == pytest.approx(0.0) and distance_to_path(12.0, 0.0, turning, 10.0) == pytest.approx(4.0)


def test_rejections_keep_their_reason():
    cam = given_camera("jackal")
    f = RelevanceFilter(cam, RelevanceConfig())
    wps = [[0.4 * i, 0.0, 0.0] for i in range(1, 9)]
    assert f.decide((600, 300, 602, 302), 0.9, wps).reason == "area_small"
    assert f.decide((0, 0, 1280, 700), 0.9, wps).reason == "area_large"
    assert f.decide((600, 300, 680, 720), 0.9, wps).reason == "cut_off"
    assert f.decide((600, 200, 650, 340), 0.9, wps).reason == "above_horizon"
    far_left = f.decide((100, 300, 160, 420), 0.9, wps)
    assert far_left.reason == "off_path" and far_left.path_distance > 1.0
    near = f.decide((610, 250, 670, 460), 0.9, wps)
    assert near.relevant and near.reason is None and near.path_distance < 1.0
    assert f.decide((0, 250, 60, 460), 0.9, wps).reason == "cut_off_side"
    assert f.decide((1240, 250, 1280, 460), 0.9, wps).reason == "cut_off_side"
    assert RelevanceFilter(cam, RelevanceConfig(allow_cut_off_side=True)).decide((0, 250, 60, 460), 0.9, wps).reason != "cut_off_side"


def test_the_contact_is_the_lowest_visible_foot_or_the_masks_lowest_row():
    from salsa_workers.models.segment import PersonMask

    cam = given_camera("jackal")
    f = RelevanceFilter(cam, RelevanceConfig())
    wps = [[0.4 * i, 0.0, 0.0] for i in range(1, 9)]
    box = (600.0, 250.0, 680.0, 690.0)  # 440 px tall, ending 30 px above the bottom edge
    mask = np.zeros((720, 1280), np.uint8)
    mask[260:678, 610:670] = 255
    mask[678:690, 630:640] = 255  # the lowest rows: one foot, at u 630..639
    # Landmarks: the visible ones inside the image give the column (their mean) and the
    # lowest of them the row, moved down to the sole where the mask goes on below it.
    feet = ((640.0, 690.0, 0.9), (650.0, 705.0, 0.3), (620.0, 698.0, 0.8), (600.0, 730.0, 0.99))
    d = f.decide(box, 0.9, wps, None, PersonMask(mask, "pose", feet))
    assert d.relevant and d.contact_px == (630.0, 698.0) and d.contact_source == "landmarks" and d.feet_visible
    assert d.ground == pytest.approx(cam.ground_point(630.0, 698.0))
    d = f.decide(box, 0.9, wps, None, PersonMask(mask, "pose", ((636.0, 680.0, 0.9), (700.0, 600.0, 0.9))))
    assert d.contact_px == (668.0, 690.0), d.to_json()
    hidden = ((640.0, 690.0, 0.2), (600.0, 730.0, 0.99))
    d = f.decide(box, 0.9, wps, None, PersonMask(mask, "pose", hidden))
    assert d.reason == "feet_not_visible" and d.feet_visible is False and d.ground is None
    # No landmarks: the mask's lowest row, at the mean column of its lowest rows.
    d = f.decide(box, 0.9, wps, None, PersonMask(mask, "grabcut"))
    assert d.relevant and d.contact_px == (634.5, 690.0) and d.contact_source == "mask"
    # The same mask 20 px lower ends within 5% of its height of the edge: cut off at the shins.
    low, low_box = np.roll(mask, 20, axis=0), (600.0, 270.0, 680.0, 710.0)
    d = f.decide(low_box, 0.9, wps, None, PersonMask(low, "grabcut"))
    assert d.reason == "feet_not_visible", d.to_json()
    d = RelevanceFilter(cam, RelevanceConfig(feet_margin_share=0.0)).decide(low_box, 0.9, wps, None, PersonMask(low, "grabcut"))
    assert d.relevant, d.to_json()


def _frames_and_images(dataset):
    images, frames = {}, {}
    with open(dataset / "frames.mcap", "rb") as fh:
        topics = ["/salsa/camera/compressed", "/salsa/frames"]
        for _, ch, msg, dec in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=topics):
            (images if ch.topic.endswith("compressed") else frames)[msg.sequence] = dec
    return [(frames[k], images[k]) for k in sorted(frames)]


def _people_in_view(truth, world, camera, fr):
    """(true ground point in base_link, true box bottom v, box) of each pedestrian in view."""
    t = (fr.stamp_ns - truth["start_ns"]) / 1e9
    pose = camera.camera_pose(t)
    c, s = math.cos(fr.pose.yaw), math.sin(fr.pose.yaw)
    out = []
    for p in world.pedestrians:
        wx, wy = p.position(t)
        box = camera.person_box(pose, wx, wy, p.height)
        if box is None:
            continue
        depth, u, v_head, v_feet = box
        half = 0.2 * (v_feet - v_head)
        if not (0 <= u < camera.w) or v_feet >= camera.h:
            continue
        dx, dy = wx - fr.pose.x, wy - fr.pose.y
        out.append(((c * dx + s * dy, -s * dx + c * dy), v_feet, (u - half, v_head, u + half, v_feet)))
    return out


@pytest.fixture(scope="module")
def labelled_sidewalk(make_bag, tmp_path_factory):
    from salsa_testkit.people import person_bank
    from salsa_testkit.scandgen.camera import Camera
    from salsa_testkit.scandgen.world import World

    bag = make_bag("relevance", robot="jackal", scenario="sidewalk", seconds=8.0, compression="lz4")
    truth = json.loads((bag.parent / (bag.name + ".world.json")).read_text())
    out = tmp_path_factory.mktemp("rel") / "ds"
    run_salsa("label", bag, "--out", out)
    world = World.from_json(truth["world"])
    camera = Camera(truth["profile"], world, truth["seconds"], person_bank())
    return truth, world, camera, _frames_and_images(out)


def test_decisions_from_true_boxes_match_the_world(labelled_sidewalk):
    """With the true box of each person, the back-projected contact is where the person
    stands, and the decision follows the true distance to the recorded path."""
    truth, world, camera, frames = labelled_sidewalk
    filt = RelevanceFilter(given(CameraModel.from_profile(truth["profile"])))
    kept = rejected = 0
    for fr, _ in frames:
        wps = [[w.x, w.y, w.yaw] for w in fr.waypoints]
        for (gx, gy), _, box in _people_in_view(truth, world, camera, fr):
            dec = filt.decide(box, 1.0, wps)
            if dec.reason in ("area_small", "cut_off", "cut_off_side"):
                continue
            assert math.hypot(dec.ground[0] - gx, dec.ground[1] - gy) < 0.01, (fr.index, dec.to_json(), (gx, gy))
            true_dist = distance_to_path(gx, gy, wps, RelevanceConfig().path_extension_m)
            assert abs(dec.path_distance - true_dist) < 0.01 if dec.path_distance is not None else dec.reason == "out_of_range"
            assert dec.relevant == (true_dist <= 1.0 and math.hypot(gx, gy) <= 30.0), (fr.index, dec.to_json(), true_dist)
            kept += dec.relevant
            rejected += dec.reason == "off_path"
    assert kept >= 5 and rejected >= 5, (kept, rejected)


def test_detected_people_back_project_near_the_true_ones(labelled_sidewalk):
    """SSDLite on the generated images: each near person is found, with its box bottom close
    to the true feet, so that the decision agrees with the world's where it is clear-cut."""
    from salsa_workers.models.ssdlite import SSDLiteDetector

    truth, world, camera, frames = labelled_sidewalk
    filt = RelevanceFilter(given(CameraModel.from_profile(truth["profile"])))
    det = SSDLiteDetector(score_threshold=0.4)
    found = missed = agree = 0
    for fr, im in frames:
        img = cv2.imdecode(np.frombuffer(bytes(im.data), np.uint8), cv2.IMREAD_COLOR)
        wps = [[w.x, w.y, w.yaw] for w in fr.waypoints]
        boxes = [d.box for d in det.detect(img)]
        for (gx, gy), v_feet, tbox in _people_in_view(truth, world, camera, fr):
            if math.hypot(gx, gy) > 8.0:
                continue
            overlap = [b for b in boxes if min(b[2], tbox[2]) - max(b[0], tbox[0]) > 0.5 * (tbox[2] - tbox[0]) and b[1] < v_feet and b[3] > tbox[1]]
            if not overlap:
                missed += 1
                continue
            b = max(overlap, key=lambda b: b[3])
            found += 1
            # The feet, within a tenth of the person's height in the image.
            assert abs(b[3] - v_feet) < 0.1 * (v_feet - tbox[1]) + 5, (fr.index, b, v_feet)
            true_dist = distance_to_path(gx, gy, wps, RelevanceConfig().path_extension_m)
            if abs(true_dist - 1.0) > 0.5:
                dec = filt.decide(b, 1.0, wps)
                assert dec.relevant == (true_dist <= 1.0), (fr.index, dec.to_json(), (gx, gy), true_dist)
                agree += 1
    # Some are hidden behind nearer people; the detector finds about two in three here, as on vtest.
    assert found >= 10 and found >= 2 * missed and agree >= 5, (found, missed, agree)


def person_scene(cam: CameraModel, at=(4.0, 0.5), wall_x=8.0):
    """LiDAR points of a person (the near half of a 0.2 m ring, as the sensor sees a body)
    standing at `at`, a wall across the view behind, and the person's image box."""
    a = np.linspace(-math.pi / 2, math.pi / 2, 15) + math.atan2(at[1] - cam.mount_xyz[1], at[0] - cam.mount_xyz[0]) + math.pi
    body = np.stack([at[0] + 0.2 * np.cos(a), at[1] + 0.2 * np.sin(a)], axis=1)
    wall = np.stack([np.full(200, wall_x), np.linspace(-5, 5, 200)], axis=1)
    feet = cam.project(np.array([at[0], at[1], -cam.base_height_m]))
    head = cam.project(np.array([at[0], at[1], 1.7 - cam.base_height_m]))
    assert feet is not None and head is not None
    half = 0.25 * (feet[1] - head[1])
    return np.concatenate([body, wall]), (feet[0] - half, head[1], feet[0] + half, feet[1])


@pytest.mark.parametrize("robot", ["jackal", "spot"])
def test_lidar_places_the_person_where_the_camera_model_is_wrong(robot):
    true_cam = CameraModel.from_profile(PROFILES[robot])
    true_cam = CameraModel(**{**true_cam.__dict__, "mount_rpy": (0.0, math.radians(4.0), 0.0)})  # really pitched 4 degrees down
    assumed = CameraModel.from_profile(PROFILES[robot])  # the profile says level
    points, box = person_scene(true_cam)
    wps = [[0.5 * i, 0.0, 0.0] for i in range(1, 9)]
    d = RelevanceFilter(assumed).decide(box, 0.9, wps, points)
    assert d.ground_source == "lidar" and d.ground is not None
    assert math.hypot(d.ground[0] - 4.0, d.ground[1] - 0.5) < 0.25, d
    # The camera alone is far off (the box bottom is back-projected through a level mount).
    assert d.camera_distance is not None and d.lidar_distance is not None and abs(d.camera_distance - d.lidar_distance) > 0.5
    j = d.to_json()
    assert j["ground_source"] == "lidar" and j["disagreement"] == pytest.approx(abs(d.camera_distance - d.lidar_distance), abs=1e-3)
    # Without points, or with grounding off, the camera back-projection is the fallback.
    for decided in (RelevanceFilter(assumed).decide(box, 0.9, wps, None),
                    RelevanceFilter(assumed, RelevanceConfig(lidar_grounding=False)).decide(box, 0.9, wps, points)):
        assert decided.ground_source == "camera" and decided.lidar_distance is None


def test_a_person_placed_only_by_a_guess_is_unplaced():
    """Issue 24, item 4: the camera alone places a person only through a calibrated model,
    and a LiDAR placement that a calibrated camera contradicts is no placement either."""
    assumed = CameraModel.from_profile(PROFILES["jackal"])
    assert not assumed.calibrated
    given = CameraModel(**{**assumed.__dict__, "intrinsics_source": "camera_info", "mount_source": "config"})
    fitted = CameraModel(**{**assumed.__dict__, "mount_source": "fitted"})
    assert given.calibrated and fitted.calibrated
    assert not CameraModel(**{**assumed.__dict__, "intrinsics_source": "camera_info"}).calibrated
    points, box = person_scene(assumed, at=(6.0, 0.3))
    wps = [[0.8 * i, 0.0, 0.0] for i in range(1, 9)]
    # The camera alone: a guess through the profile's model, a measurement through a given one.
    guess = RelevanceFilter(assumed).decide(box, 0.9, wps, None)
    assert (guess.relevant, guess.reason, guess.placement, guess.ground_source, guess.path_distance) == (False, "unplaced", "assumed_camera", "camera", None)
    assert guess.ground is not None and guess.to_json()["placement"] == "assumed_camera"
    for cam in (given, fitted):
        d = RelevanceFilter(cam).decide(box, 0.9, wps, None)
        assert d.relevant and d.placement == "camera", d
    # The LiDAR: confirmed by a calibrated camera; on its own with the profile's.
    confirmed = RelevanceFilter(given).decide(box, 0.9, wps, points)
    assert confirmed.relevant and confirmed.placement == "lidar_confirmed", confirmed
    alone = RelevanceFilter(assumed).decide(box, 0.9, wps, points)
    assert alone.relevant and alone.placement == "lidar", alone
    # A calibrated-looking model that is wrong: the camera 30 cm lower than it really is
    # brings the feet three times closer, and the LiDAR says 6 m: one of them is wrong.
    low = CameraModel(**{**given.__dict__, "mount_xyz": (given.mount_xyz[0], 0.0, 0.15)})
    d = RelevanceFilter(low).decide(box, 0.9, wps, points)
    assert d.lidar_distance is not None and d.camera_distance is not None and d.camera_distance < d.lidar_distance / 2, d
    assert (d.relevant, d.reason, d.placement, d.ground_source) == (False, "unplaced", "disagreement", "lidar"), d
    # The bound is configurable: widened past the disagreement, the LiDAR's placement stands.
    wide = RelevanceConfig(max_disagreement_share=0.9)
    assert RelevanceFilter(low, wide).decide(box, 0.9, wps, points).placement == "lidar_confirmed"
    # The LiDAR finds no person but sees past the place the camera gives (a wall at 12 m,
    # nothing at 6 m): nobody stands there, so the camera's placement is no placement either.
    points, box = person_scene(assumed, at=(6.0, 0.3), wall_x=12.0)
    wall_only = points[15:]
    d = RelevanceFilter(given).decide(box, 0.9, wps, wall_only)
    assert (d.relevant, d.reason, d.placement, d.ground_source) == (False, "unplaced", "disagreement", "camera"), d
    # Returns at the camera's place that are not person-shaped leave it standing (a person
    # beside a pillar, say), as does a wedge with nothing in it.
    pillar = np.concatenate([wall_only, [[6.0 + 0.05 * i, 0.3] for i in range(4)]])  # a thin line of returns: no body
    assert RelevanceFilter(given).decide(box, 0.9, wps, pillar).placement == "camera"
    assert RelevanceFilter(given).decide(box, 0.9, wps, np.zeros((0, 2))).placement == "camera"


def test_feet_hidden_behind_something_are_not_visible_feet():
    """Issue 24, item 5: with a calibrated camera, the LiDAR says where the ground under the
    person is; a mask that stops well short of that row has its feet hidden (a hedge, a
    bench), even where the pose model puts confident foot landmarks there."""
    from salsa_workers.models.segment import PersonMask

    cam = given_camera("jackal")
    points, box = person_scene(cam, at=(6.0, 0.3))
    wps = [[0.8 * i, 0.0, 0.0] for i in range(1, 9)]
    x0, y0, x1, y1 = (int(round(v)) for v in box)

    def mask_down_to(share: float) -> np.ndarray:
        m = np.zeros((cam.height, cam.width), np.uint8)
        m[y0 : y0 + int(share * (y1 - y0)), x0 + 5 : x1 - 5] = 255
        return m

    guessed_feet = (((x0 + x1) / 2 - 5, y1 - 3, 0.9), ((x0 + x1) / 2 + 5, y1 - 2, 0.9))
    whole = RelevanceFilter(cam).decide(box, 0.9, wps, points, PersonMask(mask_down_to(1.0), "pose", guessed_feet))
    assert whole.relevant and whole.feet_visible, whole
    for hidden in (PersonMask(mask_down_to(0.7), "pose", guessed_feet), PersonMask(mask_down_to(0.7), "grabcut")):
        d = RelevanceFilter(cam).decide(box, 0.9, wps, points, hidden)
        assert (d.relevant, d.reason, d.feet_visible) == (False, "feet_not_visible", False), d
        assert d.ground_source == "lidar" and d.ground is not None
    # A stride's spread is within the tolerance: the mask 8% short of the row still stands.
    assert RelevanceFilter(cam).decide(box, 0.9, wps, points, PersonMask(mask_down_to(0.92), "pose", guessed_feet)).relevant
    # Without the LiDAR, or through the profile's assumed camera, the ground's row is unknown.
    assumed = CameraModel.from_profile(PROFILES["jackal"])
    assert RelevanceFilter(assumed).decide(box, 0.9, wps, points, PersonMask(mask_down_to(0.7), "pose", guessed_feet)).feet_visible


def test_the_relevance_reasons_and_placements_are_the_declared_ones():
    import inspect

    from salsa_workers import _codec, relevance

    source = inspect.getsource(relevance)
    said = set(re.findall(r'"(area_small|area_large|cut_off|cut_off_side|feet_not_visible|above_horizon|unplaced|out_of_range|off_path)"', source))
    assert said == set(_codec.RELEVANCE_REASONS)
    for placement in _codec.PLACEMENTS:
        assert f'"{placement}"' in source, placement
    spec = (ROOT / "dataset_schema" / "SPEC.md").read_text()
    assert all(f"`{n}`" in spec for n in [*_codec.RELEVANCE_REASONS, *_codec.PLACEMENTS, *_codec.INTRINSICS_SOURCES, *_codec.MOUNT_SOURCES])


def test_lidar_ignores_what_is_not_person_shaped():
    cam = CameraModel.from_profile(PROFILES["jackal"])
    points, box = person_scene(cam)
    wall_only = points[15:]  # the wall behind: too wide for a person
    wps = [[0.5 * i, 0.0, 0.0] for i in range(1, 9)]
    assert RelevanceFilter(cam).decide(box, 0.9, wps, wall_only).ground_source == "camera"
    # A cluster where the box would make the person 0.5 m tall (a box much shorter than it).
    x0, y0, x1, y1 = box
    short = (x0, y1 - (y1 - y0) * 0.3, x1, y1)
    assert RelevanceFilter(cam).decide(short, 0.9, wps, points).ground_source == "camera"
    # Points outside the box's bearings do not count.
    moved = points[:15] + np.array([0.0, 3.0])
    assert RelevanceFilter(cam).decide(box, 0.9, wps, moved).ground_source == "camera"


def person_box(cam: CameraModel, at, height: float = 1.7, half_width: float = 0.4):
    feet = cam.project(np.array([at[0], at[1], -cam.base_height_m]))
    head = cam.project(np.array([at[0], at[1], height - cam.base_height_m]))
    assert feet is not None and head is not None
    w = half_width * (feet[1] - head[1]) / height
    return (feet[0] - w, head[1], feet[0] + w, feet[1])


@pytest.mark.parametrize("case", ["stride-oblique", "stride-across", "pair-abreast", "child", "far-20m"])
def test_lidar_places_real_walking_bodies_at_sidewalk_ranges(case):
    """Issue 24: bodies as a LiDAR sees them (legs mid-stride, swinging arms, two people
    abreast, a child, 20 m away) are placed by the LiDAR within 0.25 m of their centre; the
    diagonal-extent rule of before refused the stride and the pair."""
    cam = CameraModel.from_profile(PROFILES["jackal"])
    at = {"stride-oblique": (8.6, 1.0), "stride-across": (12.0, -1.0), "pair-abreast": (10.0, 0.6), "child": (9.0, 0.4), "far-20m": (19.5, 1.5)}[case]
    if case == "stride-oblique":
        parts = walker(*at, heading=math.radians(135))
    elif case == "stride-across":
        parts = walker(*at, heading=math.radians(90))
    elif case == "pair-abreast":
        parts = walker(at[0], at[1] - 0.4, math.radians(100)) + walker(at[0], at[1] + 0.4, math.radians(100))
    elif case == "child":
        parts = walker(*at, heading=math.radians(60), child=True)
    else:
        parts = walker(*at, heading=math.radians(180))
    points = body_points(cam.mount_xyz, parts)
    height = 1.1 if case == "child" else 1.7
    box = person_box(cam, at, height, half_width=0.8 if case == "pair-abreast" else 0.4)
    wps = [[1.0 * i, 0.0, 0.0] for i in range(1, 9)]
    d = RelevanceFilter(cam).decide(box, 0.9, wps, points)
    assert d.ground_source == "lidar", (case, d.to_json())
    assert math.hypot(d.ground[0] - at[0], d.ground[1] - at[1]) < 0.25, (case, d.ground, at)


def test_lidar_does_not_take_a_fence_along_the_line_of_sight_for_a_person():
    """Across the line of sight the box's own bearings bound what is seen; along it, a fence
    or a parked car's side is deeper than any stride and is refused."""
    cam = CameraModel.from_profile(PROFILES["jackal"])
    at = (10.0, 0.0)
    fence = [(x, 0.1, 0.06) for x in np.arange(9.0, 12.0, 0.15)]
    wps = [[1.0 * i, 0.0, 0.0] for i in range(1, 9)]
    d = RelevanceFilter(cam).decide(person_box(cam, at), 0.9, wps, body_points(cam.mount_xyz, fence))
    assert d.ground_source == "camera", d.to_json()
