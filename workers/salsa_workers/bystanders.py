"""A frame's people as the edits of its pairs must leave them (SPEC.md, "Pairs"): who counts
as a bystander of an edit, their masks grown by a margin that a removal's hole keeps off, who
stands in front of a placed object, and whether the detector still finds each bystander where
they were after an edit."""

from __future__ import annotations

import cv2
import numpy as np

from . import _codec
from .boxes import iou

# A detection is another view of a person being edited, not a bystander, when this share of
# its box lies inside theirs (a tile's detection of a torso, say).
SAME_PERSON_INSIDE = 0.8
# A bystander's place is looked at again in an edited scene when a changed pixel lies within
# their box grown by this share of its size: the detector's own view of them.
BYSTANDER_VIEW_GROW = 0.5


def same_person(box, edited_box) -> bool:
    """Whether detection `box` is another view of the person at `edited_box` (a tile's
    detection of their torso, say) rather than someone else."""
    ix = max(0.0, min(box[2], edited_box[2]) - max(box[0], edited_box[0]))
    iy = max(0.0, min(box[3], edited_box[3]) - max(box[1], edited_box[1]))
    area = max(1e-9, (box[2] - box[0]) * (box[3] - box[1]))
    return ix * iy / area >= SAME_PERSON_INSIDE


class Scene:
    """A frame's people as the edits of its pairs must leave them: everyone an edit does not
    mean to change (its bystanders), their masks (segmented when first needed) and their
    places as the detector sees them in the original."""

    def __init__(self, image: np.ndarray, decisions: list, persons: dict, segmenter, detector):
        self.image, self.decisions, self.segmenter, self.detector = image, decisions, segmenter, detector
        self.masks = {i: p.mask for i, p in persons.items()}
        self._grown: dict = {}
        self._places: dict = {}

    def bystanders(self, people: tuple) -> list[int]:
        return [k for k, d in enumerate(self.decisions)
                if k not in people and not any(same_person(d.box, self.decisions[i].box) for i in people)]

    def _mask(self, k: int) -> np.ndarray:
        if k not in self.masks:
            self.masks[k] = self.segmenter.segment(self.image, self.decisions[k].box).mask
        return self.masks[k]

    def others(self, people: tuple, near: np.ndarray) -> np.ndarray:
        """The pixels (0/255) of the bystanders of an edit of `people` whose boxes come within
        _codec.BYSTANDER_MARGIN_PX of `near`'s pixels: each one's mask grown by the margin. Where it
        overlaps the mask of an edited person who stands nearer the camera (their feet lower
        in the image), those pixels are the nearer person's: segmented each from their own crop,
        both claim the pixels where they overlap, and the nearer one is the one seen there."""
        out = np.zeros(self.image.shape[:2], np.uint8)
        nx, ny, nw, nh = cv2.boundingRect(near)
        if nw == 0:
            return out
        m = _codec.BYSTANDER_MARGIN_PX
        for k in self.bystanders(people):
            x0, y0, x1, y1 = self.decisions[k].box
            if x1 + m < nx or x0 - m > nx + nw or y1 + m < ny or y0 - m > ny + nh:
                continue
            if k not in self._grown:
                self._grown[k] = cv2.dilate(self._mask(k), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * m + 1,) * 2))
            theirs = self._grown[k]
            for i in people:
                if self.decisions[i].box[3] >= y1 and i in self.masks:
                    theirs = theirs & ~self.masks[i]
            out |= theirs
        return out

    def in_front(self, people: tuple, decision, near: np.ndarray) -> np.ndarray | None:
        """The masks of the bystanders nearer the camera than `decision`'s person (their feet
        lower in the image) whose boxes meet `near`'s pixels: an object at that person's place
        stands behind them."""
        nx, ny, nw, nh = cv2.boundingRect(near)
        feet = decision.box[3]
        out = None
        for k in self.bystanders(people):
            x0, y0, x1, y1 = self.decisions[k].box
            if y1 <= feet or x1 < nx or x0 > nx + nw or y1 < ny or y0 > ny + nh:
                continue
            out = self._mask(k).copy() if out is None else out | self._mask(k)
        return out

    def _place(self, k: int):
        """Where the detector sees bystander `k` when it looks at them in the original, as it
        looks at them in an edited scene; None when it does not see them there."""
        if k not in self._places:
            box = self.decisions[k].box
            seen = [(iou(d.box, box), d.box) for d in self.detector.detect_around(self.image, box, min_score=_codec.VERIFY_SCORE)]
            best = max(seen, default=(0.0, box))
            self._places[k] = best[1] if best[0] >= _codec.VERIFY_IOU else None
        return self._places[k]

    def bystanders_kept(self, people: tuple, edited: np.ndarray, changed: np.ndarray) -> bool:
        """Whether the detector still finds every bystander of the edit at their place (IoU
        >= _codec.BYSTANDER_IOU), looking only at those with a changed pixel near them."""
        H, W = changed.shape[:2]
        for k in self.bystanders(people):
            x0, y0, x1, y1 = self.decisions[k].box
            gx, gy = BYSTANDER_VIEW_GROW * (x1 - x0), BYSTANDER_VIEW_GROW * (y1 - y0)
            vx0, vy0 = max(0, int(x0 - gx)), max(0, int(y0 - gy))
            vx1, vy1 = min(W, int(np.ceil(x1 + gx))), min(H, int(np.ceil(y1 + gy)))
            if not changed[vy0:vy1, vx0:vx1].any():
                continue
            place = self._place(k)
            if place is None:  # the detector's own view of them does not see them in the original either
                continue
            found = self.detector.detect_around(edited, self.decisions[k].box, min_score=_codec.VERIFY_SCORE)
            if not any(iou(d.box, place) >= _codec.BYSTANDER_IOU for d in found):
                return False
        return True


def people_boxes(shape: tuple, boxes, grow: float = 0.1) -> np.ndarray | None:
    """A mask of `boxes` each grown by `grow` of its size: where removal's fill may not copy
    from, so that no other person reappears in the hole. None without boxes."""
    if not boxes:
        return None
    out = np.zeros(shape, np.uint8)
    for x0, y0, x1, y1 in boxes:
        gx, gy = grow * (x1 - x0), grow * (y1 - y0)
        cv2.rectangle(out, (int(np.floor(x0 - gx)), int(np.floor(y0 - gy))), (int(np.ceil(x1 + gx)), int(np.ceil(y1 + gy))), 255, -1)
    return out
