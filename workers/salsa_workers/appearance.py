"""Appearance variants of the most relevant person (SPEC.md, "Pairs"): clothing recoloured on
the person's own pixels, pose (the person mirrored over the filled background) and identity
(another real person of the bank at the same place and height); with a generative editor,
the person redrawn under each attribute's prompt inside their mask."""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from . import _codec
from .bank.rule import MAX_UPSCALE, MIN_LOOK_DISTANCE, look_of, mask_height
from .masks import grow
from .measures import saliency
from .models.editor import Prompts
from .person_edits import dye, feathered, garments, paste_person, with_fringe
from .relevance import Decision
from .removal import Removal

PERSON_EDGE_PX = _codec.PERSON_EDGE_PX
COLOURS = {"red": (200, 40, 40), "yellow": (225, 200, 40), "white": (225, 225, 225), "green": (40, 150, 60), "blue": (40, 80, 200),
           "orange": (235, 120, 30)}
TROUSERS = {"black trousers": (30, 30, 30), "blue jeans": (60, 80, 130), "grey trousers": (120, 120, 125), "a dark skirt": (45, 35, 50)}


class Appearance:
    """The appearance stage: `bank` holds (crop BGR, mask) of other real people."""

    def __init__(self, editor, prompts: Prompts, bank: list):
        self.editor, self.prompts, self.bank = editor, prompts, bank
        self._looks: list | None = None  # each bank person's colour histogram, when first needed

    def bank_looks(self) -> list:
        if self._looks is None:
            self._looks = [look_of(crop, m) for crop, m in self.bank]
        return self._looks

    def pairs(self, image: np.ndarray, p: int, decision: Decision, person, remove: Removal, seed: Callable[[str], int], new_pair) -> list:
        if hasattr(self.editor, "edit_person"):
            return self._generative(image, p, person, seed, new_pair)
        out = []
        mask = person.mask
        attrs = self.prompts.appearance
        # Clothing: the jacket and trousers recoloured in CIELAB, shading (L) kept.
        rng = np.random.default_rng(seed("appearance/clothing"))
        jacket = attrs["clothing"]["colours"][int(rng.integers(len(attrs["clothing"]["colours"])))]
        legs = attrs["clothing"]["trousers"][int(rng.integers(len(attrs["clothing"]["trousers"])))]
        upper, lower = garments(image, mask, decision.box)
        # With each garment's fringe the mask missed (a segmenter's edge lies a pixel or two
        # inside the silhouette): pixels within 2 px of it, of the person's mask grown by as
        # much, that have nearly the garment's colour. The recolouring fades in across the
        # result's edge and stays inside the mask grown by PERSON_EDGE_PX.
        near_person = grow(mask, 2) > 0
        grown_upper = with_fringe(image, upper, near_person)
        grown_lower = with_fringe(image, lower, near_person) & ~grown_upper
        # Each garment with its rim, the pixels that mix it with the background.
        edited, upper_changed = dye(image, grown_upper, COLOURS[jacket], near_person & ~grown_lower)
        edited, lower_changed = dye(edited, grown_lower, TROUSERS[legs], near_person & ~upper_changed)
        bands = ((upper_changed | lower_changed) * 255).astype(np.uint8)
        edited = feathered(image, edited, bands)
        m = grow(bands, 3)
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
            usable = [k for k in at_scale if cv2.compareHist(own, self.bank_looks()[k], cv2.HISTCMP_BHATTACHARYYA) >= MIN_LOOK_DISTANCE]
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

    def _generative(self, image, p, person, seed, new_pair) -> list:
        """With a generative editor: the person redrawn under each attribute's prompt, inside
        their mask grown by PERSON_EDGE_PX."""
        out = []
        attrs = self.prompts.appearance
        mask = person.mask
        region = grow(mask, PERSON_EDGE_PX)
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
