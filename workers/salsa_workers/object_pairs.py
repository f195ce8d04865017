"""Person-object pairs (SPEC.md, "Pairs"): the relevant people removed and a static object
drawn where each stood, at its real height through the camera model at that distance. With 3
or more relevant people, one pair per category with all of them replaced at once; with 1 or
2, 7 pairs, each replacing one person (in turn) with a category drawn at random."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from .bystanders import Scene
from .measures import saliency
from .models.editor import CATEGORIES, Prompts
from .models.scene import person_side_light
from .relevance import CameraModel, Decision
from .removal import Removal

if TYPE_CHECKING:
    from ._codec import PlacedObject


def place(editor, prompts: Prompts, image, decision: Decision, camera: CameraModel, variant: str, category: str, rng,
          jpeg_quality: int | None, light_side: float | None) -> tuple[np.ndarray, np.ndarray, PlacedObject]:
    """The object drawn at the person's ground contact, its real height through the camera
    model at that distance; and the record of it (SPEC.md, "Pairs": `objects`)."""
    assert decision.ground is not None, "relevant people have a ground contact"
    gx, gy = decision.ground
    p = np.array([gx, gy, -camera.base_height_m])
    pc = camera.rotation().T @ (p - np.asarray(camera.mount_xyz))
    px_per_m = camera.fy / max(pc[0], 0.3)
    x0, _, x1, y1 = decision.box
    foot = decision.contact_px if decision.contact_px is not None else ((x0 + x1) / 2.0, y1)
    edited, mask, drawn = editor.place_object(image, category, foot, px_per_m, rng, jpeg_quality, light_side)
    height_m = float(drawn.get("height_m", prompts.objects[category]["height_m"]))
    record: PlacedObject = {"variant": variant, "category": category, "height_m": round(height_m, 4),
                            "height_px": round(height_m * px_per_m, 2), "distance_m": round(float(pc[0]), 4), "source": str(drawn["source"])}
    return edited, mask, record


def object_pairs(image: np.ndarray, relevant: list[int], decisions: list[Decision], scene: Scene, camera: CameraModel, remove: Removal,
                 seed: Callable[[str], int], new_pair, editor, prompts: Prompts, jpeg_quality: int | None) -> list:
    """The frame's 7 object pairs; each replaced person's record gains what was drawn."""
    masks = scene.masks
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
            edited, om, drawn = place(editor, prompts, edited, decisions[i], camera, variant, category, rng, jpeg_quality, light_sides[i])
            # The object stands behind whoever stands nearer the camera than it.
            front = scene.in_front(people, decisions[i], om)
            if front is not None and (om & front).any():
                edited = np.where((front > 0)[..., None], before, edited)
                om &= ~front
            decisions[i].objects.append(drawn)
            mask |= om
        pairs.append(new_pair(variant, "object", list(people), edited, mask, category=category, prompt_id=category,
                              prompt_version=prompts.objects_version,
                              saliency={"person": saliency(image, masks[people[0]]), "edited": saliency(edited, om)}))
        pairs[-1].removed, pairs[-1].hole, pairs[-1].real_fill_share, pairs[-1].clone = base, hole, share, clone
        pairs[-1].off_surface_share = off_surface
    return pairs
