"""python -m salsa_workers.detectability DATASET [--json OUT] [--grid OUT.png]: can anything
tell an edit from the recording? (issue 23, item 5)

For each pair that changes pixels, two crops of the same ring: the edited scene's and the
recording's (the pair's original frame, unedited). The ring is the band along the edit mask's
boundary, from RING_OUT px outside it to a few px inside: the fill and its seam, not the object
or person at the middle, which is meant to differ. Inside, the band is as deep as the
recording has background there: RING_IN px for removals (the hole is the person grown by at
least 8 px, SPEC.md "Pairs"), PERSON_EDGE_PX for person-only edits (their mask is the person's
grown by that: the halo where a seam would show). Outside the mask the two crops are the same
pixels by construction, so whatever tells them apart lies in the band inside. A logistic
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
that these statistics cannot tell; an AUC well above it says that something can.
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
    disc = lambda r: cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))  # noqa: E731
    m = (mask > 0).astype(np.uint8)
    inner = (m > 0) & ~(cv2.erode(m, disc(depth), borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0)
    outer = (cv2.dilate(m, disc(RING_OUT)) > 0) & (m == 0)
    return inner, outer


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


def features(image: np.ndarray, mask: np.ndarray, depth: int = RING_IN) -> np.ndarray | None:
    """The ring's statistics inside the boundary, outside it, and their log ratios and
    differences: what a fill or a seam would change."""
    y0, y1, x0, x1 = _rect(mask)
    m = np.ascontiguousarray(mask[y0:y1, x0:x1])
    rings = ring_masks(m, depth)
    if rings is None:
        return None
    crop = np.ascontiguousarray(image[y0:y1, x0:x1])
    inner, outer = rings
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
    for s in samples:
        fe, fu = features(s.edited, s.mask, s.depth), features(s.unedited, s.mask, s.depth)
        if fe is None or fu is None:
            continue
        for f, label in ((fe, 1.0), (fu, 0.0)):
            rows.append(s)
            feats.append(f)
            labels.append(label)
    if not rows:
        return {"pairs": 0, "held_out_pairs": 0, "folds": FOLDS, "auc": {}, "auc_interval": {}, "easiest": []}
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
    return {"pairs": len(rows) // 2, "held_out_pairs": len(rows) // 2, "folds": FOLDS, "auc": auc, "auc_interval": interval,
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
                              cv2.cvtColor(p["edited"], cv2.COLOR_RGB2BGR), cv2.cvtColor(p["original"], cv2.COLOR_RGB2BGR), p["mask"]))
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
