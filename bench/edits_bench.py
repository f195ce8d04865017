"""What the embedded CPU pipeline's edits do to the rest of the scene (issue 23, items 2 and
3), on real photos nobody here made: ultralytics' bus.jpg (three people side by side), the
KITTI sample (a walker) and vtest.avi frames 0, 80 and 640 (a plaza crowd), everyone relevant.

    python bench/edits_bench.py [--out bench/out/edits_bench.json]

Per photo: pairs made and verified, the drop reasons, and three measures taken here with
models the pipeline does not use for the rule they check:
- bystander pixels: over verified object pairs, pixels of other people that the removal
  changed (each other person's mask from mediapipe's selfie segmenter on their box, less
  the replaced person's own pose mask), the mean per pair;
- outside the person: over clothing and contrast variants, pixels changed outside the
  person's pose mask grown by 4 px, the largest;
- seconds per frame (OpenCV on one thread);
- judges of another family: OpenCV's HOG people detector (Dalal-Triggs, a linear SVM on
  gradient histograms), on a crop around each edited person scaled to 160 px tall, finds a
  person at their box (IoU >= 0.3): on the photo as it is (its recall, the baseline), in
  verified object pairs (a person left behind) and in verified appearance pairs (the person
  kept);
and over every photo's pairs together, the held-out ROC AUC of the edit classifier
(salsa_workers.detectability: 0.5, it cannot tell the edits' boundary bands from the photo's).
Run it on a checkout before issue 23 and after to compare (the note quotes both).
"""

from __future__ import annotations

import argparse
import collections
import importlib.resources
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np

from salsa_testkit.people import default_video
from salsa_workers.detectability import Sample, detectability
from salsa_workers.models.judge import SelfieRemainsJudge
from salsa_workers.pipeline import build
from salsa_workers.relevance import CameraModel

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("SALSA_PERSON_BANK", str(default_video()))
PATH = [[1.0 * i, 0.2 * i, 0.0] for i in range(1, 9)]


def photos():
    img = cv2.imread(str(importlib.resources.files("ultralytics") / "assets" / "bus.jpg"))
    yield "bus.jpg", img, CameraModel(810, 1080, 900.0, 900.0, 405.0, 540.0, (0.0, 0.0, 1.5))
    img = cv2.imread(str(ROOT / "tests" / "fixtures" / "kitti" / "000000.png"))
    yield "kitti 000000", img, CameraModel(img.shape[1], img.shape[0], 721.5, 721.5, 609.6, 172.9, (0.0, 0.0, 1.65))
    cap = cv2.VideoCapture(str(ROOT.parent / "shared" / "data" / "vtest.avi"))
    cam = CameraModel(640, 480, 600.0, 600.0, 320.0, 240.0, (0.0, 0.0, 7.0), (0.0, 0.5, 0.0), 0.0)
    for i in range(641):
        ok, f = cap.read()
        if i in (0, 80, 640):
            yield f"vtest {i}", f, cam


def selfie_mask(seg, img, box):
    """A person's pixels by the selfie segmenter, on a crop around their box, kept to the box
    (the crop may hold the replaced person too)."""
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    H, W = img.shape[:2]
    rect = (int(max(0, x0 - 0.3 * w)), int(max(0, y0 - 0.15 * h)), int(min(W, x1 + 0.3 * w)), int(min(H, y1 + 0.15 * h)))
    out = np.zeros((H, W), bool)
    out[rect[1]:rect[3], rect[0]:rect[2]] = seg.person_pixels(img, rect)
    keep = np.zeros_like(out)
    keep[int(y0):int(np.ceil(y1)), int(x0):int(np.ceil(x1))] = True
    return out & keep


HOG = cv2.HOGDescriptor()
HOG.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())


