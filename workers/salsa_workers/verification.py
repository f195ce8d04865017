"""Verification of a pair (SPEC.md, "Pairs"): pixels outside the grown edit mask unchanged
(and, for a person-only edit, outside the person's mask grown by PERSON_EDGE_PX), the detector
no longer firing at a replaced person's place in object pairs and still firing there in
appearance variants, a judge of another model family agreeing, no person pixels left at a
removal's hole, no structure cloned by the fill, an object pair's fill on the surfaces beside
it, and every other person still found where they were. A failing pair gets its drop reason
(`_codec.DROP_REASONS`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from . import _codec
from .bystanders import Scene
from .masks import grow
from .measures import MAX_OFF_SURFACE_SHARE, changed_pixels, psnr_outside, seam_ratio
from .models.judge import DetectorJudge

if TYPE_CHECKING:
    from .pairs import Pair

# The verification rule's thresholds, as dataset_schema/src/definitions.rs defines them.
MIN_PSNR_OUTSIDE = _codec.MIN_PSNR_OUTSIDE_DB
VERIFY_IOU = _codec.VERIFY_IOU
# "The detector fires" in verification: any person detection of at least this score with
# IoU >= VERIFY_IOU. Low on purpose: strict for "the person is gone" (object pairs), lenient
# for "a person is still there" (appearance variants).
VERIFY_SCORE = _codec.VERIFY_SCORE
PERSON_EDGE_PX = _codec.PERSON_EDGE_PX


class Verifier:
    """Verification asks the detector that found the people and, where configured, a judge of
    another model family; `remains` is a person segmenter of another model than the one that
    made the masks, which looks for leftover person pixels at each removal's hole (None: no
    such check)."""

    def __init__(self, detector, judge=None, remains=None):
        self.judges = [DetectorJudge(detector, VERIFY_SCORE, VERIFY_IOU)] + ([judge] if judge is not None else [])
        self.remains = remains

    @property
    def detector_judge(self) -> DetectorJudge:
        return self.judges[0]

    def roles(self) -> dict[str, str]:
        """Each judge's role (`_codec.JUDGE_ROLES`) by its name, in the order they judge."""
        roles = {j.name: "detector" if j is self.judges[0] else "judge" for j in self.judges}
        if self.remains is not None:
            roles[self.remains.name] = "remains"
        return roles

    def verify(self, original, pr: Pair, verdicts: dict, scene: Scene) -> None:
        """Sets `pr.verified`, or `pr.drop_reason`; `verdicts` caches the judges' verdicts of
        one frame by (judge, image, box): object pairs of one removal share them."""
        if pr.drop_reason:
            return
        check = grow(pr.mask, _codec.VERIFY_DILATE_PX) if pr.mask.any() else pr.mask
        difference = changed_pixels(original, pr.edited)
        pr.psnr_outside_mask = psnr_outside(original, pr.edited, check, difference)
        pr.seam = seam_ratio(pr.edited, pr.mask)
        if pr.psnr_outside_mask < MIN_PSNR_OUTSIDE:
            pr.drop_reason = "outside_mask_changed"
            return
        changed = difference[1] > 0
        if pr.person_mask is not None and (changed & ~(grow(pr.person_mask, PERSON_EDGE_PX) > 0)).any():
            pr.drop_reason = "outside_person_changed"
            return
        if pr.kind in ("object", "appearance"):
            for j in self.judges:
                # The detector judges the pair as it is; the independent judge an object pair's
                # scene before its objects: a fire hydrant has a body's shape to a pose model,
                # and the object is there on purpose.
                seen = pr.edited if j is self.judges[0] or pr.removed is None else pr.removed
                said = []
                for b in pr.boxes:
                    key = (j.name, id(seen), tuple(b))
                    if key not in verdicts:
                        verdicts[key] = j.judge(seen, b)
                    said.append([verdicts[key].person, verdicts[key].score])
                pr.judged[j.name] = said
            remains = None
            if self.remains is not None and pr.hole is not None and pr.removed is not None:
                at = (self.remains.name, id(pr.removed), ())
                if at not in verdicts:
                    verdicts[at] = self.remains.remains(pr.removed, pr.hole, scene.others(tuple(pr.people), pr.hole))
                remains = verdicts[at]
                pr.judged[self.remains.name] = [[remains.person, remains.score] for _ in pr.boxes]
            detector, *others = (pr.judged[j.name] for j in self.judges)
            if pr.kind == "object" and any(found for found, _ in detector):
                pr.drop_reason = "person_still_detected"
            elif pr.kind == "object" and any(found for verdicts in others for found, _ in verdicts):
                pr.drop_reason = "person_found_by_judge"
            elif pr.kind == "object" and remains is not None and remains.person:
                pr.drop_reason = "person_remains"
            elif pr.kind == "appearance" and not all(found for found, _ in detector):
                pr.drop_reason = "person_not_detected"
            elif pr.kind == "appearance" and not all(found for verdicts in others for found, _ in verdicts):
                pr.drop_reason = "person_not_found_by_judge"
            if pr.drop_reason:
                return
        if pr.clone is not None and pr.clone.refused:
            pr.drop_reason = "cloned_structure"
            return
        # Only an object pair shows its fill: the pose and identity variants stand a person in it.
        if pr.kind == "object" and pr.off_surface_share > MAX_OFF_SURFACE_SHARE:
            pr.drop_reason = "fill_off_surface"
            return
        if not scene.bystanders_kept(tuple(pr.people), pr.edited, changed):
            pr.drop_reason = "bystander_changed"
            return
        pr.verified = True
