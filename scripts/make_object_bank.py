"""Cuts the embedded object bank (`workers/salsa_workers/object_bank/`) out of real photos whose
licence allows it, and writes its manifest with each cutout's source and licence.

    python scripts/make_object_bank.py --opencv-data DIR [--vtest ../shared/data/vtest.avi]

DIR is `examples/data` of Debian's `opencv-doc` 4.6.0 (`apt-get download opencv-doc`, then
`dpkg-deb -x`). The outlines are drawn by hand, once, on the source pixels (polygons in source
pixel coordinates, the object's ground contact at the bottom); the aloe, whose leaves no
polygon follows, by its colours and GrabCut. Rerunning gives the same files.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BANK = ROOT / "workers" / "salsa_workers" / "object_bank"

VTEST = ("OpenCV's sample video vtest.avi (Debian opencv-doc 4.6.0, examples/data/vtest.avi), "
         "the per-pixel median of every 20th of its 795 frames (no walker left)")
VTEST_LICENCE = "Apache-2.0 AND BSD-3-Clause (as Debian labels OpenCV's sample data)"
KITTI = ("KITTI object training frame 000000, left colour image (A. Geiger, P. Lenz, R. Urtasun, CVPR 2012), "
         "as mmdetection3d's tests/data/kitti stores it (tests/fixtures/kitti/000000.png)")
KITTI_LICENCE = "CC-BY-NC-SA-3.0"
NUSCENES = ("nuScenes sample image {} of scene log n015-2018-07-24-11-22-45+0800, Singapore (H. Caesar et al., CVPR 2020), "
            "as mmdetection3d's demo/data/nuscenes stores it (tests/fixtures/nuscenes/{})")
NUSCENES_LICENCE = "CC-BY-NC-SA-4.0"
ALOE = ("OpenCV's sample image aloeL.jpg (Debian opencv-doc 4.6.0, examples/data/aloeL.jpg; "
        "the left view of the Middlebury 2006 stereo scene 'Aloe')")

class Cutout(NamedTuple):
    name: str
    category: str
    source_key: str
    outline: list[tuple[float, float]]  # x, y in source pixels; empty: cut by colour (plant_alpha)
    height_m: float | None
    source: str
    licence: str


CUTOUTS = [
    Cutout("vtest_cone_a", "traffic_cone", "vtest", [(39, 174), (45.5, 174), (49.5, 191.5), (36.5, 191.5)], 0.5, VTEST, VTEST_LICENCE),
    Cutout("vtest_cone_b", "traffic_cone", "vtest", [(167, 187), (174, 187), (178.5, 205.5), (164, 205.5)], 0.5, VTEST, VTEST_LICENCE),
    Cutout("vtest_cone_c", "traffic_cone", "vtest", [(295.5, 186), (300.5, 186), (307.5, 207.5), (292, 207.5)], 0.5, VTEST, VTEST_LICENCE),
    Cutout("vtest_cone_d", "traffic_cone", "vtest", [(442, 178), (448, 178), (455, 199.5), (440, 199.5)], 0.5, VTEST, VTEST_LICENCE),
    Cutout("vtest_pyramid_a", "stone_bollard", "vtest", [(705, 209), (712, 209), (717, 235.5), (701.5, 235.5)], None, VTEST, VTEST_LICENCE),
    Cutout("vtest_pyramid_b", "stone_bollard", "vtest", [(752, 252), (758.5, 252), (767.5, 283.5), (745, 283.5)], None, VTEST, VTEST_LICENCE),
    Cutout("kitti_bin", "trash_can", "kitti", [(999, 276), (1021, 260), (1064, 260), (1064, 344), (1046, 344), (1046, 370), (1034.5, 370),
                                         (1034.5, 344), (1020, 340), (999, 337.5)], None, KITTI, KITTI_LICENCE),
    Cutout("opencv_aloe", "potted_plant", "aloe", [], 0.75, ALOE, VTEST_LICENCE),
    # A red pillar hydrant on a grass verge, its two outlets out to the sides: the outline bounds
    # it loosely, and within it the outlets' edge is drawn by redness (hydrant_alpha).
    Cutout("nuscenes_pillar_hydrant", "fire_hydrant", "front_right",
     [(1225, 549), (1262, 549), (1262, 561), (1256, 561), (1256, 603), (1240, 603), (1240, 561), (1225, 561)], None,
     NUSCENES.format("CAM_FRONT_RIGHT__1532402927620339.jpg", "cam_front_right.jpg"), NUSCENES_LICENCE),
]


def vtest_background(path: Path) -> np.ndarray:
    cap = cv2.VideoCapture(str(path))
    frames = []
    k = 0
    while True:
        ok, f = cap.read()
        if not ok:
            break
        if k % 20 == 0:
            frames.append(f)
        k += 1
    if not frames:
        raise FileNotFoundError(f"{path}: no frames (the vtest video)")
    return np.median(np.stack(frames), axis=0).astype(np.uint8)


def polygon_alpha(shape: tuple[int, int], outline: list[tuple[float, float]], supersample: int = 8) -> np.ndarray:
    """The outline's coverage of each pixel, 0-255: drawn at `supersample` times the size and
    averaged down, so a 15 px cone keeps a soft edge instead of a staircase."""
    h, w = shape
    big = np.zeros((h * supersample, w * supersample), np.uint8)
    pts = np.array([[(x + 0.5) * supersample, (y + 0.5) * supersample] for x, y in outline], np.int32)
    cv2.fillPoly(big, [pts], (255,), lineType=cv2.LINE_AA)
    return cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)


# The hydrant's column, whose shadowed lower half is browner than its outlets: it needs less
# red to count.
HYDRANT_COLUMN: list[tuple[float, float]] = [(1240, 560), (1256, 560), (1256, 602.5), (1240, 602.5)]


def hydrant_alpha(bgr: np.ndarray, outline: list[tuple[float, float]]) -> np.ndarray:
    """The red hydrant: a pixel inside the loose outline is hydrant as far as its red exceeds
    its green (grass and kerb have none to spare), ramped from 10 to 30 levels, and from 0 to
    12 in its column."""
    px = bgr.astype(np.float32)
    red = px[..., 2] - px[..., 1]
    outlets = polygon_alpha(bgr.shape[:2], outline) * np.clip((red - 10.0) / 20.0, 0.0, 1.0)
    column = polygon_alpha(bgr.shape[:2], HYDRANT_COLUMN) * np.clip(red / 12.0, 0.0, 1.0)
    return np.maximum(outlets, column).astype(np.uint8)


def plant_alpha(bgr: np.ndarray) -> np.ndarray:
    """The aloe and its pot against the patterned cloth behind it. Its leaves are more saturated
    greens than the cloth's printed leaves, its pot the one large terracotta patch: colour picks
    them, the largest connected piece is the plant, and GrabCut, seeded with that piece (sure
    inside its erosion, sure background beyond its dilation), moves the edge onto the leaves'."""
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    hue, sat, val = cv2.split(hsv)
    plant: np.ndarray = (((hue >= 30) & (hue <= 95) & (sat >= 70)) | ((hue <= 22) & (sat >= 90) & (val >= 80))).astype(np.uint8) * 255
    disc = lambda d: cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))  # noqa: E731
    plant = largest_piece(cv2.morphologyEx(plant, cv2.MORPH_OPEN, disc(9)))
    plant = cv2.morphologyEx(plant, cv2.MORPH_CLOSE, disc(15))
    # Holes (the pot's dark marks) are filled; the cloth between two leaves is not one.
    n, labels, stats, _ = cv2.connectedComponentsWithStats(cv2.bitwise_not(plant))
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] < 0.0004 * plant.size:
            plant[labels == k] = 255
    mask = np.full(plant.shape, cv2.GC_BGD, np.uint8)
    mask[cv2.dilate(plant, disc(21)) > 0] = cv2.GC_PR_BGD
    mask[plant > 0] = cv2.GC_PR_FGD
    mask[cv2.erode(plant, disc(11)) > 0] = cv2.GC_FGD
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)
    cv2.grabCut(bgr, mask, None, bgd, fgd, 4, cv2.GC_INIT_WITH_MASK)  # type: ignore[call-overload]  # the stubs want a rect even with a mask
    fg = largest_piece(np.where((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD), 255, 0).astype(np.uint8))
    return cv2.GaussianBlur(fg, (0, 0), 1.0)


