"""One small interface per stage: what the pair generator needs of a detector, a segmenter
and an editor. Each backend (embedded CPU or production) provides one of them."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class Detector(Protocol):
    name: str
    version: str

    def detect(self, bgr: np.ndarray, min_score: float | None = None) -> list[Any]: ...

    # The detections `detect` would make near `box` (verification looks only there), at
    # most as costly as `detect`.
    def detect_around(self, bgr: np.ndarray, box: Any, min_score: float | None = None) -> list[Any]: ...

    # The people one cheap look at the whole image finds: a nearby frame's, which removal
    # only keeps out of what it copies (the nearby frames' agreement catches those it misses).
    def detect_quick(self, bgr: np.ndarray) -> list[Any]: ...


class Segmenter(Protocol):
    name: str
    version: str

    def segment(self, bgr: np.ndarray, box: Any) -> Any: ...


class Editor(Protocol):
    name: str
    version: str

    # `exclude`: pixels the fill must not copy from (the frame's other people).
    def remove(self, bgr: np.ndarray, mask: np.ndarray, seed: int, exclude: np.ndarray | None = None) -> np.ndarray: ...

    # (image, object mask 0/255, a dict saying what was drawn: at least its "source").
    def place_object(self, bgr: np.ndarray, category: str, foot_uv: tuple[float, float], px_per_m: float, rng: np.random.Generator,
                     jpeg_quality: int | None = None, light_side: float | None = None) -> Any: ...


class Judge(Protocol):
    """A second opinion in verification: is there a person at `box`? (models/judge.py)"""

    name: str
    version: str

    def judge(self, bgr: np.ndarray, box: Any) -> Any: ...
