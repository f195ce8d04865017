"""Removing people from a frame (SPEC.md, "Pairs"): the hole each person leaves, filled from
nearby frames' pixels that see the background (clean_plate.py) and, where none does, by the
editor's image fill; with what the fill copies of the frame (`cloned_structure`) and how far it
strays from the surfaces beside it (`off_surface_share`). One removal per set of people: every
pair that removes the same people reuses it."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import cv2
import numpy as np

from .bystanders import Scene, people_boxes
from .clean_plate import CleanPlates
from .masks import grow
from .measures import Clone, cloned_structure, off_surface_share
from .relevance import Decision


class Removed(NamedTuple):
    """A set of people removed: the filled image, the hole, the share of it from nearby frames,
    what the image fill copied, and the image fill's share unlike the surfaces beside it."""

    filled: np.ndarray
    hole: np.ndarray
    real_fill_share: float
    clone: Clone
    off_surface_share: float


# The hole closes gaps in a person's mask narrower than twice this share of their height (an
# arm held out, a hand on a hip) but not the ground between striding legs, where what stands
# behind them (a walker, a bollard) is the recording's own and stays.
CLOSE_SHARE = 0.08
# The box prior is the person only where the mask seems to outline someone or something else:
# less than PRIOR_INSIDE of it inside the prior, covering less than PRIOR_COVERS of the prior,
# or spanning less than PRIOR_SPAN of the box's height (vtest frame 80: the pose model given a
# man behind a sign outlined the sign, and his head and legs stayed after his removal).
PRIOR_INSIDE, PRIOR_COVERS, PRIOR_SPAN = 0.6, 0.3, 0.85
# How far a contact shadow's pixels are grown into the hole: its edge is the ground's, not a
# blurred outline.
SHADOW_GROW_PX = 3


def removal_hole(mask: np.ndarray, decision: Decision, dilate_px: int, grow_share: float, min_px: int, image: np.ndarray | None = None) -> np.ndarray:
    """What removal fills for one person: the mask closed by a disc of CLOSE_SHARE of their
    height, and a box prior (the middle 70% of the box, top to bottom) where the mask seems to
    outline someone or something else, grown by `grow_share` of the height (at least `dilate_px` and `min_px`);
    the shadow they cast beside their feet in `image` (contact_shadow), grown by
    SHADOW_GROW_PX; and an ellipse under the contact pixel. `grow_share` 0: the mask grown by
    `dilate_px` only."""
    if not mask.any() or grow_share <= 0:
        return grow(mask, dilate_px)
    x0, y0, x1, y1 = decision.box
    h, w = y1 - y0, x1 - x0
    r = max(2, int(round(CLOSE_SHARE * h)))
    body = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    prior = np.zeros_like(mask)
    cv2.rectangle(prior, (int(round(x0 + 0.15 * w)), int(round(y0))), (int(round(x1 - 0.15 * w)) - 1, int(round(y1)) - 1), 255, -1)
    both = cv2.countNonZero(cv2.bitwise_and(mask, prior))
    mh = cv2.boundingRect(mask)[3]
    if both < PRIOR_INSIDE * cv2.countNonZero(mask) or both < PRIOR_COVERS * cv2.countNonZero(prior) or mh < PRIOR_SPAN * h:
        body = cv2.bitwise_or(body, prior)
    hole = grow(mask | body, max(dilate_px, min_px, int(round(grow_share * h))))
    shadow = contact_shadow(image, mask, decision.box)
    if shadow.any():
        hole |= grow(shadow, SHADOW_GROW_PX)
    u, v = decision.contact_px if decision.contact_px is not None else ((x0 + x1) / 2.0, y1)
    cv2.ellipse(hole, (int(round(u)), int(round(v))), (int(round(0.6 * w)), max(2, int(round(0.04 * h)))), 0, 0, 360, 255, -1)
    return hole


