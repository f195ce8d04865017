"""Edits that touch only the person, and bystanders kept (issue 23, items 2 and 3), on real
photos nobody here made: bus.jpg from the ultralytics wheel (two pedestrians shoulder to
shoulder, a third cut off by the left edge), vtest.avi frames (a plaza crowd) and the KITTI
sample (a walker). The second segmenter that looks for leftover limbs is mediapipe's selfie
model, another network than the pose model whose masks make the holes."""

from __future__ import annotations

import importlib.resources
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from salsa_workers import _codec
from salsa_workers.contrast import contrast_pairs
from salsa_workers.masks import grow as grow_mask
from salsa_workers.relevance import CameraModel

ROOT = Path(__file__).resolve().parents[1]
PATH = [[1.0 * i, 0.2 * i, 0.0] for i in range(1, 9)]
EVERYONE = {"relevance": {"max_path_distance_m": 1e3, "max_range_m": 1e3}}


def _bus():
    img = cv2.imread(str(importlib.resources.files("ultralytics") / "assets" / "bus.jpg"))
    return img, CameraModel(810, 1080, 900.0, 900.0, 405.0, 540.0, (0.0, 0.0, 1.5))


def _kitti():
    img = cv2.imread(str(ROOT / "tests" / "fixtures" / "kitti" / "000000.png"))
    return img, CameraModel(img.shape[1], img.shape[0], 721.5, 721.5, 609.6, 172.9, (0.0, 0.0, 1.65))


def _vtest(n: int):
    cap = cv2.VideoCapture(str(ROOT.parent / "shared" / "data" / "vtest.avi"))
    for _ in range(n + 1):
        ok, img = cap.read()
        assert ok
    return img, CameraModel(640, 480, 600.0, 600.0, 320.0, 240.0, (0.0, 0.0, 7.0), (0.0, 0.5, 0.0), 0.0)


PHOTOS = {"bus.jpg": _bus, "kitti": _kitti, "vtest640": lambda: _vtest(640)}


@pytest.fixture(scope="module")
def pipeline():
    from salsa_workers.pipeline import build

    return build(EVERYONE)


@pytest.fixture(scope="module")
def runs(pipeline):
    out = {}
    for name, load in PHOTOS.items():
        img, cam = load()
        out[name] = (img, pipeline.run(img, PATH, cam, name, 0, 0, 7))
    return out


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (cv2.absdiff(a, b).max(axis=2)) > 0


def test_clothing_and_contrast_change_only_the_person(runs, pipeline):
    """Every pixel a clothing or contrast variant changes lies in the person's mask grown by
    PERSON_EDGE_PX, and the edit changes a good part of the person: not a rectangle."""
    from salsa_workers.pairs import PERSON_EDGE_PX

    seen = 0
    for name, (img, r) in runs.items():
        for p in r.pairs + r.dropped:
            if p.variant not in ("appearance/clothing", "contrast/low", "contrast/high") or p.drop_reason == "no_person_mask":
                continue
            grown = grow_mask(p.person_mask, PERSON_EDGE_PX) > 0
            changed = _changed(img, p.edited)
            assert not (changed & ~grown).any(), (name, p.variant, int((changed & ~grown).sum()))
            share = changed[p.person_mask > 0].mean()
            assert share > (0.15 if p.kind == "appearance" else 0.5), (name, p.variant, share)
            # Not the box: pixels of the person's box outside their mask are untouched.
            x0, y0, x1, y1 = (int(round(v)) for v in p.boxes[0])
            box = np.zeros_like(grown)
            box[y0:y1, x0:x1] = True
            assert (box & ~grown).sum() > 0.1 * box.sum() and not (changed & box & ~grown).any()
            seen += 1
    assert seen >= 9


def test_a_person_with_only_a_box_gets_no_person_only_edit(pipeline):
    """GrabCut's last resort is the person's box; recolouring or pasting that would tint a
    rectangle of background, so those variants are dropped as no_person_mask."""
    from salsa_workers.models.segment import PersonMask

    img, _ = _kitti()
    box = (719.0, 151.0, 802.0, 307.0)
    rect = np.zeros(img.shape[:2], np.uint8)
    rect[151:307, 719:802] = 255
    person = PersonMask(rect, "box")
    from salsa_workers.pairs import Pair

    def new_pair(variant, kind, people, edited, mask, **kw):
        return Pair("id", variant, kind, None, [], kw.get("contrast"), people, [box], [0.0], {}, None, None, 0, edited, mask)

    contrast = contrast_pairs(img, 0, person, new_pair)
    assert [p.drop_reason for p in contrast] == ["no_person_mask", None, "no_person_mask"]


