"""Person masks on real vtest frames, against masks made independently by background
subtraction (the video's camera is fixed) for people who stand alone in their box."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
# Annotated people whose box holds no one else (checked on the zoomed frames).
ALONE = {"0": [0, 1, 2], "400": [0, 1, 2], "640": [0, 1, 2, 3, 4, 5]}


@pytest.fixture(scope="module")
def references():
    ann = json.loads((ROOT / "tests" / "fixtures" / "vtest_people.json").read_text())
    cap = cv2.VideoCapture(str((ROOT / ann["video"]).resolve()))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    bg = np.median(np.stack(frames[::10]), axis=0).astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    out = []
    for key, idx in ALONE.items():
        f = frames[int(key)]
        diff = cv2.absdiff(f, bg).astype(np.int16).sum(axis=2)
        fg = np.where(diff > 60, 255, 0).astype(np.uint8)
        fg = cv2.morphologyEx(cv2.morphologyEx(fg, cv2.MORPH_OPEN, k), cv2.MORPH_CLOSE, k, iterations=2)
        for i in idx:
            x0, y0, x1, y1 = ann["frames"][key]["people"][i]
            ref = np.zeros_like(fg)
            ref[y0:y1, x0:x1] = fg[y0:y1, x0:x1]
            out.append((f, (x0, y0, x1, y1), ref))
    return out


def iou(a, b):
    return ((a > 0) & (b > 0)).sum() / max(1, ((a > 0) | (b > 0)).sum())


@pytest.mark.parametrize("backend", ["mediapipe-pose", "grabcut"])
def test_masks_match_background_subtraction(references, backend):
    from salsa_workers.models.segment import GrabCutSegmenter, PoseSegmenter

    seg = PoseSegmenter() if backend == "mediapipe-pose" else GrabCutSegmenter()
    scores, methods = [], []
    for frame, box, ref in references:
        m = seg.segment(frame, box)
        assert m.mask.shape == frame.shape[:2] and m.mask.dtype == np.uint8
        # The mask stays near its box.
        ys, xs = np.nonzero(m.mask)
        x0, y0, x1, y1 = box
        assert xs.min() >= x0 - 0.2 * (x1 - x0) and xs.max() <= x1 + 0.2 * (x1 - x0)
        scores.append(iou(m.mask, ref))
        methods.append(m.method)
    assert min(scores) >= 0.6 and float(np.mean(scores)) >= 0.75, scores
    if backend == "mediapipe-pose":
        # The learned masks, not the fallback, on these clear views.
        assert methods.count("pose") >= len(methods) - 1, methods


def test_grabcut_is_deterministic(references):
    from salsa_workers.models.segment import GrabCutSegmenter

    frame, box, _ = references[0]
    a = GrabCutSegmenter().segment(frame, box).mask
    b = GrabCutSegmenter().segment(frame, box).mask
    assert np.array_equal(a, b)
