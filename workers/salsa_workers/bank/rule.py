"""The bank rule (SPEC.md, "Pairs"): which of a dataset's people may stand in for others in
identity variants, how a bank person's look is compared with the person replaced, and how
far a cutout may be scaled. Pure functions over a frame and the worker's models; no I/O."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..boxes import inside_share

# A bank person stands in for someone at most this much taller than themselves: scaled up
# further, a cutout is blocky and its edges hard (SPEC.md, "Pairs").
MAX_UPSCALE = 1.25


# Bhattacharyya distance between hue-saturation histograms below which a bank person counts
# as the person replaced (the same clothes): 0 identical, 1 disjoint.
MIN_LOOK_DISTANCE = 0.3


def look_of(bgr: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """A person's colours: the normalised hue-saturation histogram (18 x 16 bins) inside their mask."""
    bx, by, bw, bh = cv2.boundingRect(mask)
    hsv = cv2.cvtColor(np.ascontiguousarray(bgr[by:by + bh, bx:bx + bw]), cv2.COLOR_BGR2HSV)
    hist = cv2.calcHist([hsv], [0, 1], np.ascontiguousarray(mask[by:by + bh, bx:bx + bw]), [18, 16], [0, 180, 0, 256])
    total = float(hist.sum())
    return hist / total if total > 0 else hist


def mask_height(mask: np.ndarray) -> int:
    """The rows a mask spans."""
    rows = np.nonzero(mask.any(axis=1))[0]
    return int(rows[-1] - rows[0] + 1) if len(rows) else 0


@dataclass(frozen=True)
class BankRule:
    """Which of a dataset's people may stand in for others (SPEC.md, "Pairs": the bank rule)."""

    min_score: float = 0.7
    min_height_px: int = 60
    edge_px: int = 4  # the box this far from every edge of the image
    min_fill: float = 0.3  # the mask's share of the box
    min_extent: float = 0.85  # the mask's height as a share of the box's: head to feet
    max_overlap: float = 0.05  # of the box's area, by any other detection's box


def candidates(generator, image: np.ndarray, rule: BankRule) -> list[tuple[tuple, np.ndarray, float]]:
    """The people of one frame that the rule admits, as (box, mask, score): high-score, whole
    (off every edge), unoccluded (no other detection over their box), feet visible (the pose
    model's foot landmarks inside the image), and a mask that fills enough of the box and
    spans most of its height."""
    h, w = image.shape[:2]
    dets = generator.detector.detect(image)
    out = []
    for i, d in enumerate(dets):
        x0, y0, x1, y1 = d.box
        if d.score < rule.min_score or y1 - y0 < rule.min_height_px:
            continue
        if x0 < rule.edge_px or y0 < rule.edge_px or x1 > w - rule.edge_px or y1 > h - rule.edge_px:
            continue
        if max((inside_share(d.box, o.box) for j, o in enumerate(dets) if j != i), default=0.0) > rule.max_overlap:
            continue
        person = generator.segmenter.segment(image, d.box)
        feet = [f for f in (person.feet or ()) if f[2] >= 0.5 and 0 <= f[0] < w and 0 <= f[1] < h]
        if person.method != "pose" or not feet:
            continue
        if cv2.countNonZero(person.mask) < rule.min_fill * (x1 - x0) * (y1 - y0):
            continue
        if mask_height(person.mask) < rule.min_extent * (y1 - y0):
            continue
        out.append((tuple(float(v) for v in d.box), person.mask, float(d.score)))
    return out
