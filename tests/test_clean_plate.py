"""Removal from real background pixels (issue 23, item 1): a person's hole filled from nearby
frames of the same video where they see what the person hides, blended in the gradient domain.

Judged on vtest.avi (a real plaza video from a fixed camera, people walking) against what we did
not build: the scene's background as the per-pixel median of 40 frames spread over the whole
video, where each walker covers a pixel only now and then; and through salsa build on a
generated bag whose people cross the robot's path, by what its pairs record.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import run_salsa

from salsa_testkit.people import video_frames
from salsa_workers.relevance import CameraModel

ROOT = Path(__file__).resolve().parents[1]
PATH = [[1.0 * i, 0.2 * i, 0.0] for i in range(1, 9)]
EVERYONE = {"relevance": {"max_path_distance_m": 1e3, "max_range_m": 1e3}}
# Two frames of one or two walkers, whom the frames 1 and 2 s away see past; and a group of
# seven slow walkers with a sign in front of them, who hide much of what is behind them for the
# whole 4 s.
WALKERS, GROUP = (300, 640), 80
# vtest.avi runs at 10 frames/s: the work item's default window, -2 to +2 s, four frames.
NEARBY = (-20, -10, 10, 20)


@pytest.fixture(scope="module")
def video():
    frames = video_frames()
    assert len(frames) > 700
    return frames


def removals(video, frame: int) -> dict:
    """The object pairs of `frame`, without and with its nearby frames."""
    from salsa_workers.pipeline import build

    gen = build(EVERYONE)
    img = video[frame]
    h, w = img.shape[:2]
    cam = CameraModel(w, h, 0.94 * w, 0.94 * w, w / 2, h / 2, (0.0, 0.0, 7.0), (0.0, 0.5, 0.0), 0.0)
    out = {}
    for name, nearby in (("image fill", None), ("nearby frames", [(k * 100_000_000, video[frame + k]) for k in NEARBY])):
        r = gen.run(img, PATH, cam, "vtest.avi", frame, 0, 7, nearby=nearby)
        out[name] = [p for p in r.pairs + r.dropped if p.kind == "object" and p.removed is not None]
    return out


def test_holes_are_filled_with_the_background_the_video_shows(video):
    """For the walkers, half of each hole or more comes from the nearby frames, and it is the
    scene's background: the fill is nearer the 40-frame median than the image fill is
    (measured: 0.59 and 0.61 of its distance); for the group, whatever is used is no farther
    from it; nothing outside a hole changes."""
    background = np.median(np.stack(video[::len(video) // 40][:40]), axis=0).astype(np.int16)
    for frame in (*WALKERS, GROUP):
        img = video[frame]
        errors = {}
        for name, pairs in removals(video, frame).items():
            assert pairs, (frame, name)
            per_hole = {}
            for p in pairs:
                hole = p.hole > 0
                assert (p.removed[~hole] == img[~hole]).all(), f"frame {frame}, {name}: {p.variant} changed pixels outside its hole"
                per_hole[p.hole.tobytes()] = (float(np.abs(p.removed.astype(np.int16) - background)[hole].mean()), p.real_fill_share)
            errors[name] = per_hole
        plain = errors["image fill"]
        assert all(share == 0.0 for _, share in plain.values())
        for key, (err, share) in errors["nearby frames"].items():
            what = f"frame {frame}: the fill is {err:.1f} grey levels from the background, the image fill {plain[key][0]:.1f}"
            if frame in WALKERS:
                assert share >= 0.5, f"frame {frame}: only {share:.2f} of a hole from nearby frames"
                assert err <= 0.85 * plain[key][0], what
            else:
                assert err <= plain[key][0] + 0.5, what


def test_a_build_fills_most_of_each_hole_from_nearby_frames(make_bag, tmp_path):
    """The generated crossing (issue 23, "Done when"): people cross the slowly driving robot's
    path over the textured paving, and salsa build's work items carry their nearby frames
    (SPEC.md, "Work protocol"); most of the removed pixels come from them (measured: a mean
    share of 0.83 per object pair, 60 of 75 at 0.8 or more), no used plate covers less than
    MIN_PLATE_SHARE, and without nearby frames every share is 0."""
    from salsa_workers.clean_plate import MIN_PLATE_SHARE

    bag = make_bag("crossing", robot="jackal", scenario="crossing", seconds=10.0, camera_rate=10.0, compression="lz4")
    shares = {}
    for frames in (0, 4):
        config = tmp_path / f"nearby{frames}.toml"
        config.write_text(f"[build]\nnearby_frames = {frames}\n")
        out = tmp_path / f"ds{frames}"
        run_salsa("build", bag, "--out", out, "--workers", "2", "--config", config)
        rows = [json.loads(line) for line in run_salsa("inspect", "pairs", out, "--json").stdout.splitlines() if line.strip()]
        shares[frames] = [r["real_fill_share"] for r in rows if r["kind"] == "object"]
        # Contrast and clothing variants remove nothing.
        assert all(r["real_fill_share"] == 0.0 for r in rows if r["kind"] == "contrast" or r["attributes"] == ["clothing"])
    assert shares[0] and all(s == 0.0 for s in shares[0])
    real = shares[4]
    assert len(real) >= 0.9 * len(shares[0]), "removal from nearby frames lost pairs"
    assert all(s == 0.0 or MIN_PLATE_SHARE <= s <= 1.0 for s in real), real
    assert float(np.mean(real)) >= 0.7 and sum(s >= 0.8 for s in real) >= len(real) / 2, real


def test_a_plate_meets_the_frame_where_the_light_changed(video):
    """The nearby frames 6 grey levels brighter (a cloud moved): the plate is moved to meet the
    frame at the hole's border, so the fill is nearly what it is without the change (without
    meeting the frame, the share of the hole from the plate would be 6 levels brighter)."""
    from salsa_workers.pipeline import build

    gen = build(EVERYONE)
    frame = WALKERS[0]
    img = video[frame]
    h, w = img.shape[:2]
    cam = CameraModel(w, h, 0.94 * w, 0.94 * w, w / 2, h / 2, (0.0, 0.0, 7.0), (0.0, 0.5, 0.0), 0.0)

    def holes(offset: int) -> dict:
        nearby = [(k * 100_000_000, np.clip(video[frame + k].astype(np.int16) + offset, 0, 255).astype(np.uint8)) for k in NEARBY]
        r = gen.run(img, PATH, cam, "vtest.avi", frame, 0, 7, nearby=nearby)
        return {p.hole.tobytes(): p for p in r.pairs + r.dropped if p.kind == "object" and p.real_fill_share > 0}

    same, brighter = holes(0), holes(6)
    assert same.keys() & brighter.keys(), "the same holes use plates either way"
    for key in same.keys() & brighter.keys():
        a, b = same[key], brighter[key]
        covered = (a.hole > 0) & (np.abs(a.removed.astype(np.int16) - img).max(axis=2) > 0)
        shift = float((b.removed.astype(np.int16) - a.removed.astype(np.int16))[covered].mean())
        print(f"hole share {a.real_fill_share:.2f}: the brighter frames' fill is {shift:+.2f} levels off")
        assert abs(shift) < 1.5, shift


def test_frames_in_different_light_each_meet_the_frame(video):
    """Each nearby frame in its own light (-6 to +6 grey levels: a camera adjusting its
    exposure, or the sky seen a little higher in one frame than in another): each is moved to
    meet the frame before the plate picks a pixel from one of them, so the plate is nearly what
    it is without the changes, with no step where it switches from one frame to another.
    Measured on the walker's hole: 0.36 levels off on average, 1.0 at the 90th percentile;
    moving only the finished plate, as before, left each part in its own frame's light: 4.9 and
    6.0, with 15% less of the hole covered."""
    import cv2

    from salsa_workers.clean_plate import CleanPlates
    from salsa_workers.pipeline import build

    gen = build(EVERYONE)
    frame = WALKERS[0]
    img = video[frame]
    holes = {p.hole.tobytes(): p.hole for p in removals(video, frame)["nearby frames"] if p.real_fill_share > 0}
    assert holes

    def plates(offsets: tuple[int, ...]) -> CleanPlates:
        nearby = [(k * 100_000_000, np.clip(video[frame + k].astype(np.int16) + d, 0, 255).astype(np.uint8)) for k, d in zip(NEARBY, offsets)]
        return CleanPlates(img, nearby, gen.detector, 0)

    same, changed = plates((0, 0, 0, 0)), plates((6, -6, 3, -3))
    for hole in holes.values():
        person = cv2.erode(hole, np.ones((9, 9), np.uint8), iterations=3)
        a, b = same.plate(hole, person, None), changed.plate(hole, person, None)
        both = (a.covered > 0) & (b.covered > 0)
        off = np.abs(b.pixels.astype(np.int16) - a.pixels.astype(np.int16)).max(axis=2)[both]
        print(f"covered {int((a.covered > 0).sum())} -> {int((b.covered > 0).sum())} px: off by {off.mean():.2f} levels, p90 {np.percentile(off, 90):.1f}")
        assert both.sum() >= 0.8 * (a.covered > 0).sum()
        assert float(off.mean()) < 1.5 and float(np.percentile(off, 90)) < 3.0


def test_a_walker_keeping_pace_is_not_copied_into_their_own_hole(video):
    """The nearby frames show the walker's upper body where it is now (they keep pace with the
    camera; their legs move on): the frames agree on the coat, and before, the plate copied it
    back into the hole, a dark blur above the object (seen on a generated bag's recycling bin).
    No plate pixel where the person is now may match the frame's pixel there; the legs' part of
    the hole, which the nearby frames do see past, is still filled from them."""
    import cv2

    from salsa_workers.clean_plate import AGREE_LEVELS, CleanPlates
    from salsa_workers.pipeline import build

    gen = build(EVERYONE)
    frame = WALKERS[0]
    img = video[frame]
    hole = next(p.hole for p in removals(video, frame)["nearby frames"] if p.real_fill_share > 0)
    person = cv2.erode(hole, np.ones((9, 9), np.uint8), iterations=3)
    ys, _ = np.nonzero(person)
    upper = person.copy()
    upper[int(np.median(ys)):] = 0

    def nearby_with(paste: np.ndarray | None) -> list:
        frames = []
        for k in NEARBY:
            f = video[frame + k].copy()
            if paste is not None:
                f[paste > 0] = img[paste > 0]
            frames.append((k * 100_000_000, f))
        return frames

    plate = CleanPlates(img, nearby_with(upper), gen.detector, 0).plate(hole, person, None)
    covered = plate.covered > 0
    same = np.abs(plate.pixels.astype(np.int16) - img.astype(np.int16)).max(axis=2) <= AGREE_LEVELS
    lower = (person > 0) & (upper == 0)
    print(f"covered {int(covered.sum())} px of the hole, {int((covered & (upper > 0)).sum())} on the upper body, "
          f"{int((covered & lower).sum())} of the lower half's {int(lower.sum())}")
    assert not (covered & (person > 0) & same).any()
    # Measured: 14% of the lower half (150 of 1,051 px) since the hole keeps to the person's
    # mask (its core, the hole eroded by 12 px, is then mostly the legs themselves); 20% or
    # more with the convex hull's hole before.
    assert (covered & lower).sum() > 0.1 * lower.sum()


def test_a_plate_of_the_margin_alone_is_not_used(video):
    """Nearby frames that agree on the hole's margin (the background around the person, which
    the frame shows already) and on nothing the person hides: here each shows the frame's own
    pixels around the walker and a different texture where the walker is. Before, such a plate
    was used and the image fill was left the person's silhouette; the seam between the two drew
    the walker's outline (seen on the demo bag above a recycling bin, where the walker keeps pace
    with the robot). A plate must cover MIN_PLATE_SHARE of the person's own pixels too, or the
    removal is the image fill's alone, pixel for pixel."""
    import cv2

    from salsa_workers.clean_plate import MIN_PLATE_SHARE, CleanPlates
    from salsa_workers.pipeline import build

    gen = build(EVERYONE)
    frame = WALKERS[0]
    img = video[frame]
    before = removals(video, frame)
    hole = next(p.hole for p in before["nearby frames"] if p.real_fill_share > 0)
    h, w = img.shape[:2]
    cam = CameraModel(w, h, 0.94 * w, 0.94 * w, w / 2, h / 2, (0.0, 0.0, 7.0), (0.0, 0.5, 0.0), 0.0)
    walker = next(p for p in before["image fill"] if np.array_equal(p.hole, hole))
    person = np.zeros_like(hole)
    for i in walker.people:
        person |= gen.segmenter.segment(img, gen.run(img, PATH, cam, "vtest.avi", frame, 0, 7).people[i].box).mask
    nearby = []
    for n, k in enumerate(NEARBY):
        f = video[frame + k].copy()
        f[hole > 0] = img[hole > 0]
        texture = np.random.default_rng(n).integers(0, 256, img.shape, dtype=np.uint8)
        f[person > 0] = texture[person > 0]
        nearby.append((k * 100_000_000, f))
    plate = CleanPlates(img, nearby, gen.detector, 0).plate(hole, person, None)
    covered = cv2.countNonZero(plate.covered)
    on_person = cv2.countNonZero(plate.covered & person)
    print(f"the plate covers {covered} of the hole's {cv2.countNonZero(hole)} px, {on_person} of the person's {cv2.countNonZero(person & hole)}")
    # The margin alone passes the hole's share: the person's share is what refuses it.
    assert covered >= MIN_PLATE_SHARE * cv2.countNonZero(hole)
    assert on_person < MIN_PLATE_SHARE * cv2.countNonZero(person & hole)
    assert not plate.serves(hole, person)
    # The video's own nearby frames, which see past the walker, do serve.
    real = CleanPlates(img, [(k * 100_000_000, video[frame + k]) for k in NEARBY], gen.detector, 0).plate(hole, person, None)
    assert real.serves(hole, person), (cv2.countNonZero(real.covered & person), cv2.countNonZero(person & hole))
    r = gen.run(img, PATH, cam, "vtest.avi", frame, 0, 7, nearby=nearby)
    mine = [p for p in r.pairs + r.dropped if p.kind == "object" and p.removed is not None and np.array_equal(p.hole, hole)]
    assert mine, "the walker's removal is made"
    for p in mine:
        assert p.real_fill_share == 0.0, p.variant
        assert np.array_equal(p.removed, walker.removed), "the image fill alone, as without nearby frames"


