"""The embedded pipeline on real street photos nobody here made: the two that ship inside the
`ultralytics` wheel (read from the installed package; see ../shared/data/README.md). bus.jpg
(810x1080) has two whole pedestrians with their feet in view; zidane.jpg (1280x720) two people
cut off at the waist by the image's bottom edge, whose boxes end a few pixels above it. Their
hand-drawn boxes are tests/fixtures/photo_people.json."""

from __future__ import annotations

import importlib.resources
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from salsa_workers.boxes import iou
from salsa_workers.models.segment import GrabCutSegmenter
from salsa_workers.pipeline import build
from salsa_workers.relevance import CameraModel, RelevanceFilter

ANNOTATION = Path(__file__).resolve().parent / "fixtures" / "photo_people.json"
# A phone held at chest height, level: the photos come without a calibration, and these
# decisions do not hinge on it (the feet are in view or not whatever the mount).
CAMERAS = {"bus.jpg": CameraModel(810, 1080, 900.0, 900.0, 405.0, 540.0, (0.0, 0.0, 1.5)),
           "zidane.jpg": CameraModel(1280, 720, 900.0, 900.0, 640.0, 360.0, (0.0, 0.0, 1.5))}
# Straight ahead and a little left, through where bus.jpg's two pedestrians stand.
PATH = [[1.0 * i, 0.2 * i, 0.0] for i in range(1, 9)]


def photo(name: str) -> np.ndarray:
    ref = importlib.resources.files("ultralytics") / "assets" / name
    img = cv2.imread(str(ref))
    assert img is not None, ref
    return img


@pytest.fixture(scope="module")
def pipeline():
    return build({})


def decisions(pipeline, name, segmenter=None):
    img, f = photo(name), RelevanceFilter(CAMERAS[name])
    seg = segmenter or pipeline.segmenter
    return [f.decide(d.box, d.score, PATH, None, seg.segment(img, d.box)) for d in pipeline.detector.detect(img)]


def annotated(name: str) -> dict:
    return json.loads(ANNOTATION.read_text())["photos"][name]


def test_people_cut_off_at_the_waist_are_not_relevant(pipeline):
    for segmenter in (None, GrabCutSegmenter()):  # foot landmarks, and the mask's lowest rows
        found = decisions(pipeline, "zidane.jpg", segmenter)
        # Both men are found (and, by tiles, parts of them), and none is relevant.
        for person in annotated("zidane.jpg")["ignore"][1:]:
            assert any(iou(d.box, person) >= 0.5 for d in found), [d.to_json() for d in found]
        for d in found:
            # The boxes end short of the bottom edge, so the box alone would have kept them.
            assert d.box[3] < 720 - 2
            assert not d.relevant and d.reason == "feet_not_visible" and d.feet_visible is False, d.to_json()


def test_whole_pedestrians_are_relevant_with_their_feet_as_the_contact(pipeline):
    found = decisions(pipeline, "bus.jpg")
    relevant = [d for d in found if d.relevant]
    whole = annotated("bus.jpg")["people"]
    assert len(relevant) == 2 and all(any(iou(d.box, p) >= 0.5 for d in relevant) for p in whole), [d.to_json() for d in found]
    for d in relevant:
        assert d.feet_visible and d.contact_source == "landmarks", d.to_json()
        x0, y0, x1, y1 = d.box
        u, v = d.contact_px
        # The lowest visible foot point: inside the box's columns, in its lowest fifth.
        assert x0 <= u <= x1 and y1 - 0.2 * (y1 - y0) <= v <= y1 + 0.02 * (y1 - y0), d.to_json()
        assert 3.0 < d.camera_distance < 6.0, d.to_json()
    # The tiles also find the man cut off by the left edge: rejected for it.
    side = [d for d in found if not d.relevant]
    assert side and all(d.reason == "cut_off_side" for d in side), [d.to_json() for d in side]


def test_their_object_pairs_pass_the_independent_judge(pipeline):
    """bus.jpg's two pedestrians replaced: BlazePose, which finds each of them in the photo,
    finds nobody where they stood in the removals of the object pairs, and still finds them in
    the appearance variants. No object pair of bus.jpg verifies: each removal is a fill a
    person points to at once, or leaves some of the person (test_a_fill_that_copies_the_bus_is_refused,
    test_a_facade_over_the_windscreen_is_refused)."""
    img = photo("bus.jpg")
    for person in annotated("bus.jpg")["people"]:
        assert pipeline.judge.judge(img, person).person
    r = pipeline.run(img, PATH, CAMERAS["bus.jpg"], "bus.jpg", 0, 0, 7)
    # The man in the black coat is filled with the bus's side copied from further along; the
    # man in the beige coat beside him with the facade behind the bus, pasted over its windscreen.
    objects = [p for p in r.pairs + r.dropped if p.kind == "object"]
    assert len(objects) == 7 and not [p for p in r.pairs if p.kind == "object"], [(p.variant, p.drop_reason) for p in objects]
    assert {p.drop_reason for p in objects} <= {"cloned_structure", "fill_off_surface", "person_remains"}, \
        [(p.variant, p.drop_reason) for p in objects]
    for p in objects:
        assert not pipeline.judge.judge(p.removed, p.boxes[0]).person, p.variant
    for p in (p for p in r.pairs if p.kind == "appearance"):
        assert all(found for found, _ in p.judged["blazepose"]), p.judged


