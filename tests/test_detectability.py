"""The "can anything tell?" check (issue 23, item 5) on real video (vtest.avi), with edits
whose answer is known: a flat fill of the ring's mean colour is told from the recording
(AUC near 1), an edit that changes nothing is not (AUC 0.5); and the ROC AUC itself
against a direct count over every positive-negative pair."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from salsa_workers.detectability import Sample, detectability, roc_auc

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def frames():
    cap = cv2.VideoCapture(str(ROOT.parent / "shared" / "data" / "vtest.avi"))
    out = []
    i = 0
    while len(out) < 60:
        ok, f = cap.read()
        assert ok
        if i % 13 == 0:
            out.append(f)
        i += 1
    return out


def _samples(frames, edit):
    rng = np.random.default_rng(3)
    out = []
    for k in range(len(frames) - 3):
        mask = np.zeros(frames[k].shape[:2], np.uint8)
        cx, cy = int(rng.integers(80, 560)), int(rng.integers(120, 400))
        cv2.ellipse(mask, (cx, cy), (int(rng.integers(12, 30)), int(rng.integers(30, 60))), 0, 0, 360, 255, -1)
        out.append(Sample(f"p{k}", "object", f"object/{k % 7}", "trash_can", ("vtest", k), edit(frames[k], mask), frames[k], mask))
    return out


def _flat(img, mask):
    out = img.copy()
    out[mask > 0] = img[mask > 0].reshape(-1, 3).mean(axis=0).astype(np.uint8)
    return out


def test_a_flat_fill_is_told_and_no_edit_is_not(frames):
    """Every pair is scored by a classifier that did not see its frame (cross-validation by
    frame), and the interval over resampled frames says how sure the AUC is: a flat fill is
    told apart beyond doubt, no edit is not."""
    flat = detectability(_samples(frames, _flat))
    assert flat["auc"]["object"] >= 0.9, flat["auc"]
    assert flat["auc_interval"]["object"][0] > 0.8, flat["auc_interval"]
    none = detectability(_samples(frames, lambda img, mask: img.copy()))
    assert none["auc"]["object"] == 0.5, none["auc"]
    lo, hi = none["auc_interval"]["object"]
    assert lo <= 0.5 <= hi, none["auc_interval"]
    assert flat["held_out_pairs"] == flat["pairs"] == len(frames) - 3 and flat["easiest"][0]["score"] > 0


def test_no_pair_is_scored_by_a_classifier_that_saw_its_frame(frames):
    """A flat fill on the frames of one fold only, no edit on the others. Scored by a
    classifier fitted on their own frames, that fold's edits would rank above their unedited
    crops (AUC above 0.5). Held out, they are scored by one fitted on the other folds, where
    edited and unedited are the same pixels, so it has learnt nothing (weights 0, every score
    tied); the other folds' pairs change nothing: the AUC is exactly 0.5."""
    from salsa_workers.detectability import fold_of

    edited, plain = _samples(frames, _flat), _samples(frames, lambda img, mask: img.copy())
    target = fold_of(edited[0].frame)
    mixed = [e if fold_of(e.frame) == target else p for e, p in zip(edited, plain)]
    assert 0 < sum(fold_of(s.frame) == target for s in mixed) < len(mixed)
    result = detectability(mixed)
    assert result["held_out_pairs"] == len(mixed) and result["auc"]["object"] == 0.5, result["auc"]


def test_roc_auc_is_the_share_of_ordered_pairs():
    rng = np.random.default_rng(0)
    pos, neg = rng.normal(1, 1, 40).round(1), rng.normal(0, 1, 50).round(1)
    direct = np.mean([1.0 if p > n else 0.5 if p == n else 0.0 for p in pos for n in neg])
    assert roc_auc(pos, neg) == pytest.approx(direct)
    assert roc_auc(np.array([]), neg) is None


def _objects_on_a_true_fill(frames, per_frame: int = 4):
    """Object pairs whose shared removal is exact (the hole holds the recording's own pixels,
    as a fill that is the background would) and whose objects, one flat colour each, stand
    wider than the hole: whatever tells them from the recording is the object."""
    rng = np.random.default_rng(5)
    out = []
    for k in range(len(frames) - 3):
        f = frames[k]
        cx, cy = int(rng.integers(100, 540)), int(rng.integers(140, 380))
        hole = np.zeros(f.shape[:2], np.uint8)
        cv2.ellipse(hole, (cx, cy), (18, 45), 0, 0, 360, 255, -1)
        box = (cx - 14, cy - 40, cx + 14, cy + 40)
        for j in range(per_frame):
            edited = f.copy()
            obj = np.zeros_like(hole)
            cv2.rectangle(obj, (cx - 26 - 3 * j, cy + 5), (cx + 26 + 3 * j, cy + 50), 255, -1)
            edited[obj > 0] = (40 + 50 * j, 200 - 40 * j, 90)
            out.append(Sample(f"p{k}-{j}", "object", f"object/{j}", "trash_can", ("vtest", k), edited, f, hole | obj, (box,)))
    return out


def test_an_object_pair_is_judged_on_its_fill_not_its_object(frames):
    """The ring is the fill and the seam, not the object (issue 23, item 5): object pairs that
    share a removal leave out of their ring where they differ from each other, so an exact fill
    under objects that reach past the hole scores 0.5 however unlike the recording the objects
    are; without the removal shared (no people named), the objects' outlines are in the ring and
    the classifier tells them."""
    shared = detectability(_objects_on_a_true_fill(frames))
    assert shared["objects_left_out"] == shared["pairs"] == 4 * (len(frames) - 3)
    assert shared["auc"]["object"] == 0.5, shared["auc"]
    alone = detectability([Sample(*(getattr(s, f) for f in ("pair_id", "kind", "variant", "category", "frame", "edited", "unedited", "mask")))
                           for s in _objects_on_a_true_fill(frames)])
    assert alone["objects_left_out"] == 0 and alone["auc"]["object"] >= 0.9, alone["auc"]


def test_pixels_outside_the_edit_mask_are_the_recordings(frames):
    """A pair's patch holds the worker's decoding of the frame, which another JPEG decoder may
    give a level or two apart: the classifier takes the pixels outside the mask from the
    recording, so an edit that changes nothing inside its mask scores 0.5 whatever its scene
    holds outside it."""
    rng = np.random.default_rng(9)

    def decoded_apart(img, mask):
        out = img.astype(np.int16) + rng.integers(-2, 3, img.shape)
        out[mask > 0] = img[mask > 0]
        return np.clip(out, 0, 255).astype(np.uint8)

    result = detectability(_samples(frames, decoded_apart))
    assert result["auc"]["object"] == 0.5, result["auc"]