def test_a_walker_keeping_pace_a_few_pixels_off_is_seen(video):
    """The nearby frames show the walker a few pixels from where they are now (they keep pace;
    the alignment fits the ground, and a body standing on it lands a little off): in place their
    pixels hardly correlate with the frame's, so the frames were used and agreed on the walker,
    whom the plate put back as a dark blur over the object (seen on the demo bag above a potted
    plant). Each such frame is seen to show the person at some shift."""
    import cv2

    from salsa_workers.clean_plate import MAX_PERSON_CORRELATION, CleanPlates, sees_person
    from salsa_workers.pipeline import build

    gen = build(EVERYONE)
    frame = WALKERS[0]
    img = video[frame]
    hole = next(p.hole for p in removals(video, frame)["nearby frames"] if p.real_fill_share > 0)
    person = cv2.erode(hole, np.ones((9, 9), np.uint8), iterations=3)
    dx, dy = 7, 4
    moved = np.roll(np.roll(img, dy, axis=0), dx, axis=1)
    there = np.roll(np.roll(hole, dy, axis=0), dx, axis=1) > 0
    nearby = []
    for k in NEARBY:
        f = video[frame + k].copy()
        f[there] = moved[there]
        nearby.append((k * 100_000_000, f))
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    pixels = person > 0
    for _, f in nearby:
        g = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY).astype(np.float64)
        a, b = g[pixels] - g[pixels].mean(), gray[pixels] - gray[pixels].mean()
        in_place = float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))
        assert in_place <= MAX_PERSON_CORRELATION, in_place
        assert sees_person(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY), gray, pixels)
    # Whether or not the detector's quick look finds the walker in a nearby frame (here it
    # finds them in some), the plate shows nothing of their body.
    plate = CleanPlates(img, nearby, gen.detector, 0).plate(hole, person, None)
    body = np.roll(np.roll(pixels, dy, axis=0), dx, axis=1)
    shown = (plate.covered > 0) & body & (np.abs(plate.pixels.astype(np.int16) - moved.astype(np.int16)).max(axis=2) <= 16)
    assert shown.sum() <= 0.02 * body.sum(), (int(shown.sum()), int(body.sum()))


