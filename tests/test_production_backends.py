"""The production adapters on CPU with random-initialised tiny models built from config (no
weights exist here): YOLOv8 from its architecture YAML, SAM2 tiny from its config, and a
FLUX.1 Fill pipeline of tiny random components. The models' outputs are noise; what is
tested is the adapters' own pre- and post-processing around the real library code, and that
missing weights name the file and the config key."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


# torch and the production packages (scripts/setup.sh --production).
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def frame():
    cap = cv2.VideoCapture(str(ROOT.parent / "shared" / "data" / "vtest.avi"))
    ok, f = cap.read()
    assert ok
    return cv2.resize(f, (640, 480))


PERSON = (211.0, 183.0, 237.0, 257.0)  # vtest frame 0, person 1, at 640x480


def test_yolov8_adapter_filters_converts_and_sorts(frame):
    from salsa_workers.models.production import YOLOv8Detector

    det = YOLOv8Detector(random_init_cfg="yolov8n.yaml", score_threshold=0.3)
    assert det.weights_hash is None and det.version
    everything = det.detect(frame, min_score=0.0)
    assert everything, "a random model still emits boxes at score 0"
    scores = [d.score for d in everything]
    assert scores == sorted(scores, reverse=True)
    for d in everything:
        x0, y0, x1, y1 = d.box
        assert 0 <= x0 < x1 <= 640 and 0 <= y0 < y1 <= 480
    some = det.detect(frame, min_score=float(np.median(scores)))
    assert all(d.score >= np.median(scores) for d in some) and len(some) <= len(everything)


def test_sam2_adapter_keeps_the_mask_in_its_box_and_encodes_once(frame):
    from salsa_workers.models.production import SAM2Segmenter

    seg = SAM2Segmenter(random_init=True, crop_context=0)
    calls = []
    real = seg.predictor.set_image
    seg.predictor.set_image = lambda img: (calls.append(img.shape), real(img))[1]
    a = seg.segment(frame, PERSON)
    b = seg.segment(frame, (400.0, 150.0, 430.0, 230.0))
    assert len(calls) == 1, "the image embedding is reused for a second box"
    for m, box in ((a, PERSON), (b, (400.0, 150.0, 430.0, 230.0))):
        assert m.mask.shape == frame.shape[:2] and m.mask.dtype == np.uint8 and set(np.unique(m.mask)) <= {0, 255}
        assert m.method in ("sam2", "grabcut", "box") and m.mask.any()
        ys, xs = np.nonzero(m.mask)
        assert xs.min() >= box[0] - 0.3 * (box[2] - box[0]) and xs.max() <= box[2] + 0.3 * (box[2] - box[0])


@pytest.fixture(scope="module")
def flux():
    from salsa_testkit.random_models import flux_fill
    from salsa_workers.models.editor import Prompts
    from salsa_workers.models.production import FluxFillEditor

    return FluxFillEditor(Prompts.load(), pipeline=flux_fill("tiny"), steps=2, size=64, max_sequence_length=32)


def test_flux_fill_adapter_changes_only_the_mask_and_is_seeded(flux, frame):
    mask = np.zeros(frame.shape[:2], np.uint8)
    x0, y0, x1, y1 = (int(v) for v in PERSON)
    mask[y0:y1, x0:x1] = 255
    a = flux.remove(frame, mask, seed=5)
    assert a.shape == frame.shape and a.dtype == np.uint8
    assert np.array_equal(a[mask == 0], frame[mask == 0])
    assert not np.array_equal(a[mask > 0], frame[mask > 0])
    assert np.array_equal(flux.remove(frame, mask, seed=5), a)
    assert not np.array_equal(flux.remove(frame, mask, seed=6), a)
    rng = np.random.default_rng(0)
    edited, om, _ = flux.place_object(a, "stone_bollard", ((x0 + x1) / 2, y1), px_per_m=60.0, rng=rng)
    ys, xs = np.nonzero(om)
    # The object's region stands on the foot point with the bollard's real size (0.8 m at 60 px/m).
    assert abs(ys.max() - y1) <= 0.06 * 0.8 * 60 + 2 and abs((ys.max() - ys.min()) - 1.15 * 0.8 * 60) < 6
    assert abs((xs.min() + xs.max()) / 2 - (x0 + x1) / 2) <= 1.5
    assert np.array_equal(edited[om == 0], a[om == 0])


def test_sam2_on_crops_sees_each_person_in_a_square_around_them(frame):
    """The default: the encoder gets a square 1.5 times the box's longer side around each
    person, and the mask comes back in frame coordinates inside the box's neighbourhood."""
    from salsa_workers.models.production import SAM2Segmenter

    seg = SAM2Segmenter(random_init=True)
    assert seg.version.endswith("+crop1.5")
    calls = []
    real = seg.predictor.set_image
    seg.predictor.set_image = lambda img: (calls.append(img.shape), real(img))[1]
    other = (400.0, 150.0, 430.0, 230.0)
    for box in (PERSON, other):
        m = seg.segment(frame, box)
        assert m.mask.shape == frame.shape[:2] and m.mask.any()
        ys, xs = np.nonzero(m.mask)
        assert xs.min() >= box[0] - 0.3 * (box[2] - box[0]) and xs.max() <= box[2] + 0.3 * (box[2] - box[0])
    side = lambda b: int(round(max(b[2] - b[0], b[3] - b[1]) * 1.5))  # noqa: E731
    assert calls == [(side(PERSON), side(PERSON), 3), (side(other), side(other), 3)], "one square crop per person"


