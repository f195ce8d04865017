"""Growing a mask, the operation every pair stage shares: the edit regions, the removal hole
and verification's margins are masks grown by a few pixels."""

from __future__ import annotations

import cv2
import numpy as np


def grow(m: np.ndarray, px: int) -> np.ndarray:
    """`m` (uint8, 255 inside) dilated by a disc of radius `px`."""
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    bx, by, bw, bh = cv2.boundingRect(m)
    if bw == 0:
        return m.copy()
    # Only the mask's rectangle grown by px can change: dilate that (the same pixels).
    H, W = m.shape[:2]
    y0, y1 = max(0, by - px), min(H, by + bh + px)
    x0, x1 = max(0, bx - px), min(W, bx + bw + px)
    out = np.zeros_like(m)
    out[y0:y1, x0:x1] = cv2.dilate(np.ascontiguousarray(m[y0:y1, x0:x1]), k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return out