def test_a_wide_correction_is_the_full_size_gaussian_within_a_level(video):
    """meet_the_frame's correction for a large hole (a group's: sigma 15% of 600 px), spread at
    reduced size, against OpenCV's Gaussian at full size: the same plate, give or take a grey
    level, on vtest frame 80 with frame 100, 6 levels brighter, as the plate (light and walkers
    differ)."""
    import cv2

    from salsa_workers import clean_plate

    img, plate = video[GROUP], np.clip(video[GROUP + 20].astype(np.int16) + 6, 0, 255).astype(np.uint8)
    hole = np.zeros(img.shape[:2], np.uint8)
    cv2.ellipse(hole, (640, 400), (300, 150), 0, 0, 360, 255, -1)
    usable = np.ones(img.shape[:2], bool)
    fast = clean_plate.meet_the_frame(plate, img, hole, usable)
    original = clean_plate.smooth
    try:
        clean_plate.smooth = lambda a, sigma: cv2.GaussianBlur(a, (0, 0), sigma)
        exact = clean_plate.meet_the_frame(plate, img, hole, usable)
    finally:
        clean_plate.smooth = original
    d = np.abs(fast.astype(np.int16) - exact.astype(np.int16))[hole > 0]
    moved = np.abs(exact.astype(np.int16) - plate.astype(np.int16))[hole > 0]
    print(f"correction mean {moved.mean():.1f} levels; reduced vs full size: max {d.max()}, mean {d.mean():.3f}")
    assert moved.mean() > 2, "the plate is moved at all"
    assert d.max() <= 2 and d.mean() < 0.2


