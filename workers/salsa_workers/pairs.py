"""Counterfactual pairs of one frame: person-object, appearance and contrast variants.

For a frame's relevant people (see relevance.py): with 3 or more, one object pair per
category with all of them replaced at once; with 1 or 2, 7 object pairs, each replacing one
person (in turn) with a category drawn at random. Then 4 appearance variants and 3 contrast
variants (low, original, high) of the most relevant person. Every random choice comes from
a seed derived from (dataset seed, bag, frame, variant), so the same inputs give the same
pixels. Each pair is verified before it is returned: pixels outside the dilated edit mask
unchanged, the detector no longer firing at a replaced person's place in object pairs and
still firing there in appearance variants, no person pixels left at a removal's hole, and every
other person still found where they were; a failing pair is dropped with its reason
(`_codec.DROP_REASONS`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import _codec
from .appearance import Appearance
from .bystanders import Scene
from .contrast import contrast_pairs
from .measures import Clone
from .models.editor import Prompts
from .object_pairs import object_pairs
from .relevance import CameraModel, Decision, RelevanceConfig, RelevanceFilter
from .removal import Removal, removal_hole
from .verification import MIN_PSNR_OUTSIDE, PERSON_EDGE_PX, VERIFY_IOU, VERIFY_SCORE, Verifier

__all__ = ["MIN_PSNR_OUTSIDE", "PERSON_EDGE_PX", "VERIFY_IOU", "VERIFY_SCORE", "FrameResult", "Pair", "PairGenerator", "derive_seed", "pair_id"]


def derive_seed(dataset_seed: int, bag: str, frame_index: int, variant: str) -> int:
    """SPEC.md, "Pairs": the same function as the orchestrator's, from dataset_schema."""
    return _codec.derive_seed(dataset_seed, bag, frame_index, variant)


def pair_id(bag: str, frame_index: int, stamp_ns: int, variant: str, backends: dict, dataset_seed: int) -> str:
    """SPEC.md, "Pairs": the orchestrator recomputes it from the result and refuses a pair
    whose id differs."""
    return _codec.pair_id(bag, frame_index, stamp_ns, variant, dataset_seed, json.dumps(backends, sort_keys=True))


@dataclass
class Pair:
    pair_id: str
    variant: str
    kind: str  # object, appearance, contrast
    category: str | None
    attributes: list
    contrast: str | None
    people: list  # indices into the frame's detections
    boxes: list
    path_distance: list
    saliency: dict
    prompt_id: str | None
    prompt_version: str | None
    seed: int
    edited: np.ndarray
    mask: np.ndarray
    psnr_outside_mask: float = 0.0
    seam: float = 0.0  # seam_ratio of the edited image along the edit mask
    verified: bool = False
    drop_reason: str | None = None
    # Per judge (the detector's name first), per edited person: [found a person, score].
    judged: dict = field(default_factory=dict)
    # What the independent judge looks at, when not `edited`: an object pair's scene with the
    # people removed, before the objects are drawn.
    removed: np.ndarray | None = None
    # An object pair's removal hole, which no person pixels may touch afterwards.
    hole: np.ndarray | None = None
    # A person-only edit's person mask: nothing outside it grown by PERSON_EDGE_PX changes.
    person_mask: np.ndarray | None = None
    # The share of the removal hole filled from nearby frames' pixels (0: none, or no removal).
    real_fill_share: float = 0.0
    # What the removal's image fill copies of the frame's own structure (None: no removal).
    clone: Clone | None = None
    # Of the removal's image fill, the share unlike the surfaces beside the hole (measures.py).
    off_surface_share: float = 0.0

    @property
    def cloned_share(self) -> float:
        """Of the removal's image fill's textured tiles, the share its largest set copied from
        one place of the frame makes up (`cloned_structure`); 0 without an image fill."""
        if self.clone is None or self.clone.tiles == 0:
            return 0.0
        return round(self.clone.copied / self.clone.tiles, 4)

    def meta(self) -> dict:
        return {
            "pair_id": self.pair_id, "variant": self.variant, "kind": self.kind, "category": self.category,
            "attributes": self.attributes, "contrast": self.contrast,
            "boxes": [[round(float(v), 2) for v in b] for b in self.boxes],
            "path_distance": [round(float(d), 4) for d in self.path_distance],
            "saliency": {k: round(float(v), 3) for k, v in self.saliency.items()},
            "prompt_id": self.prompt_id, "prompt_version": self.prompt_version, "seed": self.seed,
            "psnr_outside_mask": round(self.psnr_outside_mask, 3), "seam": round(self.seam, 4),
            "real_fill_share": round(self.real_fill_share, 4), "off_surface_share": round(self.off_surface_share, 4),
            "cloned_share": self.cloned_share, "verified": self.verified,
            "drop_reason": self.drop_reason,
            "judged": self.judged,
        }


