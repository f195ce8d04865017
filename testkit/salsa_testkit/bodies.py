"""Pedestrians as a 2D LiDAR scan sees them: walking bodies (torso, legs mid-stride, swinging
arms; a child; two people abreast) as upright circles, and the returns of a spinning sensor
that meets the nearest of them along each firing azimuth. Dimensions from anthropometry (an
adult's shoulders about 0.5 m wide, a step 0.6 to 0.8 m), as dataset_schema/SPEC.md's
"Relevance" cites them; for tests and benchmarks of the workers' LiDAR placement."""

from __future__ import annotations

import math

import numpy as np


def body_points(sensor, parts, resolution_deg: float = 0.2) -> np.ndarray:
    """What a spinning LiDAR at `sensor` (x, y) sees of upright circles (x, y, radius): for each
    firing azimuth (every `resolution_deg`), the nearest circle it meets, so near parts hide
    far ones as on a real body."""
    ox, oy = sensor[0], sensor[1]
    bearings = [math.atan2(y - oy, x - ox) for x, y, _ in parts]
    lo, hi = min(bearings) - 0.2, max(bearings) + 0.2
    out = []
    for az in np.arange(lo, hi, math.radians(resolution_deg)):
        d = np.array([math.cos(az), math.sin(az)])
        best = math.inf
        for x, y, r in parts:
            c = np.array([x - ox, y - oy])
            t = float(c @ d)
            miss = float(np.hypot(*(c - t * d)))
            if miss < r and t > 0:
                best = min(best, t - math.sqrt(r * r - miss * miss))
        if best < math.inf:
            out.append((ox + best * d[0], oy + best * d[1]))
    return np.array(out)


def walker(x: float, y: float, heading: float, stride: float = 1.1, arms: float = 0.8, child: bool = False, bag: bool = False):
    """Circles of a walking body at (x, y) facing `heading`: torso, two legs `stride` apart
    feet to feet along the heading, two arms swinging the other way, `arms` apart; with `bag`,
    a shoulder bag or shopping bag (0.3 m across) hanging at the right hand."""
    s = 0.6 if child else 1.0
    f, l = np.array([math.cos(heading), math.sin(heading)]), np.array([-math.sin(heading), math.cos(heading)])
    c = np.array([x, y])
    feet = [c + f * (stride / 2 - 0.07) * k * s + l * 0.1 * k * s for k in (1, -1)]
    thighs = [c + f * (stride / 4) * k * s + l * 0.1 * k * s for k in (1, -1)]  # a 2D scan sees a leg's whole length
    hands = [c - f * (arms / 2) * k * s + l * 0.25 * k * s for k in (1, -1)]
    carried = [(*(c - l * 0.42 * s), 0.15 * s)] if bag else []
    return [(*c, 0.16 * s)] + [(*p, 0.07 * s) for p in feet] + [(*p, 0.08 * s) for p in thighs] + [(*p, 0.05 * s) for p in hands] + carried
