"""The bag generator's camera mounts: a mount other than the profile's renders from where the
camera really is, and its geometry is the workers' camera model's."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from salsa_testkit.scandgen import generate
from salsa_testkit.scandgen.camera import Camera
from salsa_testkit.scandgen.profiles import PROFILES
from salsa_testkit.scandgen.world import scenario
from salsa_workers.relevance import CameraModel


def test_the_profiles_own_mount_gives_the_same_bag(tmp_path):
    mount = PROFILES["jackal"]["camera"]["mount"]
    a = tmp_path / "a.bag"
    b = tmp_path / "b.bag"
    generate(a, robot="jackal", seconds=2.0, camera_rate=5.0)
    generate(b, robot="jackal", seconds=2.0, camera_rate=5.0, camera_mount=mount)
    assert a.read_bytes() == b.read_bytes()
    truth = json.loads(Path(str(b) + ".world.json").read_text())
    assert truth["camera_mount"] == {"xyz": mount["xyz"], "rpy": mount["rpy"]}


@pytest.mark.parametrize("pitch_deg,roll_deg,dz", [(3.0, 0.0, 0.1), (-3.0, 1.0, 0.0), (6.0, -2.0, 0.1)])
def test_a_tilted_camera_sees_people_where_the_camera_model_puts_them(pitch_deg, roll_deg, dz):
    profile = PROFILES["jackal"]
    x, y, z = profile["camera"]["mount"]["xyz"]
    mount = {"xyz": [x, y, z + dz], "rpy": [math.radians(roll_deg), math.radians(pitch_deg), 0.0]}
    world = scenario("sidewalk", 10.0)
    cam = Camera(profile, world, 10.0, bank=None, mount=mount)
    true_model = CameraModel(**{**CameraModel.from_profile(profile).__dict__, "mount_xyz": tuple(mount["xyz"]), "mount_rpy": tuple(mount["rpy"])})
    checked = 0
    for t in (1.0, 3.0, 5.0, 7.0):
        rx, ry, ryaw = world.pose(t)
        c, s = math.cos(ryaw), math.sin(ryaw)
        for p in world.pedestrians:
            px, py = p.position(t)
            box = cam.person_box(cam.camera_pose(t), px, py, p.height)
            if box is None:
                continue
            _, u, _, v_feet = box
            bx, by = c * (px - rx) + s * (py - ry), -s * (px - rx) + c * (py - ry)
            g = true_model.ground_point(u, v_feet)
            assert g is not None and math.hypot(g[0] - bx, g[1] - by) < 1e-6, (t, g, (bx, by))
            checked += 1
    assert checked >= 4
