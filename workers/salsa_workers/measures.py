"""What verification and the report measure of an edit's pixels (SPEC.md, "Pairs"): which
pixels changed, the PSNR outside the edit, the edit's contrast against its surroundings
(saliency) and how visible its border is (the seam ratio)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from . import _codec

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