def test_the_hole_keeps_off_the_neighbours(runs, pipeline):
    """bus.jpg: the man in the light coat stands shoulder to shoulder with a woman cut off by
    the left edge and a man in a dark coat. The hole his removal fills avoids both of their
    masks, where the hole as it was (before issue 23) took the woman's hand and part of the
    other man's arm; the neighbours' pixels stay as they were in the removal of every object
    pair of his (none of which verifies: the fill is a facade over the bus, `fill_off_surface`)."""
    img, r = runs["bus.jpg"]
    light = next(i for i, d in enumerate(r.people) if d.box[0] < 100 and d.relevant)
    pairs = [p for p in r.pairs + r.dropped if p.kind == "object" and p.people == [light] and p.removed is not None]
    assert pairs, [(p.variant, p.people, p.drop_reason) for p in r.dropped]
    others = [i for i, d in enumerate(r.people) if i != light]
    assert len(others) == 2
    masks = {i: pipeline.segmenter.segment(img, r.people[i].box).mask for i in others}
    own = pipeline.segmenter.segment(img, r.people[light].box).mask
    # The control: the hole as it was before issue 23 (his mask's convex hull and the middle
    # 70% of his box, grown by 5% of his height) reaches into both neighbours' masks.
    x0, y0, x1, y1 = r.people[light].box
    ys, xs = np.nonzero(own)
    old_hole = np.zeros_like(own)
    cv2.fillConvexPoly(old_hole, cv2.convexHull(np.stack([xs, ys], axis=1).astype(np.int32)), 255)
    cv2.rectangle(old_hole, (int(round(x0 + 0.15 * (x1 - x0))), int(round(y0))), (int(round(x1 - 0.15 * (x1 - x0))), int(round(y1))), 255, -1)
    old_hole = grow_mask(old_hole | own, round(0.05 * (y1 - y0)))
    for i in others:
        assert int(((old_hole > 0) & (masks[i] > 0) & (own == 0)).sum()) > 200, i
    for p in pairs:
        changed = _changed(img, p.removed)
        for i in others:
            theirs = (cv2.erode(masks[i], np.ones((3, 3), np.uint8)) > 0) & (own == 0)
            assert int((changed & theirs).sum()) == 0, (p.variant, i)


def test_a_walker_s_shadow_goes_with_him(pipeline):
    """KITTI: the walker's legs cast a shadow on the sunlit paving between his feet. Read off the
    photo by eye (6x, a 10 px grid): (745, 287), (755, 290) and (765, 294) are that shadow;
    (812, 280), (700, 290) and (760, 315) lit paving beside it. contact_shadow takes the first
    three, none of the others; in the scene his removal leaves, the three are lit paving (their
    mean CIELAB lightness at least 80% of the paving's median; measured 123, 196 and 185 against
    186), where the closed mask alone left them a shadow without a walker (40, 73 and 64)."""
    from salsa_workers.removal import contact_shadow

    img, cam = _kitti()
    r = pipeline.run(img, PATH, cam, "kitti", 0, 0, 7)
    i = max(range(len(r.people)), key=lambda k: r.people[k].box[3] - r.people[k].box[1])
    d = r.people[i]
    mask = pipeline.segmenter.segment(img, d.box).mask
    shadow = contact_shadow(img, mask, d.box)
    dark, lit = [(745, 287), (755, 290), (765, 294)], [(812, 280), (700, 290), (760, 315)]
    assert all(shadow[y, x] for x, y in dark) and not any(shadow[y, x] for x, y in lit)
    removal = next(p for p in r.pairs + r.dropped if p.kind == "object" and p.people == [i] and p.removed is not None)
    lightness = cv2.cvtColor(removal.removed, cv2.COLOR_BGR2LAB)[..., 0]
    paving = float(np.median(cv2.cvtColor(img, cv2.COLOR_BGR2LAB)[..., 0][[y for _, y in lit], [x for x, _ in lit]]))
    after = [int(lightness[y, x]) for x, y in dark]
    assert np.mean(after) >= 0.8 * paving, (after, paving)


def test_a_leftover_limb_is_found_by_the_second_segmenter(pipeline):
    """The KITTI walker and bus.jpg's man in the light coat removed with holes that leave
    their legs: the selfie segmenter finds person pixels touching the hole; the full hole
    leaves none it counts."""
    from salsa_workers.bystanders import Scene

    assert pipeline.remains is not None and pipeline.remains.name == "mediapipe-selfie"
    for img, cam in (_kitti(), _bus()):
        r = pipeline.run(img, PATH, cam, "photo", 0, 0, 7, people_only=True)
        i = max((k for k, d in enumerate(r.people) if d.relevant), key=lambda k: r.people[k].box[3] - r.people[k].box[1])
        d = r.people[i]
        scene = Scene(img, r.people, {}, pipeline.segmenter, pipeline.detector)
        mask = pipeline.segmenter.segment(img, d.box).mask
        scene.masks[i] = mask
        hole = pipeline.removal_hole(mask, d)
        others = scene.others((i,), hole)
        hole &= ~others
        whole = pipeline.remains.remains(pipeline.editor.remove(img, hole, 1), hole, others)
        legless = hole.copy()
        legless[int(d.box[1] + 0.7 * (d.box[3] - d.box[1])):] = 0
        half = pipeline.remains.remains(pipeline.editor.remove(img, legless, 1), legless, others)
        # Lower legs alone are not much of a person to a selfie model (KITTI: 9% of the hole,
        # bus.jpg 44%), but enough to pass min_share; the whole removal leaves less (0 and 3%).
        assert not whole.person and half.person and half.score > whole.score, (whole, half)