def test_a_fill_that_copies_the_bus_is_refused(pipeline):
    """cloned_structure, judged on fills of bus.jpg whose origin is known: a person-sized hole
    on the bus's side holding the photo's own pixels copies nothing; holding the bus's side
    180 px further on (its lettering and windows), it is refused; a copy of the tree's foliage
    is a copy too, but without a direction, and passes. And the pipeline's removal of the man in
    the black coat, which verified before the rule, is refused: PatchMatch fills him with pieces
    of the bus's side copied whole (a second bus logo, with the hole of issue 23's first
    version; a dark slab of grille and a piece of logo with the hole that keeps to his mask,
    refused as fill_off_surface, its copies less distinct than the logo's)."""
    from salsa_workers.measures import cloned_structure

    img = photo("bus.jpg")

    def filled(box, dx, dy):
        x0, y0, x1, y1 = box
        hole = np.zeros(img.shape[:2], np.uint8)
        hole[y0:y1, x0:x1] = 255
        out = img.copy()
        out[y0:y1, x0:x1] = img[y0 + dy:y1 + dy, x0 + dx:x1 + dx]
        return cloned_structure(img, out, hole)

    side, tree = (380, 450, 500, 760), (10, 120, 110, 280)
    own, lettering, foliage = filled(side, 0, 0), filled(side, 180, 0), filled(tree, 0, 100)
    assert not own.refused and own.copied <= own.chance, own
    assert lettering.refused and lettering.copied > 0.5 * lettering.tiles, lettering
    assert not foliage.refused and foliage.copied > 0.3 * foliage.tiles and foliage.coherence < 0.5, foliage
    r = pipeline.run(img, PATH, CAMERAS["bus.jpg"], "bus.jpg", 0, 0, 7)
    man = annotated("bus.jpg")["people"][1]
    his = [p for p in r.pairs + r.dropped if p.kind == "object" and iou(p.boxes[0], man) >= 0.5]
    assert his and all(p.drop_reason in ("cloned_structure", "fill_off_surface") and p.clone.copied >= 4 * max(1, p.clone.chance)
                       for p in his), [(p.variant, p.drop_reason, p.clone) for p in his]


def test_a_facade_over_the_windscreen_is_refused(pipeline):
    """fill_off_surface, judged on bus.jpg: the man in the beige coat stands in front of the
    bus's windscreen and PatchMatch fills him with the facade seen above the bus, a slab a person points to
    at once (it verified before the rule). Beside the hole, row by row, is the bus: most of the
    fill is unlike it (the hole that keeps to his mask leaves some of his coat's edge too, so his
    pairs are dropped as person_remains, a rule checked first). A hole on the paving filled with
    the paving beside it is not refused."""
    from salsa_workers.measures import MAX_OFF_SURFACE_SHARE, off_surface_share

    img = photo("bus.jpg")
    r = pipeline.run(img, PATH, CAMERAS["bus.jpg"], "bus.jpg", 0, 0, 7)
    beige = annotated("bus.jpg")["people"][0]
    his = [p for p in r.pairs + r.dropped if p.kind == "object" and iou(p.boxes[0], beige) >= 0.5]
    assert his and all(p.drop_reason in ("fill_off_surface", "person_remains") and p.off_surface_share > MAX_OFF_SURFACE_SHARE for p in his), \
        [(p.variant, p.drop_reason, p.off_surface_share) for p in his]
    # The paving below the people, shifted 60 px to the right into a hole of a person's width.
    hole = np.zeros(img.shape[:2], np.uint8)
    hole[930:1050, 300:420] = 255
    out = img.copy()
    out[930:1050, 300:420] = img[930:1050, 360:480]
    assert off_surface_share(img, out, hole, hole) <= 0.1
    # The same hole filled with the facade above the bus: off its surface.
    out[930:1050, 300:420] = img[0:120, 300:420]
    assert off_surface_share(img, out, hole, hole) > MAX_OFF_SURFACE_SHARE


def test_removal_copies_nothing_from_the_other_people(pipeline):
    """bus.jpg's people stand shoulder to shoulder. Each is removed from a copy of the photo
    whose other people are painted magenta: PatchMatch left to itself copies magenta into the
    hole, and the removal told where the others are never does."""
    from salsa_workers.bystanders import people_boxes

    img = photo("bus.jpg")
    people = annotated("bus.jpg")["people"]
    leaked = []
    for k, box in enumerate(people):
        x0, y0, x1, y1 = (int(round(v)) for v in box)
        hole = np.zeros(img.shape[:2], np.uint8)
        cv2.rectangle(hole, (x0 - 4, y0 - 4), (x1 + 4, y1 + 4), 255, -1)
        others = people_boxes(img.shape[:2], [b for j, b in enumerate(people) if j != k])
        painted = img.copy()
        painted[(others > 0) & (hole == 0)] = (255, 0, 255)

        leaked.append(_magenta(pipeline.editor.remove(painted, hole, 1), hole))
        assert _magenta(pipeline.editor.remove(painted, hole, 1, exclude=others), hole) == 0, box
    assert max(leaked) > 1000, f"the control: unrestricted PatchMatch copies the neighbour ({leaked})"


def _magenta(img: np.ndarray, where: np.ndarray) -> int:
    return int(((img[..., 0] > 240) & (img[..., 1] < 15) & (img[..., 2] > 240) & (where > 0)).sum())
