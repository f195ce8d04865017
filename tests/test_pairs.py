"""Pairs from the CPU defaults on real vtest frames: counts by the 1-2 / 3+ people rule,
pixels outside the edit mask untouched, people gone from object pairs and still there in
appearance variants (to the detector and to the independent judge), contrast variants ordered
by saliency, and the same pixels from the same seed."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from salsa_workers.masks import grow as grow_mask

ROOT = Path(__file__).resolve().parents[1]
WAYPOINTS = [[2.0 * i, 0.0, 0.0] for i in range(1, 9)]


@pytest.fixture(scope="module")
def generator():
    from salsa_testkit.people import person_bank
    from salsa_workers.models.editor import PatchMatchEditor, Prompts
    from salsa_workers.models.judge import BlazePoseJudge
    from salsa_workers.models.segment import PoseSegmenter
    from salsa_workers.models.ssdlite import SSDLiteDetector
    from salsa_workers.pairs import PairGenerator
    from salsa_workers.relevance import RelevanceConfig

    # Every detection counts as relevant here (vtest has no robot path); relevance itself is
    # tested in test_relevance.py.
    return PairGenerator(SSDLiteDetector(0.3), PoseSegmenter(), PatchMatchEditor(), Prompts.load(),
                         relevance=RelevanceConfig(max_path_distance_m=1e3, max_range_m=1e3), bank=list(person_bank()),
                         judge=BlazePoseJudge())


@pytest.fixture(scope="module")
def camera():
    from salsa_workers.relevance import CameraModel

    # vtest's camera, as an assumption good enough to back-project: ~7 m up, 0.5 rad down.
    return CameraModel(640, 480, 600.0, 600.0, 320.0, 240.0, (0.0, 0.0, 7.0), (0.0, 0.5, 0.0), 0.0)


@pytest.fixture(scope="module")
def frames():
    cap = cv2.VideoCapture(str(ROOT.parent / "shared" / "data" / "vtest.avi"))
    out, i = {}, 0
    while True:
        ok, f = cap.read()
        if not ok:
            break
        if i in (0, 80, 640):
            out[i] = cv2.resize(f, (640, 480))
        i += 1
    return out


@pytest.fixture(scope="module")
def results(generator, camera, frames):
    return {k: generator.run(img, WAYPOINTS, camera, "vtest.avi", k, 1_000 + k, 7) for k, img in frames.items()}


def test_pair_counts_follow_the_people_rule(results):
    for k, r in results.items():
        relevant = [d for d in r.people if d.relevant]
        made = r.pairs + r.dropped
        kinds = [p.kind for p in made]
        assert kinds.count("object") == 7 and kinds.count("appearance") == 4 and kinds.count("contrast") == 3, (k, kinds)
        objects = [p for p in made if p.kind == "object"]
        if len(relevant) >= 3:
            assert sorted(p.category for p in objects) == sorted(
                ["trash_can", "traffic_cone", "fire_hydrant", "potted_plant", "stone_bollard", "yellow_parking_bollard", "recycling_bin"])
            assert all(len(p.people) == len(relevant) for p in objects)
        else:
            assert all(len(p.people) == 1 for p in objects)
            assert {p.people[0] for p in objects} == set(range(len(r.people))) & {i for i, d in enumerate(r.people) if d.relevant}
        assert len({p.pair_id for p in made}) == 14
    assert len([d for d in results[0].people if d.relevant]) == 2
    assert len([d for d in results[80].people if d.relevant]) >= 3


def test_outside_the_mask_nothing_changes(results, frames, generator):
    for k, r in results.items():
        for p in r.pairs:
            grown = grow_mask(p.mask, 3) if p.mask.any() else p.mask
            assert np.array_equal(frames[k][grown == 0], p.edited[grown == 0]), (k, p.variant)
            assert p.psnr_outside_mask >= 60
            if p.kind != "contrast" or p.contrast != "original":
                assert p.mask.any() and not np.array_equal(frames[k], p.edited), (k, p.variant)


def test_people_are_gone_from_object_pairs_and_there_in_appearance_variants(results, generator):
    from salsa_workers.boxes import iou
    from salsa_workers.pairs import VERIFY_SCORE

    objects = [p for r in results.values() for p in r.pairs + r.dropped if p.kind == "object"]
    gone = [p for p in objects if p.verified]
    # Verification at tile scale and by BlazePose catches remains of people that the whole-frame
    # detector alone let through (16 of 21 verify here): the removal leaves some.
    assert len(gone) >= 0.7 * len(objects), [(p.variant, p.drop_reason) for p in objects if not p.verified]
    for p in gone[:6]:
        found = generator.detector.detect(p.edited, min_score=VERIFY_SCORE)
        assert not any(iou(b, f.box) >= 0.3 for b in p.boxes for f in found)
    appearance = [p for r in results.values() for p in r.pairs if p.kind == "appearance"]
    assert len(appearance) >= 8
    for p in appearance[:4]:
        found = generator.detector.detect(p.edited, min_score=VERIFY_SCORE)
        assert any(iou(p.boxes[0], f.box) >= 0.3 for f in found)
        assert p.attributes and set(p.attributes) <= {"clothing", "pose", "identity"}


def test_verification_asks_the_detector_and_an_independent_judge(results, generator):
    """Every object and appearance pair carries both verdicts; it verifies only where both
    agree (person gone from object pairs, still there in appearance variants), and the drop
    reason names which one objected. The verdicts are on the people's records too."""
    judged = 0
    for r in results.values():
        for p in r.pairs + r.dropped:
            if p.kind == "contrast" or p.drop_reason in ("no_bank_person", "no_bank_person_at_scale", "outside_mask_changed"):
                continue
            assert set(p.judged) == {"ssdlite-mobilenetv2", "blazepose"}, p.judged
            detector, judge = ([found for found, _ in p.judged[n]] for n in ("ssdlite-mobilenetv2", "blazepose"))
            want = p.kind == "appearance"
            expected = (None if all(f == want for f in detector + judge) else
                        ("person_still_detected" if p.kind == "object" else "person_not_detected") if not all(f == want for f in detector) else
                        ("person_found_by_judge" if p.kind == "object" else "person_not_found_by_judge"))
            assert p.drop_reason == expected and p.verified == (expected is None), (p.variant, p.judged, p.drop_reason)
            for k, i in enumerate(p.people):
                rec = {v["judge"]: v for v in r.people[i].to_json()["judged"] if v["variant"] == p.variant}
                assert rec["blazepose"] == {"variant": p.variant, "judge": "blazepose", "role": "judge", "person": judge[k],
                                            "score": p.judged["blazepose"][k][1]}
                assert rec["ssdlite-mobilenetv2"]["role"] == "detector"
            judged += 1
    assert judged >= 20
    # The judge, asked again, says the same of a verified object pair: no person.
    p = next(p for r in results.values() for p in r.pairs if p.kind == "object")
    assert all(not generator.judge.judge(p.edited, b).person for b in p.boxes)


