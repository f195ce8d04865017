"""The embedded person detector (SSDLite-MobileNetV2 in cv2.dnn) on real frames of vtest.avi
against the hand-checked annotation in tests/fixtures/vtest_people.json."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

ROOT = Path(__file__).resolve().parents[1]
ANNOTATION = ROOT / "tests" / "fixtures" / "vtest_people.json"


def iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def score(detections: dict, annotation: dict, iou_min: float) -> tuple[int, int, int]:
    """(hits, false alarms, misses): greedy matching by IoU, highest score first; a detection
    on an `ignore` person and anything under `min_height` is not scored."""
    tp = fp = fn = 0
    for key, truth in annotation["frames"].items():
        people = truth["people"]
        used: set[int] = set()
        for box in detections[key]:
            if box[3] - box[1] < annotation["min_height"]:
                continue
            best = max(((iou(box, p), j) for j, p in enumerate(people) if j not in used), default=(0.0, None))
            if best[0] >= iou_min:
                used.add(best[1])
                tp += 1
            elif not any(iou(box, g) >= 0.3 for g in truth.get("ignore", [])):
                fp += 1
        fn += len(people) - len(used)
    return tp, fp, fn


@pytest.fixture(scope="module")
def vtest_frames():
    ann = json.loads(ANNOTATION.read_text())
    video = (ROOT / ann["video"]).resolve()
    cap = cv2.VideoCapture(str(video))
    assert cap.isOpened(), video
    frames, i = {}, 0
    while True:
        ok, f = cap.read()
        if not ok:
            break
        if str(i) in ann["frames"]:
            frames[str(i)] = f
        i += 1
    assert len(frames) == len(ann["frames"]) >= 10
    return ann, frames


def test_opencv_is_the_pinned_4x():
    # OpenCV 5 has no TensorFlow importer; another package's cv2 may have shadowed ours.
    assert cv2.__version__.startswith("4."), cv2.__version__
    assert hasattr(cv2.dnn, "readNetFromTensorflow")


def test_ssdlite_recall_and_precision_on_vtest(vtest_frames):
    from salsa_workers.models.ssdlite import SSDLiteDetector

    ann, frames = vtest_frames
    det = SSDLiteDetector(score_threshold=0.3)
    found = {k: [d.box for d in det.detect(f)] for k, f in frames.items()}
    people = sum(len(v["people"]) for v in ann["frames"].values())
    assert people >= 50
    # IoU 0.4: vtest's people are 20-50 px wide and this model draws boxes ~10 px wider than
    # the person, which alone drops IoU under 0.5 for the narrow ones (hits average 0.7).
    tp, fp, fn = score(found, ann, 0.4)
    recall, precision = tp / (tp + fn), tp / (tp + fp)
    assert recall >= 0.65, (tp, fp, fn)
    assert precision >= 0.85, (tp, fp, fn)
    # The stricter figure, kept from regressing.
    tp5, fp5, fn5 = score(found, ann, 0.5)
    assert tp5 / (tp5 + fn5) >= 0.55 and tp5 / (tp5 + fp5) >= 0.7, (tp5, fp5, fn5)


def test_ssdlite_finds_nobody_in_an_empty_scene():
    import numpy as np

    from salsa_workers.models.ssdlite import SSDLiteDetector

    cap = cv2.VideoCapture(str(ROOT.parent / "shared" / "data" / "vtest.avi"))
    frames = []
    for i in range(400):
        ok, f = cap.read()
        if i % 20 == 0:
            frames.append(f)
    # The median of frames 20 apart is the plaza without its (moving) people.
    empty = np.median(np.stack(frames), axis=0).astype(np.uint8)
    dets = [d for d in SSDLiteDetector(score_threshold=0.5).detect(empty) if d.box[3] - d.box[1] >= 40]
    assert dets == [], dets


def test_missing_weights_name_the_file_and_the_config_key(tmp_path):
    from salsa_workers.models.ssdlite import SSDLiteDetector

    missing = tmp_path / "nope.pb"
    with pytest.raises(FileNotFoundError) as e:
        SSDLiteDetector(weights=str(missing))
    assert str(missing) in str(e.value) and "detector.weights" in str(e.value)


def test_tiles_cover_the_image_with_the_overlap_asked():
    from salsa_workers.models.ssdlite import tile_origins

    for length, tile, overlap in ((1280, 384, 0.2), (720, 384, 0.5), (768, 384, 0.2), (576, 384, 0.5), (1000, 300, 0.0)):
        o = tile_origins(length, tile, overlap)
        assert o[0] == 0 and o[-1] + tile == length, o
        assert all(b - a <= tile * (1 - overlap) + 1 for a, b in zip(o, o[1:])), o
        # The fewest: spread over one tile less, neighbours would share less than the overlap.
        if len(o) > 2:
            assert (length - tile) / (len(o) - 2) > tile * (1 - overlap), o
    assert tile_origins(300, 384, 0.5) == [0]


def test_tiles_find_the_walkers_the_whole_frame_misses(vtest_frames):
    """vtest's people 80 px and taller: SSDLite sees the 768x576 frame as 300x300, where they
    are 40-75 px; on 384 px tiles they keep 60-110 px."""
    from salsa_workers.models.ssdlite import SSDLiteDetector

    ann, frames = vtest_frames
    tall = {**ann, "frames": {k: {**v, "people": [p for p in v["people"] if p[3] - p[1] >= 80]}
                                                for k, v in ann["frames"].items()}}
    whole, tiled = SSDLiteDetector(tile_px=0), SSDLiteDetector()
    recall = {}
    for name, det in (("whole", whole), ("tiled", tiled)):
        found = {k: [d.box for d in det.detect(f)] for k, f in frames.items()}
        tp, _, fn = score(found, tall, 0.5)
        recall[name] = tp / (tp + fn)
    assert recall["tiled"] >= 0.85 and recall["tiled"] >= recall["whole"] + 0.2, recall
    # Deterministic, and verification looks where detection found the person.
    f = frames[sorted(frames)[0]]
    first, again = tiled.detect(f), tiled.detect(f)
    assert first == again
    for d in first[:5]:
        near = tiled.detect_around(f, d.box)
        assert any(iou(d.box, n.box) >= 0.5 for n in near), (d, near)
