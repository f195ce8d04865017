"""python -m salsa_workers.detectability DATASET [--json OUT] [--grid OUT.png]: can anything
tell an edit from the recording? (issue 23, item 5)

For each pair that changes pixels, two crops of the same ring: the edited scene's and the
recording's (the pair's original frame, unedited). The ring is the band along the edit mask's
boundary, from RING_OUT px outside it to a few px inside: the fill and its seam, not the object
or person at the middle, which is meant to differ. Inside, the band is as deep as the
recording has background there: RING_IN px for removals (the hole is the person grown by at
least 8 px, SPEC.md "Pairs"), PERSON_EDGE_PX for person-only edits (their mask is the person's
grown by that: the halo where a seam would show). Outside the mask the edited crop takes the
recording's pixels (a pair's patch holds the worker's decoding of the frame's JPEG, which may
differ from the reader's by a level or two), so the two crops are the same pixels there and
whatever tells them apart lies in the band inside. An object pair's object is left out of its
ring: the object pairs of one frame that remove the same people share one removal, so the ring
runs along the hole they all fill, and the pixels where a pair differs from any of the others
(its object, its shadow), grown by OBJECT_MARGIN_PX, are not in it. A logistic
regression on texture and colour statistics of the band (gradient, Laplacian, noise, colour,
inside against outside the boundary) is cross-validated by frame: the frames fall into FOLDS
folds by a hash of the frame, and each fold's pairs are scored by the classifier fitted on the
others, so every pair is scored held out and no frame is on both sides of a fit. It reports
the held-out ROC AUC per pair kind and per object category, each with a 90% interval from
resampling the frames (a build has few frames, and the object pairs of one frame share one
removal, so the frame is the unit that varies): 0.5 means these statistics do not tell the
edits from the recording, 1.0 that they always do. The pairs it scores as most surely edited
are written as a grid (unedited crop, edited crop) for a person to look at.

The classifier is small on purpose: it is a floor, not a ceiling. An AUC near 0.5 says only
that these statistics cannot tell; an AUC well above it says that something can. For a removal
it also has a bias, measured against the true background of generated bags
(`bench/oracle_bench.py`): the recording's band lies a few pixels from the removed person, whose
blur and JPEG ringing reach into it, so even a fill that is exactly the background is told from
it (0.76 to 0.92 on generated bags; README, "Whether anything can tell").
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from . import _codec

RING_OUT = 6  # px outside the edit mask's boundary
RING_IN = 6  # px inside it, for removals
# An object's pixels grown by this much are left out of its pair's ring: the statistics' widest
# kernel (Sobel, 3x3) then sees none of them.
OBJECT_MARGIN_PX = 2
# A ring with fewer pixels than this on either side of the boundary is not scored.
MIN_RING_PX = 50
PERSON_ONLY = ("appearance/clothing", "contrast/low", "contrast/high")
FOLDS = 5  # the cross-validation's folds of frames
RESAMPLES = 200  # of the frames, for the AUC's interval


@dataclass
class Sample:
    pair_id: str
    kind: str
    variant: str
    category: str | None
    frame: tuple[str, int]
    edited: np.ndarray  # BGR, the whole scene
    unedited: np.ndarray  # BGR, the recording at the same place
    mask: np.ndarray  # 0/255, the edit mask
    # The boxes of the people the edit removes or changes: object pairs of one frame with the
    # same people share one removal.
    people: tuple = ()

    @property
    def depth(self) -> int:
        """How deep inside the mask's boundary the ring reaches."""
        return int(_codec.PERSON_EDGE_PX) if self.variant in PERSON_ONLY else RING_IN