def test_every_drop_reason_is_declared_once():
    """The reasons the pair stages give are the declared ones (dataset_schema definitions), and
    SPEC.md names each."""
    source = "".join(p.read_text() for p in sorted((ROOT / "workers" / "salsa_workers").glob("*.py")))
    given = set(re.findall(r'drop_reason = "(\w+)"', source))
    given |= set(re.findall(r'"(no_\w+_person\w*|no_bank_person)"', source))
    assert given and given <= set(_codec.DROP_REASONS), given - set(_codec.DROP_REASONS)
    spec = (ROOT / "dataset_schema" / "SPEC.md").read_text()
    assert all(f"`{r}`" in spec for r in _codec.DROP_REASONS), [r for r in _codec.DROP_REASONS if f"`{r}`" not in spec]
    assert len(set(_codec.DROP_REASONS)) == len(_codec.DROP_REASONS)


def test_a_changed_neighbour_is_caught(runs, pipeline):
    """The rule that catches a damaged neighbour, on bus.jpg: the dark-coated man painted
    over (his box filled from the rest of the photo, as a hole that ignored him would take
    him) is no longer found where he stood, so such a pair is dropped as bystander_changed;
    the photo as it is keeps him."""
    from salsa_workers.bystanders import Scene, people_boxes
    from salsa_workers.measures import changed_pixels

    img, r = runs["bus.jpg"]
    light = next(i for i, d in enumerate(r.people) if d.box[0] < 100 and d.relevant)
    dark = next(i for i, d in enumerate(r.people) if d.box[0] > 150)
    scene = Scene(img, r.people, {}, pipeline.segmenter, pipeline.detector)
    x0, y0, x1, y1 = (int(round(v)) for v in r.people[dark].box)
    hole = np.zeros(img.shape[:2], np.uint8)
    hole[y0:y1, x0:x1] = 255
    # Filled from the photo, copying from nobody else (as removal fills).
    others = people_boxes(img.shape[:2], [d.box for k, d in enumerate(r.people) if k != dark])
    damaged = pipeline.editor.remove(img, hole, 1, exclude=others)
    assert not scene.bystanders_kept((light,), damaged, changed_pixels(img, damaged)[1] > 0)
    assert scene.bystanders_kept((light,), img.copy(), changed_pixels(img, img)[1] > 0)


def test_a_dyed_jacket_keeps_no_rim_of_its_old_colour(pipeline):
    """vtest frame 640's red jacket dyed white: its edge, where the red blurs into the
    background, follows the new colour instead of outlining it in red, and no pixel turns the
    complement of red (a cyan rim). Measured: 68 of the 306 strongly red pixels near her stay
    so (her scarf and hood among them) and none turns cyan; with the dye of the last stop, 97
    stayed red and 12 turned cyan."""
    from salsa_workers.person_edits import dye, garment, with_fringe

    img, cam = _vtest(640)
    decisions, masks, _ = pipeline.people(img, PATH, cam, None)
    lab = cv2.cvtColor(img, cv2.COLOR_BGR2LAB).astype(int)
    jackets = []
    for k, person in masks.items():
        x0, y0, x1, y1 = decisions[k].box
        h = y1 - y0
        upper = garment(img, person.mask, (y0 + 0.18 * h, y0 + 0.5 * h), (y0 + 0.12 * h, y0 + 0.72 * h))
        if upper.any() and lab[upper][:, 1].mean() > 150:
            jackets.append((person.mask, upper))
    assert len(jackets) == 1, "one red jacket in the frame"
    mask, upper = jackets[0]
    near = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0
    edited, changed = dye(img, with_fringe(img, upper, near), (225, 225, 225), near)
    person = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))) > 0
    new = cv2.cvtColor(edited, cv2.COLOR_BGR2LAB).astype(int)
    red_before, red_after = int(((lab[..., 1] > 150) & person).sum()), int(((new[..., 1] > 150) & person).sum())
    print(f"strongly red pixels near her: {red_before} -> {red_after}; cyan: {int(((new[..., 1] < 120) & changed).sum())}")
    assert red_after <= 0.25 * red_before
    assert not ((new[..., 1] < 120) & changed).any()
    assert not changed[~near].any()


