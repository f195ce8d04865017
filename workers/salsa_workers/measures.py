"""What verification and the report measure of an edit's pixels (SPEC.md, "Pairs"): which
pixels changed, the PSNR outside the edit, the edit's contrast against its surroundings
(saliency), how visible its border is (the seam ratio), what of the frame's own structure
an image fill copies (cloned_structure) and whether it keeps to the surfaces beside the hole
(off_surface_share)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from . import _codec
from .models.editor import fill_source

PSNR_IDENTICAL = _codec.PSNR_IDENTICAL_DB  # dB reported when the pixels outside the mask are identical


def changed_pixels(original: np.ndarray, edited: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The absolute difference of two images and the pixels (0/255) where any channel differs:
    one pass of OpenCV over the frame, which both the PSNR and the person-only rule read (a
    numpy reduction over the channel axis costs ten times as much at 1280x720)."""
    diff = cv2.absdiff(original, edited)
    if diff.ndim == 2:
        return diff, cv2.threshold(diff, 0, 255, cv2.THRESH_BINARY)[1]
    channels = cv2.split(diff)
    changed = channels[0]
    for c in channels[1:]:
        changed = cv2.bitwise_or(changed, c)
    return diff, cv2.threshold(changed, 0, 255, cv2.THRESH_BINARY)[1]


def psnr_outside(original: np.ndarray, edited: np.ndarray, mask: np.ndarray, difference: tuple | None = None) -> float:
    """PSNR of `edited` against `original` over the pixels outside `mask`; `difference`:
    changed_pixels(original, edited) when already computed."""
    n = mask.size - cv2.countNonZero(mask)
    if n == 0:
        return PSNR_IDENTICAL
    diff, changed = difference if difference is not None else changed_pixels(original, edited)
    # Only the pixels that differ add to the error: the exact integer sum of their squares.
    outside = cv2.bitwise_and(changed, cv2.threshold(mask, 0, 255, cv2.THRESH_BINARY_INV)[1])
    d = diff[outside > 0].astype(np.int64)
    mse = float((d * d).sum()) / (n * (diff.shape[2] if diff.ndim == 3 else 1))
    return PSNR_IDENTICAL if mse == 0 else min(PSNR_IDENTICAL, 10 * math.log10(255.0 ** 2 / mse))


def saliency(bgr: np.ndarray, mask: np.ndarray, ring_px: int = 12) -> float:
    """Contrast of a region against its surroundings: CIELAB distance (delta E 1976) between
    the mean colour of the region and of a ring `ring_px` wide around it."""
    bx, by, bw, bh = cv2.boundingRect(mask)
    if bw == 0:
        return 0.0
    # Only the region and its ring matter: work on their bounding rectangle.
    H, W = mask.shape[:2]
    y0, y1 = max(0, by - ring_px - 1), min(H, by + bh + ring_px + 1)
    x0, x1 = max(0, bx - ring_px - 1), min(W, bx + bw + ring_px + 1)
    m = mask[y0:y1, x0:x1] > 0
    ring = cv2.dilate(m.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring_px + 1,) * 2)) > 0
    ring &= ~m
    if not ring.any():
        return 0.0
    lab = cv2.cvtColor(np.ascontiguousarray(bgr[y0:y1, x0:x1]), cv2.COLOR_BGR2LAB).astype(np.float64)
    lab[..., 0] *= 100.0 / 255.0
    lab[..., 1:] -= 128.0
    return float(np.linalg.norm(lab[m].mean(axis=0) - lab[ring].mean(axis=0)))


SEAM_BAND_PX = 2  # the boundary band: the mask's edge, this many pixels either side
SEAM_RING_PX = (4, 12)  # the image's own texture: a ring this far outside the mask