def test_missing_weights_name_the_file_and_the_config_key(tmp_path):
    from salsa_workers.pipeline import build

    for config, key in (({"detector": {"name": "yolov8"}}, "detector.weights"),
                        ({"detector": {"name": "yolov8", "weights": str(tmp_path / "yolov8n.pt")}}, "detector.weights"),
                        ({"segmenter": {"name": "sam2"}}, "segmenter.checkpoint"),
                        ({"segmenter": {"name": "sam2", "checkpoint": str(tmp_path / "sam2.pt")}}, "segmenter.checkpoint"),
                        ({"editor": {"name": "flux-fill"}}, "editor.model_dir"),
                        ({"editor": {"name": "flux-fill", "model_dir": str(tmp_path)}}, "editor.model_dir")):
        with pytest.raises(FileNotFoundError) as e:
            build(config)
        assert key in str(e.value), (config, e.value)
        named = [v for section in config.values() for k, v in section.items() if k != "name"]
        for path in named:
            assert str(path) in str(e.value)
    with pytest.raises(ValueError, match="available ssdlite, yolov8"):
        build({"detector": {"name": "detr"}})


def test_pairs_with_the_generative_editor_use_the_prompts(flux, frame):
    """Object pairs prompt with the category's text; appearance variants change clothing,
    pose, age and gender as the prompt templates say (the tiny model's pixels are noise, so
    verification may drop them: their attributes and prompts are what is checked)."""
    from salsa_workers.models.editor import Prompts
    from salsa_workers.models.segment import GrabCutSegmenter
    from salsa_workers.models.ssdlite import SSDLiteDetector
    from salsa_workers.pairs import PairGenerator
    from salsa_workers.relevance import CameraModel, RelevanceConfig

    gen = PairGenerator(SSDLiteDetector(0.3), GrabCutSegmenter(), flux, Prompts.load(), relevance=RelevanceConfig(max_path_distance_m=1e3, max_range_m=1e3))
    camera = CameraModel(640, 480, 600.0, 600.0, 320.0, 240.0, (0.0, 0.0, 7.0), (0.0, 0.5, 0.0), 0.0)
    r = gen.run(frame, [[2.0 * i, 0, 0] for i in range(1, 9)], camera, "vtest.avi", 0, 0, 3)
    made = r.pairs + r.dropped
    appearance = [p for p in made if p.kind == "appearance"]
    assert sorted(p.attributes[0] for p in appearance) == ["age", "clothing", "gender", "pose"]
    assert all(p.prompt_id == p.attributes[0] and p.prompt_version == "1" for p in appearance)
    assert {p.prompt_id for p in made if p.kind == "object"} <= set(Prompts.load().objects)
    assert gen.backends()["editor"]["name"] == "flux-fill"
    for p in made:
        if p.drop_reason != "outside_mask_changed":
            assert p.psnr_outside_mask >= 60 or not p.verified


