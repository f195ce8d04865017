"""Removing people from a frame (SPEC.md, "Pairs"): the hole each person leaves, filled from
nearby frames' pixels that see the background (clean_plate.py) and, where none does, by the
editor's image fill; with what the fill copies of the frame (`cloned_structure`) and how far it
strays from the surfaces beside it (`off_surface_share`). One removal per set of people: every
pair that removes the same people reuses it."""

from __future__ import annotations

from collections.abc import Callable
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


def removal_hole(mask: np.ndarray, decision: Decision, dilate_px: int, grow_share: float, min_px: int) -> np.ndarray:
    """What removal fills for one person: the mask, its convex hull (arms, the gap between the
    legs) and a box prior, grown by `grow_share` of the person's height (at least `dilate_px`
    and `min_px`), and the contact shadow under the feet. `grow_share` 0: the mask grown by
    `dilate_px` only."""
    ys, xs = np.nonzero(mask)
    if len(ys) == 0 or grow_share <= 0:
        return grow(mask, dilate_px)
    x0, y0, x1, y1 = decision.box
    h, w = y1 - y0, x1 - x0
    hull = np.zeros_like(mask)
    cv2.fillConvexPoly(hull, cv2.convexHull(np.stack([xs, ys], axis=1).astype(np.int32)), 255)
    # A box prior: the middle 70% of the box's width, top to bottom, is the person whatever
    # the mask says (a segmenter given a crop of several people may outline a neighbour).
    cv2.rectangle(hull, (int(round(x0 + 0.15 * w)), int(round(y0))), (int(round(x1 - 0.15 * w)) - 1, int(round(y1)) - 1), 255, -1)
    hole = grow(mask | hull, max(dilate_px, min_px, int(round(grow_share * h))))
    u, v = decision.contact_px if decision.contact_px is not None else ((x0 + x1) / 2.0, y1)
    cv2.ellipse(hole, (int(round(u)), int(round(v))), (int(round(0.6 * w)), max(2, int(round(0.04 * h)))), 0, 0, 360, 255, -1)
    return hole


class Removal:
    """The removals of one frame, each made once: `removal(people)` for a tuple of detection
    indices. `hole_of(mask, decision)` is one person's hole; `detector_judge` (the pipeline's
    detector as a judge, `models.judge.DetectorJudge`) says whether a plate from nearby frames
    shows the person again; `seed(name)` is the frame's seed of a name."""

    def __init__(self, image: np.ndarray, decisions: list[Decision], scene: Scene, editor, detector_judge, nearby: list | None,
                 stamp_ns: int, seed: Callable[[str], int], hole_of: Callable[[np.ndarray, Decision], np.ndarray]):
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
            hole |= self.hole_of(masks[i], decisions[i])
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
