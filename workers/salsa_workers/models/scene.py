"""What an object drawn into a frame has to match to look like part of it, estimated from the
frame itself: the light around the place (direction and strength), the sensor noise, the
blur at that place, and the JPEG quality the frame was saved at. The renderer and the exemplar
editor shade, shadow, blur, noise and compress an object with these (editor.py); the report
measures the result with estimators of its own (pipeline/src/report/detectability.rs)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

# The IJG (libjpeg) luminance quantisation table at quality 50, in natural (row-major) order.
_IJG_LUMA = np.array([
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56, 14, 17, 22, 29, 51, 87, 80, 62,
    18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92, 49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99,
], np.float64)


def _zigzag() -> list[int]:
    """Natural-order index of each zigzag position (the order DQT segments store tables in)."""
    order = sorted(((r, c) for r in range(8) for c in range(8)), key=lambda rc: (rc[0] + rc[1], rc[1] if (rc[0] + rc[1]) % 2 == 0 else rc[0]))
    return [r * 8 + c for r, c in order]


_ZIGZAG = _zigzag()


def jpeg_quality(data: bytes) -> int | None:
    """The IJG quality (1-100) a JPEG's luminance table was scaled from, or None when `data`
    is no JPEG or has no such table. Encoders other than libjpeg's scaling give the nearest
    IJG quality."""
    if len(data) < 4 or data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = int.from_bytes(data[i + 2:i + 4], "big")
        if marker == 0xDA or length < 2:  # start of scan: no table came before it
            return None
        if marker == 0xDB:
            j, end = i + 4, min(len(data), i + 2 + length)
            while j < end:
                precision, table = data[j] >> 4, data[j] & 0x0F
                size = 128 if precision else 64
                if j + 1 + size > end:
                    return None
                if table == 0:
                    raw = data[j + 1:j + 1 + size]
                    values = np.frombuffer(raw, ">u2" if precision else np.uint8).astype(np.float64)
                    natural = np.empty(64)
                    natural[_ZIGZAG] = values
                    scale = float(np.median(100.0 * natural / _IJG_LUMA))
                    q = (200.0 - scale) / 2.0 if scale <= 100.0 else 5000.0 / scale
                    return int(np.clip(round(q), 1, 100))
                j += 1 + size
        i += 2 + length
    return None


def grey(bgr: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(bgr), cv2.COLOR_BGR2GRAY) if bgr.ndim == 3 else bgr


def noise_sigma(g: np.ndarray, where: np.ndarray | None = None) -> float:
    """Immerkaer's estimate of the standard deviation of white noise (grey levels), over the
    flatter half of `where` (its pixels with the smaller gradients) so that texture edges do
    not count as noise."""
    g = g.astype(np.int32)
    if g.shape[0] < 3 or g.shape[1] < 3:
        return 0.0
    c = g[1:-1, 1:-1]
    lap = (g[:-2, :-2] + g[:-2, 2:] + g[2:, :-2] + g[2:, 2:]) - 2 * (g[:-2, 1:-1] + g[2:, 1:-1] + g[1:-1, :-2] + g[1:-1, 2:]) + 4 * c
    grad = np.abs(g[1:-1, 2:] - g[1:-1, :-2]) + np.abs(g[2:, 1:-1] - g[:-2, 1:-1])
    sel = np.ones(c.shape, bool) if where is None else where[1:-1, 1:-1].astype(bool)
    if not sel.any():
        return 0.0
    flat = sel & (grad <= np.median(grad[sel]))
    return float(math.sqrt(math.pi / 2) / 6.0 * np.abs(lap[flat]).mean())


def blur_effect(g: np.ndarray, where: np.ndarray | None = None) -> float:
    """Crete-Roffet's blur measure over `where`: 0 for a sharp region, towards 1 for a blurred
    one (how little a further 9-tap blur takes away from its neighbour differences). A region
    without any detail counts as blurred (1)."""
    g = g.astype(np.float64)
    sel = np.ones(g.shape, bool) if where is None else where.astype(bool)
    out = 0.0
    for axis in (0, 1):
        blurred = _box9(g, axis)
        d = np.abs(np.diff(g, axis=axis))
        db = np.abs(np.diff(blurred, axis=axis))
        s = sel[1:, :] & sel[:-1, :] if axis == 0 else sel[:, 1:] & sel[:, :-1]
        total = float(d[s].sum())
        if total <= 0:
            return 1.0
        out = max(out, (total - float(np.maximum(0.0, d - db)[s].sum())) / total)
    return out


def _box9(g: np.ndarray, axis: int) -> np.ndarray:
    """The mean of 9 neighbours along `axis` (zeros beyond the edge), from a cumulative sum:
    the same bits on every run, which OpenCV's vectorised float filters do not promise."""
    pad = [(0, 0), (0, 0)]
    pad[axis] = (5, 4)
    c = np.cumsum(np.pad(g, pad), axis=axis)
    n = g.shape[axis]
    hi = np.take(c, np.arange(9, n + 9), axis=axis)
    lo = np.take(c, np.arange(0, n), axis=axis)
    return (hi - lo) / 9.0