def test_a_dark_coat_ends_at_its_hem_not_across_the_jeans_in_its_shadow(pipeline):
    """bus.jpg: the man in the open black coat over blue jeans. The coat's hem, read off the
    photo by eye, runs along row 703; below it, rows 710-731 are jeans in the coat's shadow,
    nearly the coat's colour. Colour alone took them into the coat, whose dye then ended in a
    straight line across them at the upper garment's reach (0.72 of the box): measured, 0.895
    of those rows' person pixels in the coat and none in the trousers. The hem is now where the
    image's edge is: 0.127 in the coat, 0.791 in the trousers, and the coat keeps its rows
    (0.701 of rows 600-695, was 0.715)."""
    from salsa_workers.person_edits import garments

    img, cam = _bus()
    decisions, masks, _ = pipeline.people(img, PATH, cam, None)
    coated = [k for k, d in enumerate(decisions) if k in masks and 200 < d.box[0] < 225 and 380 < d.box[1] < 420]
    assert len(coated) == 1, [d.box for d in decisions]
    k = coated[0]
    box, person = decisions[k].box, masks[k].mask > 0
    upper, lower = garments(img, masks[k].mask, box)
    columns = np.zeros_like(person)
    columns[:, int(box[0]):int(box[2])] = True
    jeans, coat = person & columns, person & columns
    jeans[np.r_[:710, 732:len(jeans)]] = False
    coat[np.r_[:600, 696:len(coat)]] = False
    print(f"jeans rows: {upper[jeans].mean():.3f} in the coat, {lower[jeans].mean():.3f} in the trousers; coat rows: {upper[coat].mean():.3f}")
    assert upper[jeans].mean() <= 0.2 and lower[jeans].mean() >= 0.7
    assert upper[coat].mean() >= 0.65
    assert not (upper & lower).any()


def shading_and_rest(lightness: np.ndarray, region: np.ndarray) -> tuple[float, float]:
    """Over `region`, the sd of the lightness blurred over 2 px, and of the rest."""
    smooth = cv2.GaussianBlur(lightness, (0, 0), 2.0)
    return float(np.std(smooth[region])), float(np.std((lightness - smooth)[region]))


def test_a_dark_jacket_dyed_light_keeps_its_folds_without_its_noise_scaled(pipeline):
    """vtest frame 80's black jackets dyed green: the shading of the cloth (its lightness
    blurred over 2 px) is lifted with the colour, as a lighter cloth shows its folds more, but
    the pixel-scale rest (the camera's noise, JPEG's blocks) keeps its size; scaled with the
    shading, it turned the jacket into green speckles."""
    from salsa_workers.person_edits import garment, recolour

    img, cam = _vtest(80)
    decisions, masks, _ = pipeline.people(img, PATH, cam, None)
    lightness = cv2.cvtColor(img, cv2.COLOR_BGR2LAB)[..., 0].astype(np.float32)
    checked = lifted = 0
    for k, person in masks.items():
        x0, y0, x1, y1 = decisions[k].box
        h = y1 - y0
        upper = garment(img, person.mask, (y0 + 0.18 * h, y0 + 0.5 * h), (y0 + 0.12 * h, y0 + 0.72 * h))
        if upper.sum() < 150 or lightness[upper].mean() > 70:
            continue  # a dark jacket of some size only
        inner = cv2.erode(upper.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        after = cv2.cvtColor(recolour(img, upper, (40, 150, 60)), cv2.COLOR_BGR2LAB)[..., 0].astype(np.float32)

        (shade_before, noise_before), (shade_after, noise_after) = (shading_and_rest(lightness, inner), shading_and_rest(after, inner))
        print(f"person {k}: shading sd {shade_before:.1f} -> {shade_after:.1f}, pixel-scale sd {noise_before:.1f} -> {noise_after:.1f}")
        assert lightness[upper].mean() + 10 < after[upper].mean(), "dyed lighter"
        assert noise_after <= 1.25 * noise_before
        lifted += shade_after >= 1.3 * shade_before
        checked += 1
    # Measured: the shading sd of four jackets went 9.4 -> 19.1, 5.2 -> 7.4, 18.3 -> 34.7 and
    # 3.5 -> 1.8 (that one's green lies outside what the screen shows at its lightness, and is
    # clipped), their pixel-scale sd 6.5 -> 7.6, 12.9 -> 13.6, 13.6 -> 14.5 and 3.5 -> 1.7;
    # with the shading and noise scaled alike, the first went 6.5 -> 13.0.
    assert checked >= 3 and lifted >= checked - 1, (checked, lifted)
