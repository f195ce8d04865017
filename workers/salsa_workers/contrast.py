"""Contrast variants of the most relevant person (SPEC.md, "Pairs"): their colours pulled
towards (low) or pushed away from (high) the mean of a 12 px ring around them, in CIELAB, on
their own pixels only, and the original (nothing changed) between the two."""

from __future__ import annotations

import cv2
import numpy as np

from .masks import grow
from .measures import saliency
from .person_edits import feathered

LEVELS = (("low", 0.45), ("original", 1.0), ("high", 1.7))


def contrast_pairs(image: np.ndarray, p: int, person, new_pair) -> list:
    out = []
    mask = person.mask
    bx, by, bw, bh = cv2.boundingRect(mask)
    H, W = mask.shape[:2]
    pad = 13  # the ring's radius, and a pixel
    y0, y1, x0, x1 = max(0, by - pad), min(H, by + bh + pad), max(0, bx - pad), min(W, bx + bw + pad)
    mr = np.ascontiguousarray(mask[y0:y1, x0:x1])
    m = mr > 0
    ring = cv2.dilate(mr, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (25, 25))) > 0
    ring &= ~m
    # The change is made on the mask grown by a pixel, which the feathering fades out.
    m = cv2.dilate(mr, np.ones((3, 3), np.uint8)) > 0
    lab = cv2.cvtColor(np.ascontiguousarray(image[y0:y1, x0:x1]), cv2.COLOR_BGR2LAB).astype(np.float32)
    ref = lab[ring].mean(axis=0) if ring.any() else lab[m].mean(axis=0) if m.any() else lab.reshape(-1, 3).mean(axis=0)
    for level, k in LEVELS:
        if level == "original":
            edited, em = image.copy(), np.zeros_like(mask)
        else:
            l2 = lab.copy()
            l2[m] = ref + k * (lab[m] - ref)
            changed = image.copy()
            changed[y0:y1, x0:x1][m] = cv2.cvtColor(np.clip(l2, 0, 255).astype(np.uint8), cv2.COLOR_LAB2BGR)[m]
            edited = feathered(image, changed, mask)
            em = grow(mask, 3)
        out.append(new_pair(f"contrast/{level}", "contrast", [p], edited, em, contrast=level,
                            saliency={"person": saliency(image, mask), "edited": saliency(edited, mask)}))
        out[-1].person_mask = mask
        if level != "original" and person.method == "box":
            out[-1].drop_reason = "no_person_mask"
    return out