def seam_ratio(bgr: np.ndarray, mask: np.ndarray) -> float:
    """How visible an edit's border is (SPEC.md, "Pairs"): the mean grey-level gradient
    magnitude (Sobel) in a band along the edit mask's boundary, over the same in a ring just
    outside it (the image's own texture there). About 1: the border is as busy as its
    surroundings; well above 1: a seam. 0 when the pair changes nothing."""
    bx, by, bw, bh = cv2.boundingRect(mask)
    if bw == 0:
        return 0.0
    pad = SEAM_RING_PX[1] + 2
    H, W = mask.shape[:2]
    y0, y1, x0, x1 = max(0, by - pad), min(H, by + bh + pad), max(0, bx - pad), min(W, bx + bw + pad)
    m = (mask[y0:y1, x0:x1] > 0).astype(np.uint8)
    disc = lambda r: cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))  # noqa: E731
    band = (cv2.dilate(m, disc(SEAM_BAND_PX)) > 0) & ~(cv2.erode(m, disc(SEAM_BAND_PX)) > 0)
    ring = (cv2.dilate(m, disc(SEAM_RING_PX[1])) > 0) & ~(cv2.dilate(m, disc(SEAM_RING_PX[0])) > 0)
    if not band.any() or not ring.any():
        return 0.0
    # Integer Sobel and float64 after it: OpenCV's float32 SIMD paths round by the buffer's
    # alignment, which would make the same pair's figure differ between runs.
    grey = cv2.cvtColor(np.ascontiguousarray(bgr[y0:y1, x0:x1]), cv2.COLOR_BGR2GRAY)
    gx, gy = (cv2.Sobel(grey, cv2.CV_16S, dx, dy).astype(np.float64) for dx, dy in ((1, 0), (0, 1)))
    magnitude = np.hypot(gx, gy)
    return round(float(magnitude[band].mean() / max(float(magnitude[ring].mean()), 1.0)), 6)



# Cloned structure (`cloned_structure`). The image fill is looked at in tiles of CLONE_TILE_PX
# (at a scale where the fill's larger side is at most CLONE_WORK_PX, half size at most), every
# half tile; a tile whose grey levels vary (standard deviation at least CLONE_MIN_STD: the sky
# matches the sky anywhere) is a copy when it matches the frame where the fill may copy from,
# away from the hole, with a normalised correlation of at least CLONE_MATCH.
CLONE_TILE_PX = 12
CLONE_WORK_PX = 200
CLONE_MIN_STD = 10.0
CLONE_MATCH = 0.9
# A fill is refused when the copies from one place (one offset, within a pixel) are at least
# CLONE_MIN_TILES tiles and CLONE_MIN_SHARE of the fill's tiles, more than twice what the ring
# around the hole copies from one place by chance; their edges run one way (structure-tensor
# coherence at least CLONE_MIN_COHERENCE: text, logos, windows, posts; a copy of foliage or
# gravel has no direction and is not seen); and the copied piece is distinctive: it matches
# where it came from better by CLONE_MIN_DISTINCT than anywhere else (a piece of a paving
# joint matches a little further along the joint nearly as well, and a copy of it continues
# the paving).
CLONE_MIN_TILES = 4
CLONE_MIN_SHARE = 0.3
CLONE_MIN_COHERENCE = 0.6
CLONE_MIN_DISTINCT = 0.3


@dataclass(frozen=True)
class Clone:
    tiles: int  # textured tiles of the fill
    copied: int  # of them, the largest set copied from one place
    chance: int  # the same for the ring's tiles, copied by chance
    coherence: float  # of the copied set's edges: 0 no direction, 1 one direction
    distinct: float  # how much better the copied piece matches where it came from than anywhere else

    @property
    def refused(self) -> bool:
        return (self.copied >= CLONE_MIN_TILES and self.copied >= CLONE_MIN_SHARE * self.tiles and self.copied > 2 * self.chance
                and self.coherence >= CLONE_MIN_COHERENCE and self.distinct >= CLONE_MIN_DISTINCT)


