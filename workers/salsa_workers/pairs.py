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
from dataclasses import dataclass, field

import cv2
import numpy as np

from . import _codec
from .bank.rule import MAX_UPSCALE, MIN_LOOK_DISTANCE, look_of, mask_height
from .bystanders import Scene, people_boxes
from .clean_plate import CleanPlates
from .measures import MAX_OFF_SURFACE_SHARE, Clone, changed_pixels, cloned_structure, off_surface_share, psnr_outside, saliency, seam_ratio
from .models.editor import CATEGORIES, Prompts
from .models.judge import DetectorJudge
from .models.scene import person_side_light
from .person_edits import dye, feathered, garments, paste_person, with_fringe
from .relevance import CameraModel, Decision, RelevanceConfig, RelevanceFilter

# The verification rule's thresholds, as dataset_schema/src/definitions.rs defines them.
MIN_PSNR_OUTSIDE = _codec.MIN_PSNR_OUTSIDE_DB
VERIFY_IOU = _codec.VERIFY_IOU
# "The detector fires" in verification: any person detection of at least this score with
# IoU >= VERIFY_IOU. Low on purpose: strict for "the person is gone" (object pairs), lenient
# for "a person is still there" (appearance variants).
VERIFY_SCORE = _codec.VERIFY_SCORE
PERSON_EDGE_PX = _codec.PERSON_EDGE_PX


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
    def __init__(self, detector, segmenter, editor, prompts: Prompts, relevance: RelevanceConfig | None = None,
                 bank: list | None = None, dilate_px: int = 6, judge=None, removal_grow: float = 0.05, removal_min_px: int = 8,
                 remains=None):
        self.detector, self.segmenter, self.editor, self.prompts = detector, segmenter, editor, prompts
        # Verification asks the detector that found the people and, where configured, a
        # judge of another model family (SPEC.md, "Pairs").
        self.judge = judge
        self.judges = [DetectorJudge(detector, VERIFY_SCORE, VERIFY_IOU)] + ([judge] if judge is not None else [])
        # A person segmenter of another model than the one that made the masks, which looks
        # for leftover person pixels at each removal's hole (SelfieRemainsJudge); None: no check.
        self.remains = remains
        self.relevance = relevance or RelevanceConfig()
        self.bank = bank or []  # (crop BGR, mask) of other real people
        self._looks: list | None = None  # each bank person's colour histogram, when first needed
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

    def _dilate(self, m: np.ndarray, px: int | None = None) -> np.ndarray:
        px = self.dilate_px if px is None else px
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
        bx, by, bw, bh = cv2.boundingRect(m)
        if bw == 0:
            return m.copy()
        # Only the mask's rectangle grown by px can change: dilate that (the same pixels).
        H, W = m.shape[:2]
        y0, y1 = max(0, by - px), min(H, by + bh + px)
        x0, x1 = max(0, bx - px), min(W, bx + bw + px)
        out = np.zeros_like(m)
        out[y0:y1, x0:x1] = cv2.dilate(np.ascontiguousarray(m[y0:y1, x0:x1]), k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        return out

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
            nearby: list | None = None) -> FrameResult:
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
        masks = scene.masks

        def seed(variant):
            return derive_seed(dataset_seed, bag, frame_index, variant)

        def new_pair(variant, kind, people, edited, mask, **kw):
            return Pair(pair_id(bag, frame_index, stamp_ns, variant, backends, dataset_seed), variant, kind,
                        kw.get("category"), kw.get("attributes", []), kw.get("contrast"), people,
                        [decisions[i].box for i in people], [decisions[i].path_distance for i in people],
                        kw.get("saliency", {}), kw.get("prompt_id"), kw.get("prompt_version"), seed(variant), edited, mask)

        # Person removal, once per set of people: every object pair of that set reuses it.
        t = time.perf_counter()
        removed: dict = {}
        plates: list[CleanPlates] = []

        def remove(people: tuple):
            if people not in removed:
                hole = np.zeros(image.shape[:2], np.uint8)
                for i in people:
                    hole |= self._removal_hole(masks[i], decisions[i])
                # The hole keeps off everyone else: a neighbour behind or in front keeps their legs.
                hole &= ~scene.others(people, hole)
                others = people_boxes(image.shape[:2], [d.box for k, d in enumerate(decisions) if k not in people])
                removal_seed = seed("remove/" + ",".join(map(str, people)))
                filled, share, image_filled = None, 0.0, hole
                if nearby:
                    if not plates:
                        plates.append(CleanPlates(image, nearby, self.detector, stamp_ns))
                    person = np.zeros_like(hole)
                    for i in people:
                        person |= masks[i]
                    plate = plates[0].plate(hole, person, others)
                    if plate.serves(hole, person):
                        got = cv2.countNonZero(plate.covered)
                        rest = cv2.bitwise_and(hole, cv2.bitwise_not(plate.covered))
                        filled = self.editor.remove(plate.pixels, rest, removal_seed, exclude=others) if rest.any() else plate.pixels
                        share, image_filled = got / cv2.countNonZero(hole), rest
                        # Nearby frames that agree on a walker keeping pace with the robot (or
                        # standing still) show them again: such a plate is not used.
                        if any(self.judges[0].judge(filled, decisions[i].box).person for i in people):
                            filled, share, image_filled = None, 0.0, hole
                if filled is None:
                    filled = self.editor.remove(image, hole, removal_seed, exclude=others)
                removed[people] = (filled, hole, share, cloned_structure(image, filled, image_filled),
                                   off_surface_share(image, filled, hole, image_filled, others))
            return removed[people]

        pairs = []
        light_sides: dict = {}  # per replaced person: the side they were lit from
        for k in range(7):
            variant = f"object/{k}"
            rng = np.random.default_rng(seed(variant))
            if len(relevant) >= 3:
                people, category = tuple(relevant), CATEGORIES[k]
            else:
                people, category = (relevant[k % len(relevant)],), CATEGORIES[int(rng.integers(len(CATEGORIES)))]
            base, hole, share, clone, off_surface = remove(people)
            edited, mask = base, hole.copy()
            for i in people:
                if i not in light_sides:
                    light_sides[i] = person_side_light(image, masks[i])
                before = edited
                edited, om, drawn = self._place(edited, decisions[i], camera, category, rng, jpeg_quality, light_sides[i])
                # The object stands behind whoever stands nearer the camera than it.
                front = scene.in_front(people, decisions[i], om)
                if front is not None and (om & front).any():
                    edited = np.where((front > 0)[..., None], before, edited)
                    om &= ~front
                decisions[i].objects.append({"variant": variant, **drawn})
                mask |= om
            pairs.append(new_pair(variant, "object", list(people), edited, mask, category=category, prompt_id=category,
                                  prompt_version=self.prompts.objects_version,
                                  saliency={"person": saliency(image, masks[people[0]]), "edited": saliency(edited, om)}))
            pairs[-1].removed, pairs[-1].hole, pairs[-1].real_fill_share, pairs[-1].clone = base, hole, share, clone
            pairs[-1].off_surface_share = off_surface
        timings["object"] = time.perf_counter() - t

        t = time.perf_counter()
        p = relevant[0]
        pairs += self._appearance(image, p, decisions[p], persons[p], remove, seed, new_pair)
        timings["appearance"] = time.perf_counter() - t
        t = time.perf_counter()
        pairs += self._contrast(image, p, persons[p], new_pair)
        timings["contrast"] = time.perf_counter() - t

        t = time.perf_counter()
        verified: list[Pair] = []
        dropped: list[Pair] = []
        verdicts: dict = {}  # (judge, image, box) -> Verdict: object pairs of one removal share one
        roles = {j.name: "detector" if j is self.judges[0] else "judge" for j in self.judges}
        if self.remains is not None:
            roles[self.remains.name] = "remains"
        for pr in pairs:
            self._verify(image, pr, verdicts, scene)
            (verified if pr.verified else dropped).append(pr)
            # Each person's record carries the judges' verdicts on the pairs that edit them.
            for k, i in enumerate(pr.people):
                decisions[i].judged += [{"variant": pr.variant, "judge": name, "role": role, "person": bool(pr.judged[name][k][0]),
                                         "score": float(pr.judged[name][k][1])} for name, role in roles.items() if name in pr.judged]
        timings["verify"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t0
        return FrameResult(decisions, verified, dropped, None, timings)

    def _place(self, image, decision: Decision, camera: CameraModel, category: str, rng, jpeg_quality: int | None, light_side: float | None):
        """The object drawn at the person's ground contact, its real height through the camera
        model at that distance; and the record of it (SPEC.md, "Pairs": `objects`)."""
        assert decision.ground is not None, "relevant people have a ground contact"
        gx, gy = decision.ground
        p = np.array([gx, gy, -camera.base_height_m])
        pc = camera.rotation().T @ (p - np.asarray(camera.mount_xyz))
        px_per_m = camera.fy / max(pc[0], 0.3)
        x0, _, x1, y1 = decision.box
        foot = decision.contact_px if decision.contact_px is not None else ((x0 + x1) / 2.0, y1)
        edited, mask, drawn = self.editor.place_object(image, category, foot, px_per_m, rng, jpeg_quality, light_side)
        height_m = float(drawn.get("height_m", self.prompts.objects[category]["height_m"]))
        record = {"category": category, "height_m": round(height_m, 4), "height_px": round(height_m * px_per_m, 2),
                  "distance_m": round(float(pc[0]), 4), "source": str(drawn["source"])}
        return edited, mask, record

    def _generative_appearance(self, image, p, person, seed, new_pair):
        """With a generative editor: the person redrawn under each attribute's prompt, inside
        their mask grown by PERSON_EDGE_PX."""
        out = []
        attrs = self.prompts.appearance
        mask = person.mask
        region = self._dilate(mask, PERSON_EDGE_PX)
        for attr in ("clothing", "pose", "age", "gender"):
            variant = f"appearance/{attr}"
            rng = np.random.default_rng(seed(variant))
            spec = attrs[attr]
            fill = {"subject": "a pedestrian"}
            for key, name in (("colours", "colour"), ("trousers", "trousers"), ("ages", "age"), ("genders", "gender")):
                if key in spec:
                    fill[name] = spec[key][int(rng.integers(len(spec[key])))]
            prompt = spec["prompt"].format(**fill)
            edited = self.editor.edit_person(image, region, prompt, seed(variant))
            out.append(new_pair(variant, "appearance", [p], edited, region, attributes=[attr], prompt_id=attr,
                                prompt_version=self.prompts.appearance_version,
                                saliency={"person": saliency(image, mask), "edited": saliency(edited, mask)}))
            out[-1].person_mask = mask
            if person.method == "box":
                out[-1].drop_reason = "no_person_mask"
        return out

    def _appearance(self, image, p, decision, person, remove, seed, new_pair):
        if hasattr(self.editor, "edit_person"):
            return self._generative_appearance(image, p, person, seed, new_pair)
        out = []
        mask = person.mask
        attrs = self.prompts.appearance
        # Clothing: the jacket and trousers recoloured in CIELAB, shading (L) kept.
        rng = np.random.default_rng(seed("appearance/clothing"))
        colours = {"red": (200, 40, 40), "yellow": (225, 200, 40), "white": (225, 225, 225), "green": (40, 150, 60), "blue": (40, 80, 200), "orange": (235, 120, 30)}
        trousers = {"black trousers": (30, 30, 30), "blue jeans": (60, 80, 130), "grey trousers": (120, 120, 125), "a dark skirt": (45, 35, 50)}
        jacket = attrs["clothing"]["colours"][int(rng.integers(len(attrs["clothing"]["colours"])))]
        legs = attrs["clothing"]["trousers"][int(rng.integers(len(attrs["clothing"]["trousers"])))]
        upper, lower = garments(image, mask, decision.box)
        # With each garment's fringe the mask missed (a segmenter's edge lies a pixel or two
        # inside the silhouette): pixels within 2 px of it, of the person's mask grown by as
        # much, that have nearly the garment's colour. The recolouring fades in across the
        # result's edge and stays inside the mask grown by PERSON_EDGE_PX.
        near_person = self._dilate(mask, 2) > 0
        grown_upper = with_fringe(image, upper, near_person)
        grown_lower = with_fringe(image, lower, near_person) & ~grown_upper
        # Each garment with its rim, the pixels that mix it with the background.
        edited, upper_changed = dye(image, grown_upper, colours[jacket], near_person & ~grown_lower)
        edited, lower_changed = dye(edited, grown_lower, trousers[legs], near_person & ~upper_changed)
        bands = ((upper_changed | lower_changed) * 255).astype(np.uint8)
        edited = feathered(image, edited, bands)
        m = self._dilate(bands, 3)
        out.append(new_pair("appearance/clothing", "appearance", [p], edited, m, attributes=["clothing"], prompt_id="clothing",
                            prompt_version=self.prompts.appearance_version,
                            saliency={"person": saliency(image, mask), "edited": saliency(edited, mask)}))
        out[-1].person_mask = mask
        # A box is not a person's outline: recolouring it would tint the background too.
        if person.method == "box":
            out[-1].drop_reason = "no_person_mask"
        # Pose: the same person mirrored (facing and stride reversed) over the filled background.
        base, hole, share, clone, _ = remove((p,))
        edited, pm = paste_person(base, image, mask, decision.box, flip=True)
        out.append(new_pair("appearance/pose", "appearance", [p], edited, hole | pm, attributes=["pose"], prompt_id="pose",
                            prompt_version=self.prompts.appearance_version,
                            saliency={"person": saliency(image, mask), "edited": saliency(edited, pm)}))
        out[-1].real_fill_share, out[-1].clone = share, clone
        if person.method == "box":  # the pasted "person" would be their box, background and all
            out[-1].drop_reason = "no_person_mask"
        # Another real person at the same place and height (from the person bank): identity,
        # and with it whatever age, gender and clothing that person has, which is not known.
        for slot in ("a", "b"):
            variant = f"appearance/identity-{slot}"
            rng = np.random.default_rng(seed(variant))
            # Only people who need not be scaled up by more than MAX_UPSCALE may stand in, and
            # only those who do not look like the person replaced: a bank cut from the
            # dataset holds the same walker in other frames.
            at_scale = [k for k, (_, m) in enumerate(self.bank) if mask_height(m) * MAX_UPSCALE >= decision.box[3] - decision.box[1]]
            own = look_of(image, mask)
            usable = [k for k in at_scale if cv2.compareHist(own, self._bank_looks()[k], cv2.HISTCMP_BHATTACHARYYA) >= MIN_LOOK_DISTANCE]
            if not usable:
                dummy = image.copy()
                pr = new_pair(variant, "appearance", [p], dummy, np.zeros_like(mask), attributes=["identity"], prompt_id="identity")
                pr.drop_reason = "no_bank_person" if not self.bank else "no_bank_person_at_scale" if not at_scale else "no_other_bank_person"
                out.append(pr)
                continue
            crop, cmask = self.bank[usable[int(rng.integers(len(usable)))]]
            edited, pm = paste_person(base, crop, cmask, decision.box, flip=bool(rng.integers(2)), source_box=None)
            out.append(new_pair(variant, "appearance", [p], edited, hole | pm, attributes=["identity"], prompt_id="identity",
                                prompt_version=self.prompts.appearance_version,
                                saliency={"person": saliency(image, mask), "edited": saliency(edited, pm)}))
            out[-1].real_fill_share, out[-1].clone = share, clone
        return out

    def _bank_looks(self) -> list:
        if self._looks is None:
            self._looks = [look_of(crop, m) for crop, m in self.bank]
        return self._looks

    def _contrast(self, image, p, person, new_pair):
        """The person's colours pulled towards (low) or pushed away from (high) the mean of a
        12 px ring around them, in CIELAB, on their own pixels only."""
        out = []
        mask = person.mask
        bx, by, bw, bh = cv2.boundingRect(mask)
        H, W = mask.shape[:2]
        pad = 13  # the ring's radius, and a pixel
        y0, y1, x0, x1 = max(0, by - pad), min(H, by + bh + pad), max(0, bx - pad), min(W, bx + bw + pad)
        mr = np.ascontiguousarray(mask[y0:y1, x0:x1])
        m = mr > 0
        ring = cv2.dilate(mr, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (25, 25))) > 0
        ring &= ~m
        # The change is made on the mask grown by a pixel, which the feathering fades out.
        m = cv2.dilate(mr, np.ones((3, 3), np.uint8)) > 0
        lab = cv2.cvtColor(np.ascontiguousarray(image[y0:y1, x0:x1]), cv2.COLOR_BGR2LAB).astype(np.float32)
        ref = lab[ring].mean(axis=0) if ring.any() else lab[m].mean(axis=0) if m.any() else lab.reshape(-1, 3).mean(axis=0)
        for level, k in (("low", 0.45), ("original", 1.0), ("high", 1.7)):
            if level == "original":
                edited, em = image.copy(), np.zeros_like(mask)
            else:
                l2 = lab.copy()
                l2[m] = ref + k * (lab[m] - ref)
                changed = image.copy()
                changed[y0:y1, x0:x1][m] = cv2.cvtColor(np.clip(l2, 0, 255).astype(np.uint8), cv2.COLOR_LAB2BGR)[m]
                edited = feathered(image, changed, mask)
                em = self._dilate(mask, 3)
            out.append(new_pair(f"contrast/{level}", "contrast", [p], edited, em, contrast=level,
                                saliency={"person": saliency(image, mask), "edited": saliency(edited, mask)}))
            out[-1].person_mask = mask
            if level != "original" and person.method == "box":
                out[-1].drop_reason = "no_person_mask"
        return out

    def _removal_hole(self, mask: np.ndarray, decision: Decision) -> np.ndarray:
        """What removal fills for one person (SPEC.md, "Pairs"): the mask, its convex hull
        (arms, the gap between the legs) and a box prior, grown in proportion to the person's
        height, and the contact shadow under the feet."""
        ys, xs = np.nonzero(mask)
        if len(ys) == 0 or self.removal_grow <= 0:
            return self._dilate(mask)
        x0, y0, x1, y1 = decision.box
        h, w = y1 - y0, x1 - x0
        hull = np.zeros_like(mask)
        cv2.fillConvexPoly(hull, cv2.convexHull(np.stack([xs, ys], axis=1).astype(np.int32)), 255)
        # A box prior: the middle 70% of the box's width, top to bottom, is the person whatever
        # the mask says (a segmenter given a crop of several people may outline a neighbour).
        cv2.rectangle(hull, (int(round(x0 + 0.15 * w)), int(round(y0))), (int(round(x1 - 0.15 * w)) - 1, int(round(y1)) - 1), 255, -1)
        hole = self._dilate(mask | hull, max(self.dilate_px, self.removal_min_px, int(round(self.removal_grow * h))))
        u, v = decision.contact_px if decision.contact_px is not None else ((x0 + x1) / 2.0, y1)
        cv2.ellipse(hole, (int(round(u)), int(round(v))), (int(round(0.6 * w)), max(2, int(round(0.04 * h)))), 0, 0, 360, 255, -1)
        return hole

    def _verify(self, original, pr: Pair, verdicts: dict, scene: Scene):
        if pr.drop_reason:
            return
        check = self._dilate(pr.mask, _codec.VERIFY_DILATE_PX) if pr.mask.any() else pr.mask
        difference = changed_pixels(original, pr.edited)
        pr.psnr_outside_mask = psnr_outside(original, pr.edited, check, difference)
        pr.seam = seam_ratio(pr.edited, pr.mask)
        if pr.psnr_outside_mask < MIN_PSNR_OUTSIDE:
            pr.drop_reason = "outside_mask_changed"
            return
        changed = difference[1] > 0
        if pr.person_mask is not None and (changed & ~(self._dilate(pr.person_mask, PERSON_EDGE_PX) > 0)).any():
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


