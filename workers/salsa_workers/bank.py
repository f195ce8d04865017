"""The person bank of identity variants: real people cut from a video of a fixed camera (a
median background over the whole video, foreground masks by difference from it, and the
person-shaped blobs kept as (BGR crop, mask) pairs). The video is configured
(`[bank] path`, or $SALSA_PERSON_BANK); nothing here knows where a test's video lies."""

from __future__ import annotations

import functools
import os
from pathlib import Path

import cv2
import numpy as np

ENV = "SALSA_PERSON_BANK"


def configured_video(path: str | None) -> Path | None:
    """The bank's video: the configured path, else $SALSA_PERSON_BANK, else none."""
    p = path or os.environ.get(ENV)
    return Path(p) if p else None


def _read_frames(path: Path, step: int) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise FileNotFoundError(f"cannot open the pedestrian video {path} (the [bank] path of the worker config, or $SALSA_PERSON_BANK)")
    frames, i = [], 0
    while True:
        ok, f = cap.read()
        if not ok:
            break
        if i % step == 0:
            frames.append(f)
        i += 1
    cap.release()
    if not frames:
        raise ValueError(f"{path}: no frames could be decoded")
    return frames


@functools.lru_cache(maxsize=4)
def person_bank(video: Path, count: int = 12) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """``count`` distinct people as (crop BGR uint8, mask uint8 0/255), tallest first within
    each frame, spread over the video. Deterministic for a given video."""
    frames = _read_frames(video, step=3)
    bg = np.median(np.stack(frames[::4]), axis=0).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    found: list[tuple[np.ndarray, np.ndarray]] = []
    used_frames = set()
    # Walk the video in a fixed stride so people come from different moments.
    order = list(range(0, len(frames), 7)) + list(range(3, len(frames), 7))
    for fi in order:
        if len(found) >= count:
            break
        f = frames[fi]
        diff = cv2.absdiff(f, bg).astype(np.int16).sum(axis=2)
        fg = (diff > 60).astype(np.uint8) * 255
        fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, kernel)
        fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, kernel, iterations=2)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(fg)
        cands = []
        for lab in range(1, n):
            x, y, w, h, area = stats[lab]
            # A single upright person in vtest: 70-160 px tall, taller than wide, not cut
            # by the frame's edge, and filling a fair part of its box.
            if not (70 <= h <= 170 and 0.25 <= w / h <= 0.6 and area >= 0.45 * w * h):
                continue
            if x <= 1 or y <= 1 or x + w >= f.shape[1] - 1 or y + h >= f.shape[0] - 1:
                continue
            cands.append((h, x, y, w, lab))
        for h, x, y, w, lab in sorted(cands, reverse=True)[:1]:
            if fi in used_frames:
                continue
            used_frames.add(fi)
            crop = f[y : y + h, x : x + w].copy()
            mask = (labels[y : y + h, x : x + w] == lab).astype(np.uint8) * 255
            mask = cv2.erode(mask, np.ones((2, 2), np.uint8))
            found.append((crop, mask))
    if len(found) < count:
        raise ValueError(f"{video}: found only {len(found)} pedestrians, wanted {count}")
    return tuple(found)