@dataclass
class FrameResult:
    people: list  # Decision per detection
    pairs: list  # verified Pair
    dropped: list  # Pair, not verified, with its drop_reason
    reason: str | None  # why no pair at all: no_people, no_relevant_people
    timings: dict = field(default_factory=dict)


class PairGenerator:
    """A frame's pairs, stage by stage: people (detection, segmentation, relevance), removal
    (removal.py), object pairs (object_pairs.py), appearance (appearance.py) and contrast
    (contrast.py) variants, verification (verification.py)."""

    def __init__(self, detector, segmenter, editor, prompts: Prompts, relevance: RelevanceConfig | None = None,
                 bank: list | None = None, dilate_px: int = 6, judge=None, removal_grow: float = 0.05, removal_min_px: int = 8,
                 remains=None):
        self.detector, self.segmenter, self.editor, self.prompts = detector, segmenter, editor, prompts
        self.judge, self.remains = judge, remains
        self.verifier = Verifier(detector, judge, remains)
        self.relevance = relevance or RelevanceConfig()
        self.bank = bank or []  # (crop BGR, mask) of other real people
        self.appearance = Appearance(editor, prompts, self.bank)
        self.dilate_px = dilate_px
        # Removal grows a person's hole by this share of their height (at least dilate_px);
        # 0: the mask dilated by dilate_px only, as before issue 15.
        self.removal_grow = removal_grow
        # ... and by at least this many pixels: at a distance, the halo that a mask misses
        # (blur, compression, the pose model's coarse mask) is a few pixels whatever the height.
        self.removal_min_px = removal_min_px
        # The digest of the worker's identity (identity.py), set by the worker: part of
        # every pair id, as the `identity` entry of the backends.
        self.identity: str | None = None

    def backends(self) -> dict:
        out = {}
        for role, b in (("detector", self.detector), ("segmenter", self.segmenter), ("editor", self.editor)):
            out[role] = {"name": b.name, "version": str(b.version), "weights": b.weights_hash}
        if self.identity:
            out["identity"] = {"name": "worker", "version": self.identity, "weights": None}
        return out

    def removal_hole(self, mask: np.ndarray, decision: Decision, image: np.ndarray | None = None) -> np.ndarray:
        """One person's removal hole with this generator's growth (removal.py)."""
        return removal_hole(mask, decision, self.dilate_px, self.removal_grow, self.removal_min_px, image)

    def people(self, image: np.ndarray, waypoints, camera: CameraModel, points: np.ndarray | None = None):
        """The relevance decision of every detection, the masks (PersonMask) of those
        segmented, and the stages' timings. The box alone rejects some; the others are segmented, since whether
        their feet are in view and where they touch the ground come from the mask and its
        landmarks."""
        t = time.perf_counter()
        dets = self.detector.detect(image)
        timings = {"detect": time.perf_counter() - t}
        t = time.perf_counter()
        filt = RelevanceFilter(camera, self.relevance)
        decisions: list[Decision] = []
        masks = {}
        for i, d in enumerate(dets):
            screened = filt.screen(d.box, d.score)
            if screened is not None:
                decisions.append(screened)
                continue
            person = self.segmenter.segment(image, d.box)
            masks[i] = person
            decisions.append(filt.decide(d.box, d.score, waypoints, points, person))
        timings["segment"] = time.perf_counter() - t
        return decisions, masks, timings

    def run(self, image: np.ndarray, waypoints, camera: CameraModel, bag: str, frame_index: int, stamp_ns: int, dataset_seed: int,
            points: np.ndarray | None = None, people_only: bool = False, jpeg_quality: int | None = None,
            nearby: Sequence[tuple[int, np.ndarray | None]] | None = None) -> FrameResult:
        """`points`: the frame's kept LiDAR points (N x 2, base_link), for ground contacts.
        `nearby`: (stamp, BGR image) of the work item's nearby frames, whose pixels removal
        uses where they see what a person hides (clean_plate.py).
        `people_only`: the decisions without any pair (a build's calibration pass).
        `jpeg_quality`: the quality the frame was compressed at (scene.jpeg_quality), which
        drawn objects are compressed to match; None leaves them uncompressed."""
        t0 = time.perf_counter()
        decisions, persons, timings = self.people(image, waypoints, camera, points)
        if not decisions:
            return FrameResult([], [], [], "no_people", timings)
        relevant = sorted((i for i, d in enumerate(decisions) if d.relevant), key=lambda i: (decisions[i].path_distance, decisions[i].box))
        if not relevant:
            return FrameResult(decisions, [], [], "no_relevant_people", timings)
        if people_only:
            return FrameResult(decisions, [], [], None, timings)
        backends = self.backends()
        scene = Scene(image, decisions, persons, self.segmenter, self.detector)

        def seed(variant):
            return derive_seed(dataset_seed, bag, frame_index, variant)

        def new_pair(variant, kind, people, edited, mask, **kw):
            return Pair(pair_id(bag, frame_index, stamp_ns, variant, backends, dataset_seed), variant, kind,
                        kw.get("category"), kw.get("attributes", []), kw.get("contrast"), people,
                        [decisions[i].box for i in people], [decisions[i].path_distance for i in people],
                        kw.get("saliency", {}), kw.get("prompt_id"), kw.get("prompt_version"), seed(variant), edited, mask)

        # Person removal is made once per set of people: every pair of that set reuses it.
        t = time.perf_counter()
        remove = Removal(image, decisions, scene, self.editor, self.verifier.detector_judge, nearby, stamp_ns, seed, self.removal_hole)
        pairs = object_pairs(image, relevant, decisions, scene, camera, remove, seed, new_pair, self.editor, self.prompts, jpeg_quality)
        timings["object"] = time.perf_counter() - t

        t = time.perf_counter()
        p = relevant[0]
        pairs += self.appearance.pairs(image, p, decisions[p], persons[p], remove, seed, new_pair)
        timings["appearance"] = time.perf_counter() - t
        t = time.perf_counter()
        pairs += contrast_pairs(image, p, persons[p], new_pair)
        timings["contrast"] = time.perf_counter() - t

        t = time.perf_counter()
        verified: list[Pair] = []
        dropped: list[Pair] = []
        verdicts: dict = {}  # (judge, image, box) -> Verdict: object pairs of one removal share one
        roles = self.verifier.roles()
        for pr in pairs:
            self.verifier.verify(image, pr, verdicts, scene)
            (verified if pr.verified else dropped).append(pr)
            # Each person's record carries the judges' verdicts on the pairs that edit them.
            for k, i in enumerate(pr.people):
                decisions[i].judged += [{"variant": pr.variant, "judge": name, "role": role, "person": bool(pr.judged[name][k][0]),
                                         "score": float(pr.judged[name][k][1])} for name, role in roles.items() if name in pr.judged]
        timings["verify"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t0
        return FrameResult(decisions, verified, dropped, None, timings)