def test_the_generative_fill_starts_from_the_clean_plate(flux):
    """Issue 23: with nearby frames, FLUX.1 Fill is given the clean plate as its starting
    image and draws only the part of the hole no nearby frame sees; the rest of the hole is
    the video's background (nearer the per-pixel median of 40 frames than the person it
    replaced), on vtest.avi's walkers of frame 300."""
    from salsa_workers.models.editor import Prompts
    from salsa_workers.models.production import FluxFillEditor
    from salsa_workers.models.segment import GrabCutSegmenter
    from salsa_workers.models.ssdlite import SSDLiteDetector
    from salsa_workers.pairs import PairGenerator
    from salsa_workers.relevance import CameraModel, RelevanceConfig

    calls: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    class Watched(FluxFillEditor):
        """The adapter itself, keeping what each removal was given and gave back."""

        def remove(self, bgr, mask, seed, exclude=None):
            out = super().remove(bgr, mask, seed, exclude)
            calls.append((bgr.copy(), mask.copy(), out))
            return out

    cap = cv2.VideoCapture(str(ROOT.parent / "shared" / "data" / "vtest.avi"))
    wanted = {280, 290, 300, 310, 320}
    frames, spread = {}, []
    k = 0
    while True:
        ok, f = cap.read()
        if not ok:
            break
        if k in wanted:
            frames[k] = f
        if k % 20 == 0 and len(spread) < 40:
            spread.append(f)
        k += 1
    background = np.median(np.stack(spread), axis=0).astype(np.int16)
    img = frames[300]
    h, w = img.shape[:2]
    editor = Watched(Prompts.load(), pipeline=flux.pipe, steps=2, size=64, max_sequence_length=32)
    gen = PairGenerator(SSDLiteDetector(0.3), GrabCutSegmenter(), editor, Prompts.load(), relevance=RelevanceConfig(max_path_distance_m=1e3, max_range_m=1e3))
    camera = CameraModel(w, h, 0.94 * w, 0.94 * w, w / 2, h / 2, (0.0, 0.0, 7.0), (0.0, 0.5, 0.0), 0.0)
    nearby = [((k - 300) * 100_000_000, frames[k]) for k in sorted(wanted - {300})]
    r = gen.run(img, [[1.0 * i, 0.2 * i, 0.0] for i in range(1, 9)], camera, "vtest.avi", 300, 0, 7, nearby=nearby)
    # Pairs whose hole a plate mostly fills (0.49 of it for the walker here since the hole keeps
    # to the mask; 0.5 or more with the convex hull's hole before).
    plated = [p for p in r.pairs + r.dropped if p.kind == "object" and p.real_fill_share >= 0.4]
    assert plated, [(p.variant, p.real_fill_share) for p in r.pairs + r.dropped if p.kind == "object"]
    for p in plated:
        hole = p.hole > 0
        (start, mask, out), = [c for c in calls if np.array_equal(c[2], p.removed)]
        drawn = mask > 0
        # The model was given the plate, not the frame, and asked to draw only what it lacks.
        assert (start[hole] != img[hole]).any() and not (drawn & ~hole).any()
        assert drawn.sum() <= (1.0 - p.real_fill_share) * hole.sum() + 1
        assert np.array_equal(out[~drawn], start[~drawn])
        real = hole & ~drawn
        fill_err = float(np.abs(out.astype(np.int16) - background)[real].mean())
        person_err = float(np.abs(img.astype(np.int16) - background)[real].mean())
        assert fill_err <= 0.6 * person_err, (p.variant, fill_err, person_err)