@dataclass(frozen=True)
class Light:
    """The light around a place in the frame. `direction`: the unit image-plane vector towards
    the light (x right, y down), from the mean brightness gradient there; `strength`: 0
    (overcast, shadowless) to 1 (hard sun), from the spread of the ground's brightness;
    `level`: the ground's brightness against mid-grey (shading multiplies by it)."""

    direction: tuple[float, float] = (-0.6, -0.8)
    strength: float = 0.5
    level: float = 1.0


def person_side_light(bgr: np.ndarray, mask: np.ndarray) -> float | None:
    """Which side a person standing in the frame is lit from: -1 left .. +1 right, from the
    brightness (CIELAB L) of the right half of each row of their mask against its left half,
    over the mean. A person is an upright round body where the object will stand, the best
    witness of the light there. None for a mask too small to tell."""
    bx, by, bw, bh = cv2.boundingRect(mask)
    if bw < 6 or bh < 12:
        return None
    lab_l = cv2.cvtColor(np.ascontiguousarray(bgr[by:by + bh, bx:bx + bw]), cv2.COLOR_BGR2LAB)[..., 0].astype(np.float64)
    m = mask[by:by + bh, bx:bx + bw] > 0
    diffs = []
    for row, inside in zip(lab_l, m):
        cols = np.nonzero(inside)[0]
        if len(cols) < 6:
            continue
        mid = (cols[0] + cols[-1]) / 2.0
        left, right = row[cols[cols < mid]], row[cols[cols > mid]]
        if len(left) and len(right):
            diffs.append(right.mean() - left.mean())
    if len(diffs) < 6:
        return None
    mean = max(float(lab_l[m].mean()), 1.0)
    return float(np.clip(np.median(diffs) / (0.25 * mean), -1.0, 1.0))


def estimate_light(bgr: np.ndarray, foot_uv: tuple[float, float], size_px: float, side: float | None = None) -> Light:
    """The light in a window around `foot_uv` about three objects of `size_px` across; its
    side from `side` (person_side_light of whoever stood there) when given, else from the
    window's mean brightness gradient."""
    h, w = bgr.shape[:2]
    u, v = foot_uv
    r = max(24.0, 1.5 * size_px)
    x0, x1, y0, y1 = int(max(0, u - r)), int(min(w, u + r)), int(max(0, v - 2 * r)), int(min(h, v + 0.5 * r))
    if x1 - x0 < 8 or y1 - y0 < 8:
        return Light()
    g = grey(bgr[y0:y1, x0:x1]).astype(np.float64)
    gy, gx = np.gradient(g)
    mag = float(np.hypot(gx, gy).sum())
    mean = np.array([gx.sum(), gy.sum()]) / max(mag, 1e-9)
    norm = float(np.hypot(*mean))
    direction = (float(mean[0] / norm), float(mean[1] / norm)) if norm > 0.005 else Light().direction
    if side is not None:
        direction = (side, -math.sqrt(max(0.0, 1.0 - side * side)))
    ground = grey(bgr[int(max(0, v - 0.25 * r)):int(min(h, v + 0.5 * r)), x0:x1]).astype(np.float64)
    ground = ground if ground.size else g
    p10, p90 = np.percentile(ground, [10, 90])
    strength = float(np.clip(1.0 - (p10 + 1.0) / (p90 + 1.0), 0.0, 1.0))
    level = float(np.clip((ground.mean() / 128.0) ** 0.5, 0.6, 1.3))
    return Light(direction, strength, level)