def cloned_structure(image: np.ndarray, filled: np.ndarray, fill: np.ndarray) -> Clone:
    """How much of an image fill (`filled`'s pixels where `fill`, a uint8 mask, is set) copies
    one place of the original `image`, against what the ring just outside it copies by chance
    (see the constants above)."""
    if not fill.any():
        return Clone(0, 0, 0, 0.0, 0.0)
    x0, y0, x1, y1 = fill_source(image.shape, fill)
    _, _, fw, fh = cv2.boundingRect(fill)
    k = min(0.5, CLONE_WORK_PX / max(fw, fh))
    size = (max(1, int((x1 - x0) * k)), max(1, int((y1 - y0) * k)))

    def scaled(a: np.ndarray) -> np.ndarray:
        a = cv2.cvtColor(a[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY) if a.ndim == 3 else a[y0:y1, x0:x1]
        return cv2.resize(np.ascontiguousarray(a), size, interpolation=cv2.INTER_AREA)

    src, out, inside = scaled(image), scaled(filled), scaled(fill) > 127
    t = CLONE_TILE_PX
    H, W = src.shape
    if H <= 2 * t or W <= 2 * t or not inside.any():
        return Clone(0, 0, 0, 0.0, 0.0)
    # Positions whose window touches the hole would find the fill itself, or the person.
    touches = cv2.boxFilter(inside.astype(np.float32), -1, (t, t), normalize=False, anchor=(0, 0))[: H - t + 1, : W - t + 1] > 0
    ring = (cv2.dilate(inside.astype(np.uint8), np.ones((2 * t + 1, 2 * t + 1), np.uint8)) > 0) & ~inside
    found: list[list[tuple[int, int, int, int]]] = [[], []]
    tiles = 0
    step = t // 2
    for which, (where, pixels) in enumerate(((inside, out), (ring, src))):
        ys, xs = np.nonzero(where[: H - t + 1 : step, : W - t + 1 : step])
        for ty, tx in zip(ys * step, xs * step):
            tile = pixels[ty:ty + t, tx:tx + t]
            if where[ty:ty + t, tx:tx + t].mean() < 0.75 or float(tile.std()) < CLONE_MIN_STD:
                continue
            score = cv2.matchTemplate(src, tile, cv2.TM_CCOEFF_NORMED)
            score[touches] = -1.0
            if which == 1:  # not itself
                score[max(0, ty - t):ty + t + 1, max(0, tx - t):tx + t + 1] = -1.0
            _, best, _, at = cv2.minMaxLoc(score)
            tiles += which == 0
            if best >= CLONE_MATCH:
                found[which].append((ty, tx, at[1] - ty, at[0] - tx))

    def largest(copies: list[tuple[int, int, int, int]]) -> list[tuple[int, int, int, int]]:
        groups = [[c for c in copies if abs(c[2] - dy) <= 1 and abs(c[3] - dx) <= 1] for _, _, dy, dx in copies]
        return max(groups, key=len, default=[])

    block, chance = largest(found[0]), largest(found[1])
    coherence, distinct = 0.0, 0.0
    if block:
        # Pieces of three tiles square around each copied tile, against the frame: each
        # matches where it was copied from, and a piece of a paving joint nearly as well a
        # little further along the joint; a piece of a logo nowhere else.
        p = 3 * t
        near = cv2.boxFilter(inside.astype(np.float32), -1, (p, p), normalize=False, anchor=(0, 0))[: H - p + 1, : W - p + 1] > 0
        margins = []
        for ty, tx, _, _ in block:
            py, px = min(max(0, ty - t), H - p), min(max(0, tx - t), W - p)
            if py < 0 or px < 0:
                continue
            score = cv2.matchTemplate(src, np.ascontiguousarray(out[py:py + p, px:px + p]), cv2.TM_CCOEFF_NORMED)
            score[near] = -1.0
            _, best, _, at = cv2.minMaxLoc(score)
            score[max(0, at[1] - p // 2):at[1] + p // 2 + 1, max(0, at[0] - p // 2):at[0] + p // 2 + 1] = -1.0
            elsewhere = score[score > -1.0]
            margins.append(best - float(elsewhere.max()) if elsewhere.size else 0.0)
        distinct = float(np.percentile(margins, 80)) if margins else 0.0
        g = out.astype(np.float32)
        gx, gy = cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1)
        jxx, jyy, jxy = (cv2.GaussianBlur(np.multiply(u, v, dtype=np.float32), (0, 0), 3) for u, v in ((gx, gx), (gy, gy), (gx, gy)))
        where = np.zeros(out.shape, bool)
        for ty, tx, _, _ in block:
            where[ty:ty + t, tx:tx + t] = True
        a, b, c = jxx[where], jyy[where], jxy[where]
        coherence = float((np.sqrt((a - b) ** 2 + 4 * c * c) / (a + b + 1e-6)).mean())
    return Clone(tiles, len(block), len(chance), coherence, distinct)


# A removal's image fill keeps to the surface it continues (ground from ground, wall from wall,
# sky from sky): the hole's rows are looked at in SURFACE_BANDS bands (at least 2 rows each),
# and a band whose filled pixels' mean colour is more than SURFACE_MAX_LEVELS (the Euclidean
# distance of mean B, G, R) from that of the frame beside the hole in the same rows, on the
# nearer side (4 to 16 px left or right of the band's extent, outside the hole and other
# people, at least SURFACE_MIN_SIDE_PX pixels), is off its surface. A fill whose off bands hold
# more than MAX_OFF_SURFACE_SHARE of its pixels is refused (measured: a facade over bus.jpg's
# windscreen 0.74, a column of paving in the demo's sky 0.48; the fills that verify on the demo
# bag, KITTI and vtest, which a person believes, at most 0.28).
SURFACE_BANDS = 16
SURFACE_MAX_LEVELS = 40.0
SURFACE_MIN_SIDE_PX = 16
MAX_OFF_SURFACE_SHARE = 0.4


def off_surface_share(image: np.ndarray, filled: np.ndarray, hole: np.ndarray, fill: np.ndarray, others: np.ndarray | None = None) -> float:
    """The share of an image fill's pixels (`filled` where `fill`, a uint8 mask inside `hole`,
    is set) in bands of the hole's rows whose colour is unlike the frame's (`image`) beside
    the hole in the same rows on either side (see the constants above); `others`: pixels of
    other people (uint8), which are no surface the fill continues. 0 without a fill."""
    if not fill.any():
        return 0.0
    W = hole.shape[1]
    _, y, _, h = cv2.boundingRect(hole)
    band = max(2, h // SURFACE_BANDS)
    off = total = 0
    for top in range(y, y + h, band):
        rows = slice(top, min(y + h, top + band))
        in_hole, in_fill = hole[rows] > 0, fill[rows] > 0
        n = int(in_fill.sum())
        if n == 0:
            continue
        cols = np.nonzero(in_hole.any(axis=0))[0]
        sides = []
        for a, b in ((cols.min() - 16, cols.min() - 4), (cols.max() + 5, cols.max() + 17)):
            a, b = max(0, a), min(W, b)
            if b - a < 4:
                continue
            beside = ~in_hole[:, a:b]
            if others is not None:
                beside &= others[rows, a:b] == 0
            if int(beside.sum()) >= SURFACE_MIN_SIDE_PX:
                sides.append(image[rows, a:b][beside].astype(np.float64).mean(axis=0))
        if not sides:
            continue
        mean = filled[rows][in_fill].astype(np.float64).mean(axis=0)
        total += n
        if min(float(np.linalg.norm(mean - side)) for side in sides) > SURFACE_MAX_LEVELS:
            off += n
    return off / total if total else 0.0
