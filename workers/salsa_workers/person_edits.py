"""Edits of a person's own pixels (SPEC.md, "Pairs"): garments found by colour and recoloured
as dyed cloth, an edit faded in across the mask's edge, and a person pasted at another's place
and height."""

from __future__ import annotations

import cv2
import numpy as np

# The scale below which a garment's lightness is noise, not shading (pixels).
SHADING_SIGMA_PX = 2.0


def recolour(bgr: np.ndarray, region: np.ndarray, rgb: tuple) -> np.ndarray:
    if not region.any():
        return bgr.copy()
    bx, by, bw, bh = cv2.boundingRect(region.astype(np.uint8))
    r = region[by:by + bh, bx:bx + bw]
    lab = cv2.cvtColor(np.ascontiguousarray(bgr[by:by + bh, bx:bx + bw]), cv2.COLOR_BGR2LAB).astype(np.float32)
    target = cv2.cvtColor(np.array([[rgb[::-1]]], np.uint8), cv2.COLOR_BGR2LAB).astype(np.float32)[0, 0]
    sel = lab[r]
    # A dyed garment, not a painted one: its lightness moves halfway to the colour's (a black
    # coat becomes a dark red one, not a flat bright one) with its shading scaled alike, and
    # the colour's chroma shrinks with the lightness, as a dark fabric's does. Only the
    # shading (folds, light across the body: the lightness blurred within the garment) is
    # scaled; the pixel-scale rest is the camera's noise and JPEG's blocks, which a lighter
    # cloth does not have more of, and which scaled 2.5 times turned a black coat dyed green
    # into green speckles.
    l = sel[:, 0]
    mean_l = float(l.mean())
    new_l = mean_l + 0.5 * (float(target[0]) - mean_l)
    shading = float(np.clip((new_l + 10.0) / (mean_l + 10.0), 0.5, 2.5))
    inside = r.astype(np.float32)
    weight = cv2.GaussianBlur(inside, (0, 0), SHADING_SIGMA_PX)
    smooth = cv2.GaussianBlur(lab[..., 0] * inside, (0, 0), SHADING_SIGMA_PX) / np.maximum(weight, 1e-3)
    base = smooth[r]
    sel[:, 0] = np.clip(new_l + shading * (base - mean_l) + (l - base), 0, 255)
    chroma = min(1.0, new_l / max(float(target[0]), 1.0))
    # Each pixel keeps its saturation relative to the garment's: the blur at the garment's
    # edge, less saturated than the cloth, stays so in the new colour (an offset from the mean
    # would turn it the new colour's complement: a red coat dyed grey got a cyan rim).
    ab = sel[:, 1:] - 128.0
    mean_chroma = float(np.linalg.norm(ab.mean(axis=0)))
    relative = np.clip(np.linalg.norm(ab, axis=1) / mean_chroma, 0.0, 1.5)[:, None] if mean_chroma >= 10.0 else 1.0
    sel[:, 1:] = 128.0 + chroma * (target[1:] - 128.0) * relative
    lab[r] = sel
    out = bgr.copy()
    out[by:by + bh, bx:bx + bw][r] = cv2.cvtColor(np.clip(lab, 0, 255).astype(np.uint8), cv2.COLOR_LAB2BGR)[r]
    return out


GARMENT_MAX_DISTANCE = 20.0  # 8-bit CIELAB units from a garment's colour
# In finding a garment, lightness counts this much of chroma: one cloth in light and in shade
# is one garment.
GARMENT_LIGHTNESS_WEIGHT = 0.25
# A hole of the person's pixels inside a garment, at most this share of it, is the garment.
GARMENT_HOLE_SHARE = 0.05
# ... and its colour (weighted as above) at most this far from the garment's: a fold's shadow
# or a highlight differs from the cloth mostly in lightness, which counts a quarter.
GARMENT_HOLE_DISTANCE = 2 * GARMENT_MAX_DISTANCE


