"""Person detection at sidewalk scale (issue 15): recall and precision at IoU >= 0.5 of the
embedded detector (SSDLite), on the whole frame only (as before) and with tiles (now), against
boxes no detector drew:

- vtest.avi: the hand-checked boxes of tests/fixtures/vtest_people.json (768x576, 10 frames);
- the two street photos inside the ultralytics wheel: tests/fixtures/photo_people.json;
- frames of a generated 1280x720 Jackal sidewalk bag: the boxes the generator drew its people
  in (the cutout's mask extent), people cut by the image's edges or more than 30% hidden by a
  nearer one ignored.

    python bench/detection_bench.py [--seconds 20] [--min-height 80]

Recall: of the whole pedestrians at least `--min-height` px tall. Precision: of the
detections at least 0.8 times that tall (smaller ones may be people nobody annotated); a
detection on an ignored person (IoU >= 0.3, or 70% of it inside their box: a part of a
person cut off by the edge) counts neither way. Latency: median ms per frame
on one core (OpenCV single-threaded), per set.
"""

from __future__ import annotations

import argparse
import importlib.resources
import json
import math
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from salsa_testkit.people import person_bank
from salsa_testkit.scandgen import generate
from salsa_testkit.scandgen.camera import Camera
from salsa_testkit.scandgen.world import World
from salsa_workers.boxes import inside_share, iou
from salsa_workers.models.ssdlite import SSDLiteDetector

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"


def vtest_set() -> list[tuple[np.ndarray, list, list]]:
    ann = json.loads((ROOT / "tests" / "fixtures" / "vtest_people.json").read_text())
    cap = cv2.VideoCapture(str((ROOT / ann["video"]).resolve()))
    out, i = [], 0
    while True:
        ok, f = cap.read()
        if not ok:
            break
        if str(i) in ann["frames"]:
            t = ann["frames"][str(i)]
            out.append((f, t["people"], t.get("ignore", [])))
        i += 1
    return out


def photo_set() -> list[tuple[np.ndarray, list, list]]:
    ann = json.loads((ROOT / "tests" / "fixtures" / "photo_people.json").read_text())
    out = []
    for name, t in ann["photos"].items():
        img = cv2.imread(str(importlib.resources.files("ultralytics") / "assets" / name))
        assert img is not None and [img.shape[1], img.shape[0]] == t["size"], name
        out.append((img, t["people"], t["ignore"]))
    return out


def generated_set(seconds: float, frames: int) -> list[tuple[np.ndarray, list, list]]:
    """Frames of a generated bag as the bag holds them (the same render, JPEG at the
    generator's quality), with the generator's people boxes."""
    bag = OUT / f"detection-sidewalk-{int(seconds)}s.bag"
    if not bag.exists():
        generate(bag, robot="jackal", scenario="sidewalk", seconds=seconds, camera_rate=2.0, compression="lz4")
    truth = json.loads(Path(str(bag) + ".world.json").read_text())
    world = World.from_json(truth["world"])
    camera = Camera(truth["profile"], world, truth["seconds"], person_bank())
    out = []
    for k in range(frames):
        t = (k + 0.5) * truth["seconds"] / frames
        ok, jpeg = cv2.imencode(".jpg", camera.render(t), [cv2.IMWRITE_JPEG_QUALITY, 85])
        assert ok
        img = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)
        people, ignore = [], []
        boxes = sorted(camera.person_boxes(t), key=lambda b: b[0])  # nearest first
        for i, (_, box) in enumerate(boxes):
            x0, y0, x1, y1 = box
            hidden = max((inside_share(box, nearer) for _, nearer in boxes[:i]), default=0.0)
            cut = x0 < 0 or y0 < 0 or x1 > camera.w or y1 > camera.h
            if x1 <= 0 or y1 <= 0 or x0 >= camera.w or y0 >= camera.h:
                continue
            (ignore if cut or hidden > 0.3 else people).append([max(0.0, x0), max(0.0, y0), min(camera.w, x1), min(camera.h, y1)])
        out.append((img, people, ignore))
    return out


def score(found: list[list], truth, min_height: float) -> tuple[int, int, int, int]:
    """(people hit, people missed, detections right, detections wrong)."""
    hit = missed = right = wrong = 0
    for dets, (_, people, ignore) in zip(found, truth):
        used: set[int] = set()
        for box in dets:  # highest score first
            best = max(((iou(box, p), j) for j, p in enumerate(people) if j not in used), default=(0.0, -1))
            if best[0] >= 0.5:
                used.add(best[1])
                if box[3] - box[1] >= 0.8 * min_height:
                    right += 1
            elif box[3] - box[1] >= 0.8 * min_height and not any(iou(box, g) >= 0.3 or inside_share(box, g) >= 0.7 for g in ignore):
                wrong += 1
        tall = [j for j, p in enumerate(people) if p[3] - p[1] >= min_height]
        hit += sum(j in used for j in tall)
        missed += sum(j not in used for j in tall)
    return hit, missed, right, wrong


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--min-height", type=float, default=80.0)
    ap.add_argument("--tiles", default="", help="more tile settings to compare, e.g. 448:0.5:0.5,320:0.4:0.25 (px:overlap:overlap_x)")
    a = ap.parse_args()
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    cv2.setNumThreads(1)
    OUT.mkdir(parents=True, exist_ok=True)
    sets = {"vtest.avi (768x576)": vtest_set(), "ultralytics photos": photo_set(),
            "generated bag (1280x720)": generated_set(a.seconds, a.frames)}
    now = SSDLiteDetector()
    detectors = {"whole frame (before)": SSDLiteDetector(tile_px=0), f"tiles {now.tile_px}/{now.tile_overlap:g}/{now.tile_overlap_x:g} (now)": now}
    for spec in filter(None, a.tiles.split(",")):
        px, overlap, overlap_x = spec.split(":")
        detectors[f"tiles {px}/{overlap}/{overlap_x}"] = SSDLiteDetector(tile_px=int(px), tile_overlap=float(overlap), tile_overlap_x=float(overlap_x))
    print(f"person detection, IoU >= 0.5; recall of whole pedestrians >= {a.min_height:.0f} px tall, "
          f"precision of detections >= {0.8 * a.min_height:.0f} px tall")
    print(f"{'set':26}{'detector':>22}{'people':>8}{'recall':>8}{'dets':>6}{'precision':>11}{'ms/frame':>10}")
    totals: dict[str, list[int]] = {}
    for sname, truth in sets.items():
        for dname, det in detectors.items():
            det.detect(truth[0][0])  # warm-up
            found, times = [], []
            for img, _, _ in truth:
                t0 = time.perf_counter()
                found.append([d.box for d in det.detect(img)])
                times.append(time.perf_counter() - t0)
            hit, missed, right, wrong = score(found, truth, a.min_height)
            tot = totals.setdefault(dname, [0, 0, 0, 0])
            for i, v in enumerate((hit, missed, right, wrong)):
                tot[i] += v
            recall = hit / (hit + missed) if hit + missed else math.nan
            precision = right / (right + wrong) if right + wrong else math.nan
            print(f"{sname:26}{dname:>22}{hit + missed:8d}{recall:8.2f}{right + wrong:6d}{precision:11.2f}{1000 * statistics.median(times):10.0f}")
    for dname, (hit, missed, right, wrong) in totals.items():
        print(f"{'all sets':26}{dname:>22}{hit + missed:8d}{hit / (hit + missed):8.2f}{right + wrong:6d}{right / (right + wrong):11.2f}")
    print("target: recall >= 0.9 and precision >= 0.9")


if __name__ == "__main__":
    main()
