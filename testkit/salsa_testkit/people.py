"""The person bank the tests and the demo use: real pedestrians of ``vtest.avi`` (a fixed
camera over a plaza, ``../shared/data/vtest.avi`` or $SALSA_VTEST), cut by the workers' own
bank code. Real pixels, real people, so detectors see real pedestrians."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from salsa_workers import bank


def default_video() -> Path:
    """``../shared/data/vtest.avi`` beside the project's checkout (or ``$SALSA_VTEST``)."""
    env = os.environ.get("SALSA_VTEST")
    if env:
        return Path(env)
    root = Path(__file__).resolve().parents[2]
    return root.parent / "shared" / "data" / "vtest.avi"


def video_frames(path: Path | None = None, size: tuple[int, int] | None = None) -> list[np.ndarray]:
    """Every frame of a video (vtest.avi by default) as BGR, resized to `size` (width, height)
    when given."""
    import cv2

    cap = cv2.VideoCapture(str(path or default_video()))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            return frames
        frames.append(img if size is None else cv2.resize(img, size))


def person_bank(path: str | None = None, count: int = 12) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    return bank.person_bank(Path(path) if path else default_video(), count)