def hog_finds(img, box) -> bool:
    """Whether OpenCV's HOG people detector finds a person at `box` (IoU >= 0.3), on a crop
    around it scaled so the box is 160 px tall (its window is 64x128 with margins)."""
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    H, W = img.shape[:2]
    cx0, cy0, cx1, cy1 = int(max(0, x0 - 0.6 * w)), int(max(0, y0 - 0.25 * h)), int(min(W, x1 + 0.6 * w)), int(min(H, y1 + 0.25 * h))
    k = 160.0 / max(h, 1.0)
    crop = cv2.resize(img[cy0:cy1, cx0:cx1], None, fx=k, fy=k, interpolation=cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR)
    if crop.shape[0] < 128 or crop.shape[1] < 64:
        return False
    rects, _ = HOG.detectMultiScale(crop, winStride=(4, 4), padding=(8, 8), scale=1.05)
    want = ((x0 - cx0) * k, (y0 - cy0) * k, (x1 - cx0) * k, (y1 - cy0) * k)
    for rx, ry, rw, rh in rects:
        iw = min(want[2], rx + rw) - max(want[0], rx)
        ih = min(want[3], ry + rh) - max(want[1], ry)
        inter = max(0.0, iw) * max(0.0, ih)
        if inter / ((want[2] - want[0]) * (want[3] - want[1]) + rw * rh - inter) >= 0.3:
            return True
    return False


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "edits_bench.json")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    g = build({"relevance": {"max_path_distance_m": 1e3, "max_range_m": 1e3}})
    seg = SelfieRemainsJudge()
    rows = []
    samples = []
    print(f"{'photo':<14} {'made':>5} {'verified':>8} {'bystander px/pair':>18} {'outside person px':>18} {'s/frame':>8} "
          f"{'HOG: photo':>11} {'object':>8} {'appearance':>11}  drops")
    for name, img, cam in photos():
        t = time.perf_counter()
        r = g.run(img, PATH, cam, name, 0, 0, 7)
        secs = time.perf_counter() - t
        made = r.pairs + r.dropped
        for p in r.pairs:
            if p.mask.any() and p.contrast != "original":
                samples.append(Sample(p.pair_id, p.kind, p.variant, p.category, (name, 0), p.edited, img, p.mask, tuple(map(tuple, p.boxes))))
        drops = collections.Counter(p.drop_reason for p in r.dropped)
        own = {}
        bystander = []
        for p in r.pairs:
            if p.kind != "object":
                continue
            changed = cv2.absdiff(img, p.removed if p.removed is not None else p.edited).max(axis=2) > 0
            mine = np.zeros(img.shape[:2], bool)
            for i in p.people:
                if i not in own:
                    own[i] = g.segmenter.segment(img, r.people[i].box).mask > 0
                mine |= own[i]
            n = 0
            for k, d in enumerate(r.people):
                if k in p.people:
                    continue
                n += int((changed & selfie_mask(seg, img, d.box) & ~mine).sum())
            bystander.append(n)
        outside = 0
        for p in made:
            if p.variant in ("appearance/clothing", "contrast/low", "contrast/high") and p.drop_reason != "no_person_mask":
                i = p.people[0]
                if i not in own:
                    own[i] = g.segmenter.segment(img, r.people[i].box).mask > 0
                grown = cv2.dilate(own[i].astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))) > 0
                outside = max(outside, int(((cv2.absdiff(img, p.edited).max(axis=2) > 0) & ~grown).sum()))
        edited_people = sorted({i for p in r.pairs for i in p.people})
        hog = {"photo": [sum(hog_finds(img, r.people[i].box) for i in edited_people), len(edited_people)]}
        for kind in ("object", "appearance"):
            said = [hog_finds(p.edited, r.people[i].box) for p in r.pairs if p.kind == kind for i in p.people]
            hog[kind] = [sum(said), len(said)]
        row = {"photo": name, "made": len(made), "verified": len(r.pairs), "drops": dict(sorted((str(k), v) for k, v in drops.items())),
               "bystander_px_per_object_pair": round(float(np.mean(bystander)), 1) if bystander else None,
               "outside_person_px_max": outside, "seconds_per_frame": round(secs, 2), "hog_finds_person": hog}
        rows.append(row)
        fmt = {k: f"{v[0]}/{v[1]}" for k, v in hog.items()}
        print(f"{name:<14} {row['made']:>5} {row['verified']:>8} {str(row['bystander_px_per_object_pair']):>18} {outside:>18} {secs:>8.2f} "
              f"{fmt['photo']:>11} {fmt['object']:>8} {fmt['appearance']:>11}  {row['drops']}")
    tell = detectability(samples)
    print(f"edit classifier over {tell['pairs']} verified pairs ({tell['held_out_pairs']} held out): held-out ROC AUC {tell['auc']}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"photos": rows, "classifier_auc": tell["auc"]}, indent=1))


if __name__ == "__main__":
    main()