def largest_piece(mask: np.ndarray) -> np.ndarray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask)
    if n <= 1:
        return mask
    return np.where(labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])), 255, 0).astype(np.uint8)


def cut(bgr: np.ndarray, alpha: np.ndarray, max_height: int = 400) -> np.ndarray:
    """The cutout, as RGBA, at most `max_height` tall: an object that matters to a robot is
    seldom drawn taller than that, and the bank ships inside the wheel."""
    ys, xs = np.nonzero(alpha > 8)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    rgba = np.dstack([bgr[y0:y1, x0:x1], alpha[y0:y1, x0:x1]])
    if rgba.shape[0] > max_height:
        rgba = cv2.resize(rgba, (round(rgba.shape[1] * max_height / rgba.shape[0]), max_height), interpolation=cv2.INTER_AREA)
    return rgba


def toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--opencv-data", type=Path, required=True, help="opencv-doc's examples/data folder")
    ap.add_argument("--vtest", type=Path, default=ROOT.parent / "shared" / "data" / "vtest.avi")
    ap.add_argument("--out", type=Path, default=BANK)
    a = ap.parse_args()
    sources: dict[str, np.ndarray | None] = {
        "vtest": vtest_background(a.vtest),
        "kitti": cv2.imread(str(ROOT / "tests" / "fixtures" / "kitti" / "000000.png")),
        "aloe": cv2.imread(str(a.opencv_data / "aloeL.jpg")),
        "front_right": cv2.imread(str(ROOT / "tests" / "fixtures" / "nuscenes" / "cam_front_right.jpg")),
    }
    images: dict[str, np.ndarray] = {}
    for k, im in sources.items():
        if im is None:
            raise FileNotFoundError(f"source image {k!r} not found")
        images[k] = im
    lines = ["# The embedded object bank: real objects cut from photos whose licence allows it.",
             "# Made by scripts/make_object_bank.py (outlines drawn by hand on the source pixels); see SPEC.md, \"Objects\".",
             ""]
    for name, category, key, outline, height, source, licence in CUTOUTS:
        im = images[key]
        if not outline:
            alpha = plant_alpha(im)
        elif category == "fire_hydrant":
            alpha = hydrant_alpha(im, outline)
        else:
            alpha = polygon_alpha(im.shape[:2], outline)
        rgba = cut(im, alpha)
        path = a.out / category / f"{name}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), rgba)
        if category == "fire_hydrant":
            xs, ys = [x for x, _ in outline], [y for _, y in outline]
            source = f"{source}; cut by its redness within x {min(xs):g}-{max(xs):g}, y {min(ys):g}-{max(ys):g}"
        elif outline:
            xs, ys = [x for x, _ in outline], [y for _, y in outline]
            source = f"{source}; cut along a hand-drawn outline within x {min(xs):g}-{max(xs):g}, y {min(ys):g}-{max(ys):g}"
        else:
            source = f"{source}; cut by its colours and GrabCut"
        lines += ["[[exemplar]]", f"file = {toml_str(f'{category}/{name}.png')}", f"category = {toml_str(category)}",
                  f"source = {toml_str(source)}", f"licence = {toml_str(licence)}"]
        if height is not None:
            lines.append(f"height_m = {height}")
        lines.append("")
        print(f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}: {rgba.shape[1]}x{rgba.shape[0]} px")
    (a.out / "manifest.toml").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