def lab_distance(bgr: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The CIELAB distance between the mean colours of two regions (bool masks) of `bgr`."""
    x, y, w, h = cv2.boundingRect((a | b).astype(np.uint8))
    lab = cv2.cvtColor(np.ascontiguousarray(bgr[y:y + h, x:x + w]), cv2.COLOR_BGR2LAB).astype(np.float32)
    ra, rb = a[y:y + h, x:x + w], b[y:y + h, x:x + w]
    return float(np.linalg.norm(lab[ra].mean(axis=0) - lab[rb].mean(axis=0)))


def with_fringe(bgr: np.ndarray, garment: np.ndarray, allowed: np.ndarray, px: int = 2) -> np.ndarray:
    """`garment` (bool) and the pixels within `px` of it, inside `allowed`, whose CIELAB colour
    is within twice GARMENT_MAX_DISTANCE of the garment's mean."""
    if not garment.any():
        return garment.copy()
    bx, by, bw, bh = cv2.boundingRect(garment.astype(np.uint8))
    H, W = garment.shape[:2]
    y0, y1, x0, x1 = max(0, by - px), min(H, by + bh + px), max(0, bx - px), min(W, bx + bw + px)
    g = garment[y0:y1, x0:x1]
    lab = cv2.cvtColor(np.ascontiguousarray(bgr[y0:y1, x0:x1]), cv2.COLOR_BGR2LAB).astype(np.float32)
    near = cv2.dilate(g.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1,) * 2)) > 0
    close = np.linalg.norm(lab - lab[g].mean(axis=0), axis=2) <= 2 * GARMENT_MAX_DISTANCE
    out = garment.copy()
    out[y0:y1, x0:x1] |= near & close & allowed[y0:y1, x0:x1]
    return out