def contact_shadow(image: np.ndarray | None, mask: np.ndarray, box) -> np.ndarray:
    """The shadow a person casts on the ground beside their feet (0/255): pixels near the feet
    (from 15% of the box's height above its bottom to 10% below, 60% of its width either side)
    outside the mask grown by 3% of the height that are the ground darkened: 12-75% of its
    CIELAB lightness, with its chromaticity (each channel's share of B + G + R) but for more
    blue (a shadow in sunlight is lit by the sky): green within 0.03 of the ground's, red at
    most 0.03 above, blue at most 0.03 below. Closed by 5x5, opened by a disc of 3% of the
    height (at least 5 px: a paving joint is no shadow), in pieces of at least 0.4% of the
    height squared that touch the feet (the mask's lowest 12% of the box grown by 6% of its
    height). The ground is what lies below the feet: the 70th percentile of lightness and the
    median chromaticity of the rows from the box's bottom to 10% below it, outside the person.
    None without `image`, or with under 50 pixels of ground."""
    out = np.zeros_like(mask)
    if image is None:
        return out
    H, W = mask.shape[:2]
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    bx0, bx1 = max(0, int(x0 - 0.6 * w)), min(W, int(np.ceil(x1 + 0.6 * w)))
    by0, by1 = max(0, int(y1 - 0.15 * h)), min(H, int(np.ceil(y1 + 0.1 * h)))
    if bx1 - bx0 < 4 or by1 - by0 < 4:
        return out
    lab = cv2.cvtColor(np.ascontiguousarray(image[by0:by1, bx0:bx1]), cv2.COLOR_BGR2LAB).astype(np.int16)
    person = grow(mask, max(2, int(round(0.03 * h))))[by0:by1, bx0:bx1] > 0
    below = np.zeros_like(person)
    below[max(0, int(y1) - by0):] = True
    ground = lab[below & ~person]
    if len(ground) < 50:
        return out
    lit = float(np.percentile(ground[:, 0], 70))
    L = lab[..., 0]
    # The ground's chromaticity, darkened: as much green and red, no less blue (a shadow in
    # sunlight is lit by the sky); a dark green wall or a brown coat is not the ground in shade.
    bgr = image[by0:by1, bx0:bx1].astype(np.float32) + 1.0
    chroma = bgr / bgr.sum(axis=2, keepdims=True)
    cb, cg, cr = (float(np.median(chroma[..., c][below & ~person])) for c in range(3))
    dark = ((L >= 0.12 * lit) & (L <= 0.75 * lit) & (np.abs(chroma[..., 1] - cg) <= 0.03) & (chroma[..., 2] <= cr + 0.03)
            & (chroma[..., 0] >= cb - 0.03) & ~person)
    # Closed first: the texture of the ground speckles a shadow.
    k = max(5, int(round(0.03 * h)) | 1)
    dark_u8 = np.where(person, 0, cv2.morphologyEx(dark.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))).astype(np.uint8)
    opened = cv2.morphologyEx(dark_u8, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    feet = mask[by0:by1, bx0:bx1].copy()
    feet[: max(0, int(y1 - 0.12 * h) - by0)] = 0
    feet = cv2.dilate((feet > 0).astype(np.uint8), np.ones((2 * max(2, int(round(0.06 * h))) + 1,) * 2, np.uint8))
    _, labels, stats, _ = cv2.connectedComponentsWithStats(opened)
    touching = set(np.unique(labels[(feet > 0) & (opened > 0)]).tolist()) - {0}
    keep = [i for i in sorted(touching) if stats[i, cv2.CC_STAT_AREA] >= 0.004 * h * h]
    out[by0:by1, bx0:bx1][np.isin(labels, keep)] = 255
    return out


class Removal:
    """The removals of one frame, each made once: `removal(people)` for a tuple of detection
    indices. `hole_of(mask, decision, image)` is one person's hole; `detector_judge` (the pipeline's
    detector as a judge, `models.judge.DetectorJudge`) says whether a plate from nearby frames
    shows the person again; `seed(name)` is the frame's seed of a name."""

    def __init__(self, image: np.ndarray, decisions: list[Decision], scene: Scene, editor, detector_judge, nearby: Sequence[tuple[int, np.ndarray | None]] | None,
                 stamp_ns: int, seed: Callable[[str], int], hole_of: Callable[[np.ndarray, Decision, np.ndarray], np.ndarray]):
        self.image, self.decisions, self.scene, self.editor, self.detector_judge = image, decisions, scene, editor, detector_judge
        self.nearby, self.stamp_ns, self.seed, self.hole_of = nearby, stamp_ns, seed, hole_of
        self.done: dict[tuple, Removed] = {}
        self.plates: CleanPlates | None = None

    def __call__(self, people: tuple) -> Removed:
        if people not in self.done:
            self.done[people] = self._remove(people)
        return self.done[people]

    def _remove(self, people: tuple) -> Removed:
        image, decisions, masks = self.image, self.decisions, self.scene.masks
        hole = np.zeros(image.shape[:2], np.uint8)
        for i in people:
            hole |= self.hole_of(masks[i], decisions[i], image)
        # The hole keeps off everyone else: a neighbour behind or in front keeps their legs.
        hole &= ~self.scene.others(people, hole)
        others = people_boxes(image.shape[:2], [d.box for k, d in enumerate(decisions) if k not in people])
        removal_seed = self.seed("remove/" + ",".join(map(str, people)))
        filled, share, image_filled = None, 0.0, hole
        if self.nearby:
            if self.plates is None:
                self.plates = CleanPlates(image, self.nearby, self.detector_judge.detector, self.stamp_ns)
            person = np.zeros_like(hole)
            for i in people:
                person |= masks[i]
            plate = self.plates.plate(hole, person, others)
            if plate.serves(hole, person):
                got = cv2.countNonZero(plate.covered)
                rest = cv2.bitwise_and(hole, cv2.bitwise_not(plate.covered))
                filled = self.editor.remove(plate.pixels, rest, removal_seed, exclude=others) if rest.any() else plate.pixels
                share, image_filled = got / cv2.countNonZero(hole), rest
                # Nearby frames that agree on a walker keeping pace with the robot (or
                # standing still) show them again: such a plate is not used.
                if any(self.detector_judge.judge(filled, decisions[i].box).person for i in people):
                    filled, share, image_filled = None, 0.0, hole
        if filled is None:
            filled = self.editor.remove(image, hole, removal_seed, exclude=others)
        return Removed(filled, hole, share, cloned_structure(image, filled, image_filled), off_surface_share(image, filled, hole, image_filled, others))