def test_removal_covers_the_whole_person_and_their_shadow(generator):
    """The hole removal fills: the mask with its narrow gaps closed (an arm held close), grown
    by 5% of the person's height, and an ellipse under the contact pixel; not the ground
    between striding legs, nor the box around a mask that is the person's; the box prior where
    the mask outlines someone else; and the shadow cast beside the feet, not a yellow post."""
    from salsa_workers.relevance import Decision

    mask = np.zeros((480, 640), np.uint8)
    cv2.rectangle(mask, (300, 100), (340, 300), 255, -1)  # body, 200 px tall
    cv2.line(mask, (310, 300), (280, 400), 255, 12)  # legs apart
    cv2.line(mask, (330, 300), (360, 400), 255, 12)
    cv2.rectangle(mask, (375, 140), (381, 240), 255, -1)  # an arm held out, 34 px from the body
    d = Decision((264.0, 100.0, 392.0, 406.0), 0.9, True, None, contact_px=(320.0, 406.0))
    hole = generator.removal_hole(mask, d)
    grow = round(0.05 * 306)
    assert (hole[mask > 0] == 255).all()
    assert hole[190, 357] == 255  # between body and arm, beyond the growth of either: closed
    assert hole[385, 320] == 0  # the ground between the legs stays
    # No box prior for a mask that is the person: beside the head, the body grown and no more.
    assert hole[105, 340 + grow] == 255 and hole[105, 340 + grow + 2] == 0
    assert hole[406 + 10, 320 - 50] == 255  # the contact ellipse, below and beside the feet
    # A mask mostly outside the box (the segmenter outlined a neighbour): the box prior, the
    # middle 70% of the box (x 283-372) top to bottom, grown.
    other = np.zeros_like(mask)
    cv2.rectangle(other, (430, 100), (470, 400), 255, -1)
    prior = generator.removal_hole(other, d)
    assert prior[105, 372 + grow] == 255 and prior[105, 283 - grow] == 255 and prior[105, 372 + grow + 2] == 0
    plain = PairGenerator_with(generator, removal_grow=0.0).removal_hole(mask, d)
    assert (plain == grow_mask(mask, generator.dilate_px)).all()
    # Lit grey ground with a shadow beside the feet and a yellow post in the same band.
    image = np.full((480, 640, 3), (150, 155, 160), np.uint8)
    image[mask > 0] = (40, 30, 30)
    cv2.ellipse(image, (250, 398), (40, 8), 0, 0, 360, (70, 74, 78), -1)  # shadow touching the left foot
    cv2.rectangle(image, (400, 340), (408, 400), (0, 220, 230), -1)  # a yellow post, right of the feet
    shaded = generator.removal_hole(mask, d, image)
    assert shaded[398, 215] == 255 and hole[398, 215] == 0  # the shadow's far end
    assert shaded[370, 404] == 0  # the post stays


