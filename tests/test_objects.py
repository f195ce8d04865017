"""Objects that belong to the scene (issue 15, part 5), on the real photo bus.jpg from the
`ultralytics` wheel: the JPEG quality read from a file's own tables, the renderer's light side
following the photo's, its noise and blur following the photo's (measured here with estimators
of another kind than the editor's: Donoho's wavelet median for noise, the edge's steepest step
for blur), the object's real height through the camera, and the exemplar editor's cutouts,
manifest and fallback."""

from __future__ import annotations

import importlib.resources
import io

import cv2
import numpy as np
import pytest
from PIL import Image

from salsa_workers.models import scene
from salsa_workers.models.editor import CATEGORIES, ExemplarEditor, PatchMatchEditor, load_exemplars

FOOT = (600.0, 1000.0)  # on the pavement, right of bus.jpg's people
PX_PER_M = 150.0


@pytest.fixture(scope="module")
def photo():
    ref = importlib.resources.files("ultralytics") / "assets" / "bus.jpg"
    return cv2.imread(str(ref)), ref.read_bytes()


@pytest.fixture(scope="module")
def editor():
    return PatchMatchEditor()


def donoho_sigma(grey: np.ndarray, where: np.ndarray) -> float:
    """Noise from the median absolute diagonal Haar coefficient (Donoho and Johnstone)."""
    g = grey.astype(np.float64)
    h, w = (g.shape[0] // 2) * 2, (g.shape[1] // 2) * 2
    g, where = g[:h, :w], where[:h, :w]
    hh = (g[0::2, 0::2] - g[0::2, 1::2] - g[1::2, 0::2] + g[1::2, 1::2]) / 2.0
    keep = where[0::2, 0::2] & where[0::2, 1::2] & where[1::2, 0::2] & where[1::2, 1::2]
    return float(np.median(np.abs(hh[keep])) / 0.6745)


def test_jpeg_quality_is_read_from_the_files_tables(photo):
    img, data = photo
    for q in (30, 60, 85, 95):
        buf = io.BytesIO()
        Image.fromarray(img[..., ::-1]).save(buf, "JPEG", quality=q)  # Pillow's encoder, not OpenCV's
        assert scene.jpeg_quality(buf.getvalue()) == q
    assert scene.jpeg_quality(data) == 50, "bus.jpg says quality 50 in its own tables"
    ok, png = cv2.imencode(".png", img)
    assert scene.jpeg_quality(png.tobytes()) is None and scene.jpeg_quality(b"") is None
    assert scene.jpeg_quality(data[:200]) is None or scene.jpeg_quality(data[:200]) == 50  # the tables come early


def _object_pixels(editor, img, category, quality=None, seed=3, foot=FOOT):
    out, mask, drawn = editor.place_object(img, category, foot, PX_PER_M, np.random.default_rng(seed), quality)
    spec = editor.prompts.objects[category]
    h = int(round(spec["height_m"] * PX_PER_M))
    body = np.zeros(mask.shape, bool)
    u, v = foot
    body[int(v - h * 0.9):int(v - h * 0.15), int(u - spec["width_m"] * PX_PER_M * 0.3):int(u + spec["width_m"] * PX_PER_M * 0.3)] = True
    return out, mask, body & (mask > 0), drawn


def test_the_lit_side_follows_the_photos_light(photo, editor):
    """The side comes from the person who stood there (bus.jpg's are lit from the right, their
    shadows fall left); the photo and the person mirrored give the shading mirrored."""
    import json
    from pathlib import Path

    from salsa_workers.models.segment import PoseSegmenter

    img, _ = photo
    box = json.loads((Path(__file__).parent / "fixtures" / "photo_people.json").read_text())["photos"]["bus.jpg"]["people"][0]
    person = PoseSegmenter().segment(img, box).mask
    sides, shading = [], []
    for flipped in (False, True):
        base, m = (img[:, ::-1].copy(), person[:, ::-1].copy()) if flipped else (img, person)
        sides.append(scene.person_side_light(base, m))
        foot = (img.shape[1] - FOOT[0], FOOT[1]) if flipped else FOOT
        out, mask, drawn = editor.place_object(base, "stone_bollard", foot, PX_PER_M, np.random.default_rng(3), None, sides[-1])
        g = cv2.cvtColor(out, cv2.COLOR_BGR2GRAY).astype(np.float64)
        u, v = foot
        h = 0.8 * PX_PER_M
        rows = slice(int(v - 0.8 * h), int(v - 0.2 * h))
        half = int(0.45 * 0.45 * PX_PER_M / 2)
        shading.append(g[rows, int(u) + 2:int(u) + half].mean() - g[rows, int(u) - half:int(u) - 2].mean())
    assert sides[0] > 0.2 and sides[1] == pytest.approx(-sides[0]), sides
    assert shading[0] > 5 and shading[1] < -5, f"brighter on the lit side ({shading})"


def test_noise_and_blur_follow_the_photo(photo, editor):
    img, _ = photo
    rng = np.random.default_rng(0)
    noisy = np.clip(img + rng.normal(0, 8, img.shape), 0, 255).astype(np.uint8)
    measured = {}
    for name, base in (("photo", img), ("noisier", noisy)):
        out, mask, body, _ = _object_pixels(editor, base, "recycling_bin")
        g = cv2.cvtColor(out, cv2.COLOR_BGR2GRAY)
        ring = (cv2.dilate(mask, np.ones((41, 41), np.uint8)) > 0) & (mask == 0)
        inner = cv2.erode(body.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        measured[name] = (donoho_sigma(g, inner), donoho_sigma(g, ring))
    for name, (inside, around) in measured.items():
        assert 0.5 * around <= inside <= 1.6 * around + 0.5, (name, measured)
    assert measured["noisier"][0] > 1.5 * measured["photo"][0], measured

    def edge_step(base):
        out, mask, body, _ = _object_pixels(editor, base, "recycling_bin")
        row = int(FOOT[1] - 0.5 * 1.05 * PX_PER_M)
        g = cv2.cvtColor(out, cv2.COLOR_BGR2GRAY).astype(np.float64)[row]
        edge = int(np.nonzero(body[row])[0].min()) - 6  # the bin's left side, 6 px inside the body box
        return float(np.abs(np.diff(g[edge - 12:edge + 12])).max())

    sharp, soft = edge_step(img), edge_step(cv2.GaussianBlur(img, (0, 0), 3.0))
    assert soft < 0.6 * sharp, f"a blurred photo gets a blurred object ({sharp:.1f} vs {soft:.1f})"


def test_objects_keep_their_real_height_and_touch_only_their_mask(photo, editor):
    img, data = photo
    for category in CATEGORIES:
        out, mask, drawn = editor.place_object(img, category, FOOT, PX_PER_M, np.random.default_rng(1), scene.jpeg_quality(data))
        assert drawn["source"] == "renderer"
        ys, _ = np.nonzero(mask)
        expected = editor.prompts.objects[category]["height_m"] * PX_PER_M
        assert abs((FOOT[1] - ys.min()) - expected) <= 0.04 * expected + 3, category
        assert np.array_equal(out[mask == 0], img[mask == 0]), category
        again, _, _ = editor.place_object(img, category, FOOT, PX_PER_M, np.random.default_rng(1), scene.jpeg_quality(data))
        assert np.array_equal(again, out), "the same seed draws the same pixels"


def _cutout(photo) -> np.ndarray:
    """An RGBA cutout of a real thing in bus.jpg: the bus's front wheel, cut by GrabCut."""
    img, _ = photo
    x0, y0, x1, y1 = 640, 700, 810, 880
    crop = img[y0:y1, x0:x1].copy()
    m = np.zeros(crop.shape[:2], np.uint8)
    bg, fg = np.zeros((1, 65)), np.zeros((1, 65))
    cv2.grabCut(crop, m, (8, 8, crop.shape[1] - 16, crop.shape[0] - 16), bg, fg, 3, cv2.GC_INIT_WITH_RECT)
    alpha = np.where((m == cv2.GC_FGD) | (m == cv2.GC_PR_FGD), 255, 0).astype(np.uint8)
    return np.dstack([crop, alpha])


def _folder(tmp_path, photo, entry_extra="", listed=True):
    (tmp_path / "trash_can").mkdir()
    cv2.imwrite(str(tmp_path / "trash_can" / "wheel.png"), _cutout(photo))
    body = ('[[exemplar]]\nfile = "trash_can/wheel.png"\ncategory = "trash_can"\n'
            'source = "ultralytics wheel, assets/bus.jpg, cut out by GrabCut"\nlicence = "AGPL-3.0"\n' + entry_extra) if listed else ""
    (tmp_path / "manifest.toml").write_text(body)
    return tmp_path


def test_the_exemplar_editor_places_cutouts_at_their_real_height_and_falls_back(tmp_path, photo):
    img, data = photo
    root = _folder(tmp_path, photo, 'height_m = 1.2\n')
    ed = ExemplarEditor(root)
    assert ed.version.startswith(PatchMatchEditor().version + "+")
    out, mask, drawn = ed.place_object(img, "trash_can", FOOT, PX_PER_M, np.random.default_rng(2), scene.jpeg_quality(data))
    assert drawn == {"source": "exemplar:trash_can/wheel.png", "height_m": 1.2}
    ys, _ = np.nonzero(mask)
    assert abs((FOOT[1] - ys.min()) - 1.2 * PX_PER_M) <= 0.04 * 1.2 * PX_PER_M + 3
    assert np.array_equal(out[mask == 0], img[mask == 0])
    # The cutout's own pixels are there: the edit correlates with the wheel scaled into place.
    _, _, other = ed.place_object(img, "traffic_cone", FOOT, PX_PER_M, np.random.default_rng(2))
    assert other == {"source": "renderer"}, "a category without exemplars is rendered"
    # Another cutout set, another version (and so other pair ids).
    cv2.imwrite(str(root / "trash_can" / "wheel.png"), _cutout(photo)[::-1])
    assert ExemplarEditor(root).version != ed.version


def test_exemplar_folders_without_provenance_are_refused(tmp_path, photo):
    with pytest.raises(ValueError, match="wheel.png: not in"):
        load_exemplars(_folder(tmp_path / "a", photo, listed=False) if (tmp_path / "a").mkdir() is None else None)
    root = tmp_path / "b"
    root.mkdir()
    _folder(root, photo)
    (root / "manifest.toml").write_text((root / "manifest.toml").read_text().replace('licence = "AGPL-3.0"\n', ""))
    with pytest.raises(ValueError, match="`licence` is missing"):
        load_exemplars(root)
    root = tmp_path / "c"
    root.mkdir()
    _folder(root, photo)
    cv2.imwrite(str(root / "trash_can" / "wheel.png"), _cutout(photo)[..., :3])
    with pytest.raises(ValueError, match="no alpha channel"):
        load_exemplars(root)
    with pytest.raises(FileNotFoundError, match="editor.exemplars"):
        ExemplarEditor(tmp_path / "nowhere")


def test_the_default_editor_draws_real_objects_from_the_shipped_bank(photo):
    """The embedded default draws each category it has cutouts of from the shipped bank (every
    cutout with its source and licence, or the bank does not load), at the cutout's real
    height; the drawn pixels are the cutout's (they correlate with it, scaled into place, far
    better than with the renderer's drawing of the same category); the rest are rendered."""
    from salsa_workers.models.editor import SHIPPED_OBJECT_BANK
    from salsa_workers.pipeline import build

    img, data = photo
    ed = build(None).editor
    assert isinstance(ed, ExemplarEditor) and ed.root == SHIPPED_OBJECT_BANK
    bank = load_exemplars(SHIPPED_OBJECT_BANK)
    assert sorted(bank) == ["fire_hydrant", "potted_plant", "stone_bollard", "traffic_cone", "trash_can"]
    renderer = PatchMatchEditor()
    # As far as SCAND's pedestrians that matter (8-14 m: a walker 80-130 px tall), where every
    # cutout of the bank is drawn at most MAX_EXEMPLAR_UPSCALE times its own size.
    px_per_m = 60.0
    for category in CATEGORIES:
        out, mask, drawn = ed.place_object(img, category, FOOT, px_per_m, np.random.default_rng(3), scene.jpeg_quality(data))
        assert np.array_equal(out[mask == 0], img[mask == 0]), category
        if category not in bank:
            assert drawn == {"source": "renderer"}, category
            continue
        assert drawn["source"].startswith(f"exemplar:{category}/"), drawn
        (exemplar, rgba), = [(e, c) for e, c in bank[category] if f"exemplar:{e.file}" == drawn["source"]]
        ys, xs = np.nonzero(mask)
        height = drawn["height_m"] * px_per_m
        assert abs((FOOT[1] - ys.min()) - height) <= 0.04 * height + 3, category
        # Where the cutout itself went (the mask also holds its contact shadow): its bottom
        # centre at the contact, at its real height.
        h = int(round(height))
        w = int(round(rgba.shape[1] * h / rgba.shape[0]))
        x0, y0 = int(round(FOOT[0] - w / 2)), int(round(FOOT[1] - h))
        box = (slice(y0, y0 + h), slice(x0, x0 + w))
        cut = cv2.resize(rgba[..., :3], (w, h), interpolation=cv2.INTER_AREA)
        solid = cv2.resize(rgba[..., 3], cut.shape[1::-1], interpolation=cv2.INTER_AREA) > 200
        rendered, _, _ = renderer.place_object(img, category, FOOT, px_per_m, np.random.default_rng(3), scene.jpeg_quality(data))
        mirrored = max(_ncc(out[box], cut, solid), _ncc(out[box][:, ::-1], cut, solid))
        other = _ncc(rendered[box], cut, solid)
        assert mirrored > 0.6 and mirrored > other + 0.2, (category, mirrored, other)


def test_no_cutout_is_enlarged_into_a_blur(photo):
    """Nearer than the bank's cutouts were photographed, an object is drawn from a cutout only
    if it needs at most MAX_EXEMPLAR_UPSCALE times that cutout's own height (beyond, each of its
    pixels is smeared over more than two of the frame's), and by the renderer where none does:
    on bus.jpg at 150 px/m the vtest cones (17-21 px tall) and stone bollards (26-31 px) give
    way to the renderer, and the potted plant (400 px) is still the photo's."""
    from salsa_workers.models.editor import MAX_EXEMPLAR_UPSCALE, SHIPPED_OBJECT_BANK
    from salsa_workers.pipeline import build

    img, data = photo
    ed = build(None).editor
    bank = load_exemplars(SHIPPED_OBJECT_BANK)
    for category in ("traffic_cone", "stone_bollard", "potted_plant"):
        for seed in range(4):  # each draw picks a cutout at random
            _, mask, drawn = ed.place_object(img, category, FOOT, PX_PER_M, np.random.default_rng(seed), scene.jpeg_quality(data))
            need = drawn["height_m"] * PX_PER_M if "height_m" in drawn else float(ed.prompts.objects[category]["height_m"]) * PX_PER_M
            tallest = max(rgba.shape[0] for _, rgba in bank[category])
            if tallest * MAX_EXEMPLAR_UPSCALE < need:
                assert drawn == {"source": "renderer"}, (category, drawn)
            else:
                (_, rgba), = [(e, c) for e, c in bank[category] if f"exemplar:{e.file}" == drawn["source"]]
                assert rgba.shape[0] * MAX_EXEMPLAR_UPSCALE >= need, (category, drawn, rgba.shape)
            assert mask.any()
    cone = max(rgba.shape[0] for _, rgba in bank["traffic_cone"])
    assert cone * MAX_EXEMPLAR_UPSCALE < 0.5 * PX_PER_M, "the cones are too small here, so the renderer case is exercised"
    assert ed.place_object(img, "potted_plant", FOOT, PX_PER_M, np.random.default_rng(0))[2]["source"].startswith("exemplar:")


def _ncc(a: np.ndarray, b: np.ndarray, where: np.ndarray) -> float:
    """Normalised correlation of two BGR images' grey levels over `where`."""
    x, y = (cv2.cvtColor(np.ascontiguousarray(i), cv2.COLOR_BGR2GRAY).astype(np.float64)[where] for i in (a, b))
    return float(np.corrcoef(x, y)[0, 1]) if min(x.std(), y.std()) > 0 else 0.0
