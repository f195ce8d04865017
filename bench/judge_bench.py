"""Removal judged by a model that did not make it (issue 15): for every object pair the
embedded CPU pipeline makes, does BlazePose (mediapipe's pose model, not the SSDLite
detector that found the people) still find a person where one was replaced? Before issue 15
(whole-frame detection, no judge in verification, the mask grown 6 px as the hole) and now
(tiles, BlazePose in verification, the hole of SPEC.md "Pairs").

    python bench/judge_bench.py [--frames 10]

Sets: vtest.avi (every 80th frame, 640x480, everyone relevant as in tests/test_pairs.py), the
ultralytics wheel's bus.jpg with a path through its two pedestrians (tests/test_real_photos.py),
and the frames with people of a generated 20 s Jackal sidewalk bag (bench/out, built by
grounding_bench.py). Per set and pipeline: object pairs made; the share in which a separate
BlazePose finds no person on the scene after removal (before the object is drawn) and on the
pair's edited image (the object drawn: a fire hydrant can look like a body to it); the share
SSDLite's verification passed; object pairs verified per frame; seconds per frame.
Target: the judge finds no person in >= 99% of object pairs.
"""

from __future__ import annotations

import argparse
import importlib.resources
import os
import statistics
import time
from pathlib import Path

import cv2

from salsa_testkit.people import default_video
from salsa_testkit.scandgen.profiles import PROFILES
from salsa_workers.models.judge import BlazePoseJudge
from salsa_workers.pipeline import build
from salsa_workers.reader import open_dataset
from salsa_workers.relevance import CameraModel

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("SALSA_PERSON_BANK", str(default_video()))

BEFORE = {"detector": {"tile_px": 0}, "judge": {"name": "none"}, "editor": {"removal_grow": 0.0}}


def vtest(n: int):
    cap = cv2.VideoCapture(str(ROOT.parent / "shared" / "data" / "vtest.avi"))
    cam = CameraModel(640, 480, 600.0, 600.0, 320.0, 240.0, (0.0, 0.0, 7.0), (0.0, 0.5, 0.0), 0.0)
    out, i = [], 0
    while len(out) < n:
        ok, f = cap.read()
        if not ok:
            break
        if i % 80 == 0:
            out.append((cv2.resize(f, (640, 480)), [[2.0 * k, 0.0, 0.0] for k in range(1, 9)], cam))
        i += 1
    return out, {"max_path_distance_m": 1e3, "max_range_m": 1e3}


def bus():
    img = cv2.imread(str(importlib.resources.files("ultralytics") / "assets" / "bus.jpg"))
    cam = CameraModel(810, 1080, 900.0, 900.0, 405.0, 540.0, (0.0, 0.0, 1.5))
    return [(img, [[1.0 * i, 0.2 * i, 0.0] for i in range(1, 9)], cam)], {}


def generated():
    ds = open_dataset(ROOT / "bench" / "out" / "grounding-as_the_profile-20s.ds")
    cam = CameraModel.from_profile(PROFILES["jackal"])
    return [(cv2.cvtColor(f["image"], cv2.COLOR_RGB2BGR), f["waypoints"], cam) for f in ds.frames() if f["people"]], {}


def share(n: int, of: int) -> str:
    return f"{100 * n / of:.1f}%" if of else "-"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=10)
    a = ap.parse_args()
    judge = BlazePoseJudge()
    sets = {"vtest.avi": vtest(a.frames), "bus.jpg": bus()}
    if (ROOT / "bench" / "out" / "grounding-as_the_profile-20s.ds" / "pairs.mcap").exists():
        sets["generated bag"] = generated()
    print("object pairs: share where BlazePose finds no person where one was replaced")
    print(f"{'set':16}{'pipeline':>10}{'frames':>8}{'made':>6}{'gone (removed)':>16}{'gone (edited)':>15}{'SSDLite passed':>16}"
          f"{'verified/frame':>16}{'s/frame':>9}")
    for name, (frames, relevance) in sets.items():
        for label, config in (("before", BEFORE), ("now", {})):
            gen = build({**config, "relevance": relevance})
            made = gone_removed = gone_edited = passed = verified = 0
            times = []
            for k, (img, wps, cam) in enumerate(frames):
                t0 = time.perf_counter()
                r = gen.run(img, wps, cam, name, k, k, 7)
                times.append(time.perf_counter() - t0)
                for p in r.pairs + r.dropped:
                    if p.kind != "object" or p.removed is None:
                        continue
                    made += 1
                    gone_removed += all(not judge.judge(p.removed, b).person for b in p.boxes)
                    gone_edited += all(not judge.judge(p.edited, b).person for b in p.boxes)
                    passed += p.drop_reason not in ("person_still_detected", "outside_mask_changed")
                    verified += p.verified
            print(f"{name:16}{label:>10}{len(frames):8d}{made:6d}{share(gone_removed, made):>16}{share(gone_edited, made):>15}{share(passed, made):>16}"
                  f"{verified / len(frames):16.1f}{statistics.median(times):9.2f}")
    print("target: >= 99% gone to the independent judge")


if __name__ == "__main__":
    main()