def PairGenerator_with(g, **kw):
    from salsa_workers.pairs import PairGenerator

    return PairGenerator(g.detector, g.segmenter, g.editor, g.prompts, relevance=g.relevance, bank=g.bank, judge=g.judge, **kw)


def test_contrast_variants_are_ordered_by_saliency(results):
    for r in results.values():
        c = {p.contrast: p for p in r.pairs + r.dropped if p.kind == "contrast"}
        assert set(c) == {"low", "original", "high"}
        assert c["low"].saliency["edited"] < c["original"].saliency["edited"] < c["high"].saliency["edited"]
        assert c["original"].saliency["edited"] == pytest.approx(c["original"].saliency["person"])


def test_same_seed_same_pixels_other_seed_other_pixels(generator, camera, frames, results):
    again = generator.run(frames[0], WAYPOINTS, camera, "vtest.avi", 0, 1_000, 7)
    first = {p.pair_id: p for p in results[0].pairs}
    assert set(first) == {p.pair_id for p in again.pairs}
    for p in again.pairs:
        assert np.array_equal(p.edited, first[p.pair_id].edited), p.variant
        assert p.seed == first[p.pair_id].seed
    other = generator.run(frames[0], WAYPOINTS, camera, "vtest.avi", 0, 1_000, 8)
    assert {p.pair_id for p in other.pairs}.isdisjoint(first)
    cats = lambda r: [p.category for p in r.pairs + r.dropped if p.kind == "object"]  # noqa: E731
    assert cats(other) != cats(results[0]) or any(
        not np.array_equal(a.edited, b.edited) for a, b in zip(other.pairs, results[0].pairs))


def test_frames_without_relevant_people_say_why(generator, camera, frames):
    from salsa_workers.pairs import PairGenerator
    from salsa_workers.relevance import RelevanceConfig

    strict = PairGenerator(generator.detector, generator.segmenter, generator.editor, generator.prompts,
                           relevance=RelevanceConfig(max_path_distance_m=0.01))
    r = strict.run(frames[0], WAYPOINTS, camera, "vtest.avi", 0, 1_000, 7)
    assert r.reason == "no_relevant_people" and r.pairs == [] and {d.reason for d in r.people} <= {"off_path", "out_of_range"}
    empty = np.full((480, 640, 3), 128, np.uint8)
    assert generator.run(empty, WAYPOINTS, camera, "x", 0, 0, 7).reason == "no_people"


def test_the_seam_measure_sees_a_flat_fill_in_texture_and_not_a_seamless_one():
    """SPEC.md, "Pairs": border gradient over the surroundings'. Where the region holds the
    image's own texture there is no seam (about 1); a flat fill in texture has a border far
    sharper than its surroundings; an empty mask (no edit) gives 0."""
    from salsa_workers.measures import seam_ratio

    rng = np.random.default_rng(3)
    texture = cv2.GaussianBlur(rng.integers(0, 255, (200, 200, 3), dtype=np.uint8), (0, 0), 1.5)
    mask = np.zeros((200, 200), np.uint8)
    cv2.circle(mask, (100, 100), 40, 255, -1)
    assert 0.8 < seam_ratio(texture, mask) < 1.25
    flat = texture.copy()
    flat[mask > 0] = 255
    assert seam_ratio(flat, mask) > 2.0
    assert seam_ratio(texture, np.zeros_like(mask)) == 0.0


def test_psnr_outside_and_changed_pixels_agree_with_plain_numpy():
    from salsa_workers.measures import PSNR_IDENTICAL, changed_pixels, psnr_outside

    rng = np.random.default_rng(3)
    original = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    edited = original.copy()
    mask = np.zeros((60, 80), np.uint8)
    mask[10:30, 20:50] = 255
    edited[12:28, 22:48] = rng.integers(0, 256, (16, 26, 3), dtype=np.uint8)  # inside: not counted
    assert psnr_outside(original, edited, mask) == PSNR_IDENTICAL
    edited[50, 5, 1] ^= 7  # one channel of one pixel outside the mask
    edited[40:42, 60:63] = 0
    outside = mask == 0
    err = (original.astype(np.int64) - edited.astype(np.int64))[outside]
    expected = 10 * np.log10(255.0 ** 2 / ((err * err).sum() / (outside.sum() * 3)))
    assert abs(psnr_outside(original, edited, mask) - expected) < 1e-9
    _, changed = changed_pixels(original, edited)
    assert np.array_equal(changed > 0, (original != edited).any(axis=2))
    grey = original[..., 0].copy()
    grey[0, 0] ^= 1
    assert np.array_equal(changed_pixels(original[..., 0].copy(), grey)[1] > 0, original[..., 0] != grey)