def garment(bgr: np.ndarray, mask: np.ndarray, sample_rows: tuple, reach_rows: tuple, clusters: int = 3) -> np.ndarray:
    """A garment's pixels (bool, full size): the person's pixels (`mask`) in `reach_rows`
    whose CIELAB colour (lightness weighted by GARMENT_LIGHTNESS_WEIGHT) is nearest the
    dominant one of `sample_rows` (k-means with `clusters` colours there) and within
    GARMENT_MAX_DISTANCE of it, connected to that dominant region, without specks, and with
    the small holes of the person's pixels inside it."""
    H, W = mask.shape[:2]
    out = np.zeros((H, W), bool)
    ry0, ry1 = max(0, int(reach_rows[0])), min(H, int(np.ceil(reach_rows[1])))
    sy0, sy1 = max(ry0, int(sample_rows[0])), min(ry1, int(np.ceil(sample_rows[1])))
    bx, _, bw, _ = cv2.boundingRect(mask)
    if bw == 0 or sy1 <= sy0:
        return out
    region = mask[ry0:ry1, bx:bx + bw] > 0
    lab = cv2.cvtColor(np.ascontiguousarray(bgr[ry0:ry1, bx:bx + bw]), cv2.COLOR_BGR2LAB).astype(np.float32)
    lab[..., 0] *= GARMENT_LIGHTNESS_WEIGHT
    sample = region.copy()
    sample[: sy0 - ry0] = False
    sample[sy1 - ry0:] = False
    pts = lab[sample]
    if len(pts) < 4 * clusters:
        return out
    # Fixed seed: kmeans draws from OpenCV's global RNG.
    cv2.setRNGSeed(0)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
    _, labels, centres = cv2.kmeans(pts, clusters, np.zeros((len(pts), 1), np.int32), criteria, 2, cv2.KMEANS_PP_CENTERS)
    dominant = int(np.bincount(labels.ravel(), minlength=clusters).argmax())
    distances = np.stack([np.linalg.norm(lab - c, axis=2) for c in centres])
    nearest = (distances.argmin(axis=0) == dominant) & (distances[dominant] <= GARMENT_MAX_DISTANCE) & region
    clean = cv2.morphologyEx(nearest.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, comp, stats, _ = cv2.connectedComponentsWithStats(clean)
    seeds = np.unique(comp[sample & (clean > 0)])
    keep = np.isin(comp, [k for k in seeds if k != 0 and stats[k, cv2.CC_STAT_AREA] >= 0.05 * len(pts)])
    # Holes of the person's own pixels inside the garment (a fold's shadow, a highlight, a
    # button) are the garment too: left out, they stay as spots of the old colour. A hole of
    # another colour is not: a hand resting on a coat is skin, and dyed with it, a red hand.
    cloth = lab[keep].mean(axis=0) if keep.any() else None
    n, comp, stats, _ = cv2.connectedComponentsWithStats((region & ~keep).astype(np.uint8), connectivity=4)
    for k in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[k])
        if area > GARMENT_HOLE_SHARE * int(keep.sum()):
            continue
        y0, y1, x0, x1 = max(0, y - 1), y + h + 1, max(0, x - 1), x + w + 1
        piece = comp[y0:y1, x0:x1] == k
        if cloth is None or np.linalg.norm(lab[y0:y1, x0:x1][piece].mean(axis=0) - cloth) > GARMENT_HOLE_DISTANCE:
            continue
        surround = cv2.dilate(piece.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~piece
        if keep[y0:y1, x0:x1][surround].mean() >= 0.8:
            keep[y0:y1, x0:x1] |= piece
    out[ry0:ry1, bx:bx + bw] = keep
    return out


def split_at_hem(bgr: np.ndarray, person: np.ndarray, upper: np.ndarray, legs: np.ndarray, core_end_row: float) -> tuple[np.ndarray, np.ndarray]:
    """Where an upper garment's reach runs into the legs below it, the hem: the upper
    garment's pixels above `core_end_row` and the `legs` pixels are flooded towards each other
    over the image's edges (a watershed), and the upper garment keeps what its side reached.
    Colour alone cannot place a hem: trousers in a coat's shadow have nearly the coat's colour,
    and were dyed with it, the dye ending in a straight line across them. Returns the upper
    garment without them, and them (the legs' part of the old upper garment)."""
    ys, xs = np.nonzero(upper | legs)
    if len(ys) == 0 or not legs.any():
        return upper, np.zeros_like(upper)
    H, W = upper.shape
    y0, y1, x0, x1 = max(0, ys.min() - 2), min(H, ys.max() + 3), max(0, xs.min() - 2), min(W, xs.max() + 3)
    u, g = upper[y0:y1, x0:x1], legs[y0:y1, x0:x1]
    markers = np.full(u.shape, 3, np.int32)  # neither: the background, and the person's other parts
    markers[u | g] = 0
    core = u.copy()
    core[max(0, int(core_end_row) - y0):] = False
    markers[core] = 1
    markers[g] = 2
    side = cv2.watershed(cv2.GaussianBlur(np.ascontiguousarray(bgr[y0:y1, x0:x1]), (0, 0), 1.0), markers)
    kept, below = upper.copy(), np.zeros_like(upper)
    moved = u & (side != 1)
    kept[y0:y1, x0:x1] &= ~moved
    below[y0:y1, x0:x1] = moved & (side == 2) & (person[y0:y1, x0:x1] > 0)
    return kept, below


def garments(bgr: np.ndarray, mask: np.ndarray, box: tuple) -> tuple[np.ndarray, np.ndarray]:
    """A person's upper garment and trousers (bool, full size), not bands of the body: the
    upper garment is the torso's dominant colour down to mid-thigh (a coat's hem), the
    trousers the legs' dominant colour below it; face, hands, shirt and shoes keep theirs.

    A hem shows only where the coat's colour is not the trousers': a dark jacket over dark
    trousers ends at the waist, or the recolouring would cut across the trousers. Where the
    colours differ, the trousers in the coat's shadow still have nearly the coat's colour, so
    the hem is placed where the image's edge is (split_at_hem) and they go with the trousers."""
    x0, y0, x1, y1 = box
    h = y1 - y0
    upper = garment(bgr, mask, (y0 + 0.18 * h, y0 + 0.5 * h), (y0 + 0.12 * h, y0 + 0.72 * h))
    legs_only = garment(bgr, mask, (y0 + 0.72 * h, y0 + 0.88 * h), (y0 + 0.72 * h, y0 + 0.95 * h))
    in_shadow = np.zeros_like(upper)
    if upper.any() and legs_only.any() and lab_distance(bgr, upper, legs_only) <= GARMENT_MAX_DISTANCE:
        upper = garment(bgr, mask, (y0 + 0.18 * h, y0 + 0.5 * h), (y0 + 0.12 * h, y0 + 0.52 * h))
    elif upper.any() and legs_only.any():
        upper, in_shadow = split_at_hem(bgr, mask, upper, legs_only, y0 + 0.62 * h)
    lower = garment(bgr, mask & ~(upper * 255).astype(np.uint8), (y0 + 0.62 * h, y0 + 0.88 * h), (y0 + 0.45 * h, y0 + 0.95 * h))
    return upper, lower | in_shadow


def dye(bgr: np.ndarray, garment: np.ndarray, rgb: tuple, allowed: np.ndarray, px: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """`garment` (bool) recoloured `rgb` (`recolour`), and its rim: the pixels within `px` of
    it, inside `allowed`, that mix the garment with what lies beyond `allowed` (an edge's blur,
    which no mask follows). Each rim pixel is read as a mix of the garment's mean colour and
    the mean of the nearby pixels beyond (its share of the garment where its colour lies
    between the two) and made the same mix of the new colour and that background, within the
    range of the two. Left as they were, they outline the new colour in the old one. Returns
    the image and the pixels it changed (bool)."""
    out = recolour(bgr, garment, rgb)
    changed = garment.copy()
    if not garment.any():
        return out, changed
    H, W = garment.shape[:2]
    bx, by, bw, bh = cv2.boundingRect(garment.astype(np.uint8))
    pad = px + 6
    y0, y1, x0, x1 = max(0, by - pad), min(H, by + bh + pad), max(0, bx - pad), min(W, bx + bw + pad)
    g = garment[y0:y1, x0:x1]
    o = bgr[y0:y1, x0:x1].astype(np.float32)
    beyond = (~allowed[y0:y1, x0:x1]).astype(np.float32)
    weight = cv2.blur(beyond, (11, 11))
    back = cv2.blur(o * beyond[..., None], (11, 11)) / np.maximum(weight, 1e-3)[..., None]
    old, new = o[g].mean(axis=0), out[y0:y1, x0:x1][g].astype(np.float32).mean(axis=0)
    span = old[None, None, :] - back
    near = cv2.dilate(g.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1,) * 2)) > 0
    edge = near & ~g & allowed[y0:y1, x0:x1] & (weight > 0.05) & (np.linalg.norm(span, axis=2) >= GARMENT_MAX_DISTANCE)
    share = np.clip(((o - back) * span).sum(axis=2) / np.maximum((span * span).sum(axis=2), 1.0), 0.0, 1.0)
    mixed = o + share[..., None] * (new - old)[None, None, :]
    lo, hi = np.minimum(back, new[None, None, :]), np.maximum(back, new[None, None, :])
    mixed = np.clip(np.clip(mixed, lo, hi), 0, 255).round().astype(np.uint8)
    out[y0:y1, x0:x1][edge] = mixed[edge]
    changed[y0:y1, x0:x1] |= edge
    return out, changed