def ring_masks(mask: np.ndarray, depth: int = RING_IN) -> tuple[np.ndarray, np.ndarray] | None:
    """The ring's inner part (inside the mask) and outer part (outside), as bool arrays of the
    mask's shape. None for an empty mask."""
    bx, by, bw, bh = cv2.boundingRect(mask)
    if bw == 0:
        return None
    m = (mask > 0).astype(np.uint8)
    inner = (m > 0) & ~(cv2.erode(m, _disc(depth), borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0)
    outer = (cv2.dilate(m, _disc(RING_OUT)) > 0) & (m == 0)
    return inner, outer


def shared_removals(samples: list[Sample]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """For each object pair (by position in `samples`) whose removal other object pairs of its
    frame share: the hole they all fill (the pixels every one of their masks holds) and where
    its object is (the pixels where its edited scene differs from any of the others', and its
    mask beyond the hole), both bool arrays of the frame's shape."""
    groups: dict[tuple, list[int]] = {}
    for k, s in enumerate(samples):
        if s.kind == "object" and s.people:
            groups.setdefault((s.frame, s.people), []).append(k)
    out = {}
    for ks in groups.values():
        if len(ks) < 2:
            continue
        masks = [samples[k].mask > 0 for k in ks]
        hole = np.logical_and.reduce(masks)
        # Only pixels inside a pair's mask can be its object: the group's scenes are compared
        # on the rectangle around their masks, each taken once.
        y0, y1, x0, x1 = _rect(np.logical_or.reduce(masks).astype(np.uint8))
        crops = [samples[k].edited[y0:y1, x0:x1].astype(np.int16) for k in ks]
        for i, (k, mask) in enumerate(zip(ks, masks)):
            differs = np.zeros(crops[i].shape[:2], bool)
            for j, other in enumerate(crops):
                if j != i:
                    differs |= np.abs(crops[i] - other).max(axis=2) > 0
            objects = mask & ~hole
            objects[y0:y1, x0:x1] |= differs
            out[k] = (hole, objects & mask)
    return out


def ring_of(s: Sample, shared: tuple[np.ndarray, np.ndarray] | None) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray] | None:
    """The crop's rectangle and the ring's inner and outer parts in it: along the mask's
    boundary, or for an object pair of a shared removal (`shared_removals`) along its hole's,
    its object's pixels grown by OBJECT_MARGIN_PX left out. None without MIN_RING_PX on either
    side."""
    rect = _rect(s.mask)
    y0, y1, x0, x1 = rect
    mask = np.ascontiguousarray(s.mask[y0:y1, x0:x1])
    if shared is None:
        rings = ring_masks(mask, s.depth)
    else:
        hole, objects = (np.ascontiguousarray(a[y0:y1, x0:x1]) for a in shared)
        rings = ring_masks(hole.astype(np.uint8) * 255, s.depth)
        if rings is not None:
            near = cv2.dilate(objects.astype(np.uint8), _disc(OBJECT_MARGIN_PX)) > 0
            rings = (rings[0] & ~near, rings[1] & ~near & (mask == 0))
    if rings is None or rings[0].sum() < MIN_RING_PX or rings[1].sum() < MIN_RING_PX:
        return None
    return rect, rings[0], rings[1]


def _disc(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _rect(mask: np.ndarray) -> tuple[int, int, int, int]:
    bx, by, bw, bh = cv2.boundingRect(mask)
    H, W = mask.shape[:2]
    p = RING_OUT + 2
    return max(0, by - p), min(H, by + bh + p), max(0, bx - p), min(W, bx + bw + p)


def _stats(bgr: np.ndarray, where: np.ndarray) -> np.ndarray:
    """Texture and colour statistics of the pixels `where` of a crop: mean gradient magnitude,
    its spread, mean absolute Laplacian, a noise level (the mean absolute diagonal Haar
    coefficient on 2x2 blocks), CIELAB means and spreads, and an 8-bin histogram of gradient
    orientations (weighted by magnitude, normalised)."""
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float64)
    gx, gy = cv2.Sobel(grey, cv2.CV_64F, 1, 0), cv2.Sobel(grey, cv2.CV_64F, 0, 1)
    mag = np.hypot(gx, gy)
    lap = np.abs(cv2.Laplacian(grey, cv2.CV_64F))
    h, w = grey.shape
    hh = np.zeros_like(grey)
    g = grey[: h // 2 * 2, : w // 2 * 2]
    d = np.abs(g[0::2, 0::2] - g[0::2, 1::2] - g[1::2, 0::2] + g[1::2, 1::2]) / 2.0
    hh[: h // 2 * 2, : w // 2 * 2] = np.repeat(np.repeat(d, 2, axis=0), 2, axis=1)
    lab = cv2.cvtColor(bgr, cv2.COLOR_BGR2LAB).astype(np.float64)
    sel = where
    if not sel.any():
        return np.zeros(18)
    ang = (np.arctan2(gy[sel], gx[sel]) % np.pi) / np.pi * 8
    hist = np.bincount(np.minimum(ang.astype(int), 7), weights=mag[sel], minlength=8)
    hist = hist / max(hist.sum(), 1e-9)
    l_ab = lab[sel]
    return np.concatenate([[mag[sel].mean(), mag[sel].std(), lap[sel].mean(), hh[sel].mean()], l_ab.mean(axis=0) / 10.0,
                           l_ab.std(axis=0), hist])


def features(crop: np.ndarray, inner: np.ndarray, outer: np.ndarray) -> np.ndarray:
    """The ring's statistics inside the boundary, outside it, and their log ratios and
    differences: what a fill or a seam would change."""
    crop = np.ascontiguousarray(crop)
    a, b = _stats(crop, inner), _stats(crop, outer)
    ratio = np.log((a[:4] + 1.0) / (b[:4] + 1.0))
    return np.concatenate([a, b, ratio, np.abs(a[4:10] - b[4:10])])


def fold_of(frame: tuple[str, int]) -> int:
    """The cross-validation fold of a frame (bag, index): a hash, so that it does not depend on
    which other frames the dataset holds."""
    digest = hashlib.blake2b(f"{frame[0]}#{frame[1]}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") % FOLDS


def roc_auc(positive: np.ndarray, negative: np.ndarray) -> float | None:
    """The probability that a positive scores above a negative (ties count half): the
    Mann-Whitney form of the ROC AUC. None without both."""
    if len(positive) == 0 or len(negative) == 0:
        return None
    scores = np.concatenate([positive, negative])
    order = scores.argsort(kind="mergesort")
    ranks = np.empty(len(scores))
    sorted_scores = scores[order]
    i = 0
    while i < len(scores):
        j = i
        while j + 1 < len(scores) and sorted_scores[j + 1] == sorted_scores[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2.0 + 1
        i = j + 1
    r = ranks[: len(positive)].sum()
    return float((r - len(positive) * (len(positive) + 1) / 2.0) / (len(positive) * len(negative)))


def fit_logistic(x: np.ndarray, y: np.ndarray, steps: int = 500, l2: float = 1e-2, lr: float = 0.5) -> tuple[np.ndarray, float]:
    """Weights and bias of an L2-regularised logistic regression by full-batch gradient
    descent from zero: deterministic. `x` should be standardised."""
    w, b = np.zeros(x.shape[1]), 0.0
    for _ in range(steps):
        p = 1.0 / (1.0 + np.exp(-(x @ w + b)))
        g = p - y
        w -= lr * (x.T @ g / len(y) + l2 * w)
        b -= lr * float(g.mean())
    return w, b


def detectability(samples: list[Sample]) -> dict:
    """The held-out ROC AUC per pair kind and object category with its interval over the
    frames, and the edits the classifier scores as most surely edited."""
    rows, feats, labels = [], [], []
    shared = shared_removals(samples)
    objects_left_out = 0
    for k, s in enumerate(samples):
        ring = ring_of(s, shared.get(k))
        if ring is None:
            continue
        objects_left_out += k in shared
        (y0, y1, x0, x1), inner, outer = ring
        unedited = s.unedited[y0:y1, x0:x1]
        edited = np.where(s.mask[y0:y1, x0:x1, None] > 0, s.edited[y0:y1, x0:x1], unedited)
        for f, label in ((features(edited, inner, outer), 1.0), (features(unedited, inner, outer), 0.0)):
            rows.append(s)
            feats.append(f)
            labels.append(label)
    if not rows:
        return {"pairs": 0, "held_out_pairs": 0, "folds": FOLDS, "objects_left_out": 0, "auc": {}, "auc_interval": {}, "easiest": []}
    x, y = np.array(feats), np.array(labels)
    fold = np.array([fold_of(s.frame) for s in rows])
    if len(set(fold.tolist())) < 2:  # every frame in one fold: folds of every other pair
        fold = np.array([(k // 2) % 2 for k in range(len(rows))])
    score = np.zeros(len(rows))
    for f in sorted(set(fold.tolist())):
        test = fold == f
        mean, std = x[~test].mean(axis=0), x[~test].std(axis=0) + 1e-9
        w, b = fit_logistic((x[~test] - mean) / std, y[~test])
        score[test] = ((x[test] - mean) / std) @ w + b
    groups: dict[str, list[int]] = {}
    for k, s in enumerate(rows):
        groups.setdefault(s.kind, []).append(k)
        if s.kind == "object" and s.category:
            groups.setdefault(f"object/{s.category}", []).append(k)
    groups["all"] = list(range(len(rows)))
    frames = sorted({s.frame for s in rows})
    position = {f: k for k, f in enumerate(frames)}
    frame_of = np.array([position[s.frame] for s in rows])
    rng = np.random.default_rng(0)
    draws = [rng.integers(0, len(frames), len(frames)) for _ in range(RESAMPLES)]
    auc, interval = {}, {}
    for name, ks in sorted(groups.items(), key=lambda g: (g[0] == "all", g[0])):
        ks_arr = np.array(ks)
        value = roc_auc(score[ks_arr][y[ks_arr] == 1], score[ks_arr][y[ks_arr] == 0])
        auc[name] = None if value is None else round(value, 4)
        # The group's rows of each frame, found once: a draw takes each drawn frame's rows as
        # often as the frame was drawn.
        in_frame = frame_of[ks_arr]
        by_frame = np.split(ks_arr[np.argsort(in_frame, kind="stable")], np.cumsum(np.bincount(in_frame, minlength=len(frames)))[:-1])
        resampled = []
        for draw in draws:
            picked = np.concatenate([by_frame[fr] for fr in draw])
            v = roc_auc(score[picked][y[picked] == 1], score[picked][y[picked] == 0]) if len(picked) else None
            if v is not None:
                resampled.append(v)
        interval[name] = None if value is None or not resampled else [round(float(q), 4) for q in np.percentile(resampled, [5, 95])]
    positives = sorted((k for k in range(len(rows)) if y[k] == 1), key=lambda k: (-score[k], rows[k].pair_id))
    return {"pairs": len(rows) // 2, "held_out_pairs": len(rows) // 2, "folds": FOLDS, "objects_left_out": objects_left_out, "auc": auc,
            "auc_interval": interval,
            "easiest": [{"pair_id": rows[k].pair_id, "kind": rows[k].kind, "category": rows[k].category, "score": round(float(score[k]), 4)}
                        for k in positives[:16]],
            "_rows": rows, "_positives": positives}


def grid(result: dict, out: Path, count: int = 8, height: int = 160) -> None:
    """The edits the classifier scores as most surely edited: per row, the unedited crop
    and the edited crop of the same rectangle, side by side."""
    tiles = []
    for k in result["_positives"][:count]:
        s = result["_rows"][k]
        y0, y1, x0, x1 = _rect(s.mask)
        pair = np.hstack([s.unedited[y0:y1, x0:x1], np.full((y1 - y0, 4, 3), 255, np.uint8), s.edited[y0:y1, x0:x1]])
        scale = height / pair.shape[0]
        tiles.append(cv2.resize(pair, (max(1, int(pair.shape[1] * scale)), height)))
    if not tiles:
        return
    width = max(t.shape[1] for t in tiles)
    canvas = np.vstack([cv2.copyMakeBorder(t, 2, 2, 0, width - t.shape[1], cv2.BORDER_CONSTANT, value=(255, 255, 255)) for t in tiles])
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), canvas)


def samples_of(path: Path, limit: int | None = None) -> list[Sample]:
    """The samples of a dataset's pairs that change pixels, in dataset order."""
    from .reader import open_dataset

    pairs = open_dataset(path).pairs()
    n = len(pairs) if limit is None else min(limit, len(pairs))
    out = []
    for start in range(0, n, 16):
        for p in pairs.batch(range(start, min(start + 16, n))):
            if not p["mask"].any() or p["meta"].get("contrast") == "original":
                continue
            out.append(Sample(p["pair_id"], p["kind"], p["meta"]["variant"], p["meta"].get("category") or None, (p["bag"], p["frame_index"]),
                              cv2.cvtColor(p["edited"], cv2.COLOR_RGB2BGR), cv2.cvtColor(p["original"], cv2.COLOR_RGB2BGR), p["mask"],
                              tuple(tuple(b) for b in p["meta"]["boxes"])))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m salsa_workers.detectability", description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--json", type=Path, help="write the result here as JSON")
    ap.add_argument("--grid", type=Path, help="write the easiest edits' crops here (PNG)")
    ap.add_argument("--limit", type=int, help="look at the first N pairs only")
    a = ap.parse_args(argv)
    try:
        result = detectability(samples_of(a.dataset, a.limit))
    except (OSError, ValueError) as e:
        print(f"{a.dataset}: {e}", file=sys.stderr)
        return 2
    if a.grid:
        grid(result, a.grid)
    public = {k: v for k, v in result.items() if not k.startswith("_")}
    text = json.dumps(public, indent=1)
    if a.json:
        a.json.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