def test_each_part_of_a_group_hole_meets_the_frame_on_its_own(video):
    """A crowd's hole of five parts 120 px apart, the plate 12 levels brighter than the frame
    around every other part and 12 darker around the rest (frames seen in other light): each
    part's plate is moved to the frame's level from its own border (Poisson's answer for five
    holes), not by one correction at the crowd's size, which mixes the parts' borders."""
    import cv2

    from salsa_workers.clean_plate import meet_the_frame

    img = video[WALKERS[0]]
    h, w = img.shape[:2]
    centres = [w // 2 + 120 * k for k in range(-2, 3)]
    stripe = np.clip((np.arange(w) - centres[0] + 60) // 120, 0, 4)
    offset = np.where(stripe % 2 == 0, 12, -12).astype(np.int16)[None, :, None]
    plate = np.clip(img.astype(np.int16) + offset, 0, 255).astype(np.uint8)
    hole = np.zeros((h, w), np.uint8)
    for cx in centres:
        cv2.ellipse(hole, (cx, h // 2), (40, 90), 0, 0, 360, 255, -1)
    met = meet_the_frame(plate, img, hole, np.ones((h, w), bool))
    for k, cx in enumerate(centres):
        part = np.zeros((h, w), bool)
        part[:, cx - 50:cx + 50] = True
        part &= hole > 0
        off = float((met.astype(np.int16) - img.astype(np.int16))[part].mean())
        print(f"part at x {cx}: the plate was {12 if k % 2 == 0 else -12:+d} levels, now {off:+.2f}")
        assert abs(off) < 1.5, off