FEATHER_SIGMA_PX = 1.0  # the width of a person-only edit's fade at the mask's edge


def feathered(original: np.ndarray, changed: np.ndarray, region: np.ndarray) -> np.ndarray:
    """`changed` inside `region` (0/255) fading into `original` across the region's edge: a
    Gaussian of FEATHER_SIGMA_PX over the region, so the edit has no hard outline of its own.
    Just outside the region the fade still reaches: where `changed` holds the edit there too
    (the contrast variants make it on the region grown by a pixel) the edge softens outward as
    well; nothing beyond the region grown by 3 px (the Gaussian's support) changes."""
    bx, by, bw, bh = cv2.boundingRect(region)
    if bw == 0:
        return original.copy()
    H, W = region.shape[:2]
    y0, y1, x0, x1 = max(0, by - 3), min(H, by + bh + 3), max(0, bx - 3), min(W, bx + bw + 3)
    alpha = cv2.GaussianBlur((region[y0:y1, x0:x1] > 0).astype(np.float64), (7, 7), FEATHER_SIGMA_PX, borderType=cv2.BORDER_CONSTANT)
    o = original[y0:y1, x0:x1].astype(np.float64)
    c = changed[y0:y1, x0:x1].astype(np.float64)
    out = original.copy()
    out[y0:y1, x0:x1] = np.clip(np.rint(o + alpha[..., None] * (c - o)), 0, 255).astype(np.uint8)
    return out


def paste_person(base, source, source_mask, box, flip: bool, source_box=None):
    """Pastes the person of `source`/`source_mask` (a full frame, or a crop when source_box is
    None and the mask spans it) so that it stands at `box`'s bottom centre with its height."""
    ys, xs = np.nonzero(source_mask)
    if len(xs) == 0:
        return base.copy(), np.zeros(base.shape[:2], np.uint8)
    sx0, sx1, sy0, sy1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    crop = source[sy0:sy1, sx0:sx1]
    cm = source_mask[sy0:sy1, sx0:sx1]
    if flip:
        crop, cm = crop[:, ::-1], cm[:, ::-1]
    x0, y0, x1, y1 = box
    th = max(2, int(round(y1 - y0)))
    tw = max(2, int(round(crop.shape[1] * th / crop.shape[0])))
    crop = cv2.resize(np.ascontiguousarray(crop), (tw, th), interpolation=cv2.INTER_AREA if th < crop.shape[0] else cv2.INTER_LINEAR)
    cm = cv2.resize(np.ascontiguousarray(cm), (tw, th), interpolation=cv2.INTER_NEAREST)
    px0 = int(round((x0 + x1) / 2 - tw / 2))
    py0 = int(round(y1 - th))
    H, W = base.shape[:2]
    ix0, iy0, ix1, iy1 = max(0, px0), max(0, py0), min(W, px0 + tw), min(H, py0 + th)
    out = base.copy()
    mask = np.zeros((H, W), np.uint8)
    if ix1 > ix0 and iy1 > iy0:
        sub = cm[iy0 - py0 : iy1 - py0, ix0 - px0 : ix1 - px0] > 0
        out[iy0:iy1, ix0:ix1][sub] = crop[iy0 - py0 : iy1 - py0, ix0 - px0 : ix1 - px0][sub]
        mask[iy0:iy1, ix0:ix1][sub] = 255
    return out, mask
