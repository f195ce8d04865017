"""Builds the worker's pipeline (detector, segmenter, editor, judge, relevance, person bank) from a
config dict, by backend name. Unknown names and missing weights are errors that name the
config key."""

from __future__ import annotations

from typing import Any

from . import _codec
from .models.interfaces import Detector, Editor, Judge, Segmenter
from .relevance import RelevanceConfig

# Every key of every section, with its default: the one home of the workers' defaults. A key
# belongs to some backends only (say `imgsz`, YOLOv8's); the others ignore it. A key not here
# is an error that names it (`merged`).
_DETECTOR_KEYS: dict[str, Any] = {
    "score_threshold": 0.3,
    # SSDLite: a local frozen graph instead of the embedded one; YOLOv8: its .pt (required).
    "weights": None,
    # SSDLite also runs on tiles of this size, overlapping by these shares (0: whole frame only).
    "tile_px": 384, "tile_overlap": 0.5, "tile_overlap_x": 0.2,
    # YOLOv8.
    "imgsz": 640, "device": "cpu",
}
DEFAULTS: dict[str, dict[str, Any]] = {
    "detector": {"name": "ssdlite", **_DETECTOR_KEYS},
    # mediapipe-pose, grabcut, or sam2 (checkpoint and model_cfg; crop_context: SAM2 sees a
    # square this many times each person's box, 0 for the whole frame).
    "segmenter": {"name": "mediapipe-pose", "checkpoint": None, "model_cfg": "configs/sam2.1/sam2.1_hiera_t.yaml", "device": "cpu",
                  "crop_context": 1.5},
    # removal_grow: a removed person's hole is their mask, its narrow gaps closed, grown by
    # this share of their height and by removal_min_px at least, with the shadow they cast and
    # an ellipse under the feet (removal.py; removal_grow 0: the mask grown 6 px).
    # "exemplar": objects from the RGBA cutouts of real objects in the folder `exemplars`
    # (`<category>/<name>.png` and a manifest.toml of their sources and licences; unset: the
    # object bank shipped in the package), the renderer for categories without any;
    # "patchmatch": the renderer for all. "flux-fill": FLUX.1 Fill from `model_dir`.
    "editor": {"name": "exemplar", "patch_size": 3, "removal_grow": 0.05, "removal_min_px": 8, "exemplars": None,
               "model_dir": None, "steps": 28, "guidance_scale": 30.0, "size": 512, "device": "cpu"},
    # RelevanceConfig's fields (relevance.py), each defaulting there.
    "relevance": {},
    # Where identity variants take other people from (bank.py): "folder", the RGBA cutouts and
    # manifest.toml at `path`; "dataset", the dataset's own people, which `salsa build` cuts
    # into such a folder before the pairs; "video", people cut from a fixed-camera video at
    # `path` (or $SALSA_PERSON_BANK; a test fixture); without any, or with "none", identity
    # variants are dropped as no_bank_person, and as no_bank_person_at_scale where no bank
    # person is within 1.25x of the replaced person's height.
    "bank": {"source": "video", "path": None},
    # The second opinion of verification (SPEC.md, "Pairs"): "blazepose" (embedded; its
    # landmarks, visibility and IoU thresholds), "ssdlite" or "yolov8" (a detector of another
    # family than the build's, with the detector's keys and `min_score`), or "none".
    "judge": {"name": "blazepose", "min_landmarks": 8, "min_visibility": 0.5, "min_iou": 0.3, "min_score": _codec.VERIFY_SCORE, **_DETECTOR_KEYS},
    # Leftover limbs after a removal (`person_remains`): "mediapipe-selfie" (embedded; a person
    # remains when its person pixels touching the hole, within ring_px, less everyone else's,
    # are at least min_share of the hole) or "none".
    "remains": {"name": "mediapipe-selfie", "threshold": 0.5, "min_share": 0.04, "ring_px": 3},
}

DETECTORS = ("ssdlite", "yolov8")
SEGMENTERS = ("mediapipe-pose", "grabcut", "sam2")
EDITORS = ("patchmatch", "exemplar", "flux-fill")
JUDGES = ("blazepose", "ssdlite", "yolov8", "none")
REMAINS = ("mediapipe-selfie", "none")


def merged(config: dict | None) -> dict[str, dict[str, Any]]:
    """The defaults with the config's sections over them. An unknown section or key is an
    error that names it and the known ones."""
    from dataclasses import fields

    from .relevance import RelevanceConfig

    out: dict[str, dict[str, Any]] = {k: dict(v) for k, v in DEFAULTS.items()}
    known_relevance = {f.name for f in fields(RelevanceConfig)}
    for k, v in (config or {}).items():
        if k not in out:
            raise ValueError(f"config: unknown section [{k}] (known: {', '.join(sorted(out))})")
        if not isinstance(v, dict):
            raise ValueError(f"config: [{k}] must be a table, not {v!r}")
        known = known_relevance if k == "relevance" else set(out[k])
        for key in sorted(set(v) - known):
            raise ValueError(f"config: unknown key {k}.{key} (known in [{k}]: {', '.join(sorted(known))})")
        out[k].update(v)
    return out


def make_detector(d: dict[str, Any]) -> Detector:
    """The detector backend of a `[detector]` (or detector `[judge]`) section."""
    detector: Detector
    if d["name"] == "ssdlite":
        from .models.ssdlite import SSDLiteDetector

        detector = SSDLiteDetector(score_threshold=float(d["score_threshold"]), weights=d["weights"], tile_px=int(d["tile_px"]),
                                   tile_overlap=float(d["tile_overlap"]), tile_overlap_x=float(d["tile_overlap_x"]))
    elif d["name"] == "yolov8":
        from .models.production import YOLOv8Detector

        detector = YOLOv8Detector(weights=d["weights"], score_threshold=float(d["score_threshold"]), imgsz=int(d["imgsz"]), device=d["device"])
    else:
        raise ValueError(f"config detector.name = {d['name']!r}: available {', '.join(DETECTORS)}")
    return detector


def resolved(config: dict | None) -> dict[str, dict[str, Any]]:
    """merged(config) with the defaults that depend on the installation filled in: the
    exemplar editor's object bank shipped in the package, the person bank's video from
    $SALSA_PERSON_BANK. What a worker is built from and what its identity records are this."""
    from .bank import configured_video
    from .models.editor import SHIPPED_OBJECT_BANK

    c = merged(config)
    if c["editor"]["name"] == "exemplar" and not c["editor"]["exemplars"]:
        c["editor"]["exemplars"] = str(SHIPPED_OBJECT_BANK)
    if c["bank"].get("source") == "video":
        video = configured_video(c["bank"].get("path"))
        c["bank"]["path"] = str(video) if video else None
    return c


def build(config: dict | None = None):
    from .models.editor import PatchMatchEditor, Prompts
    from .pairs import PairGenerator

    c = resolved(config)
    segmenter: Segmenter
    editor: Editor
    detector = make_detector(c["detector"])
    s = c["segmenter"]
    if s["name"] == "mediapipe-pose":
        from .models.segment import PoseSegmenter

        segmenter = PoseSegmenter()
    elif s["name"] == "grabcut":
        from .models.segment import GrabCutSegmenter

        segmenter = GrabCutSegmenter()
    elif s["name"] == "sam2":
        from .models.production import SAM2Segmenter

        segmenter = SAM2Segmenter(checkpoint=s["checkpoint"], model_cfg=s["model_cfg"], device=s["device"], crop_context=float(s["crop_context"]))
    else:
        raise ValueError(f"config segmenter.name = {s['name']!r}: available {', '.join(SEGMENTERS)}")
    e = c["editor"]
    prompts = Prompts.load()
    if e["name"] == "patchmatch":
        editor = PatchMatchEditor(prompts, patch_size=int(e["patch_size"]))
    elif e["name"] == "exemplar":
        from .models.editor import ExemplarEditor

        editor = ExemplarEditor(e["exemplars"], prompts, patch_size=int(e["patch_size"]))
    elif e["name"] == "flux-fill":
        from .models.production import FluxFillEditor

        editor = FluxFillEditor(prompts, model_dir=e["model_dir"], steps=int(e["steps"]), guidance_scale=float(e["guidance_scale"]), size=int(e["size"]),
                                device=e["device"])
    else:
        raise ValueError(f"config editor.name = {e['name']!r}: available {', '.join(EDITORS)}")
    bank: list = []
    source = c["bank"]["source"]
    if source == "video":
        from pathlib import Path

        from .bank import person_bank

        if c["bank"]["path"]:
            bank = list(person_bank(Path(c["bank"]["path"])))
    elif source == "folder":
        from pathlib import Path

        from .bank import folder_bank

        if not c["bank"]["path"]:
            raise ValueError("config bank.path is not set: bank.source = \"folder\" reads the person cutouts and manifest.toml there")
        bank = list(folder_bank(Path(c["bank"]["path"])))
    elif source == "dataset":
        raise ValueError("config bank.source = \"dataset\" is made by `salsa build` before the pairs (or `python -m salsa_workers.bank "
                         "DATASET --out DIR`); a worker reads the result as bank.source = \"folder\", bank.path = DIR")
    elif source not in (None, "none"):
        raise ValueError(f"config bank.source = {source!r}: available folder, dataset, video, none")
    j = c["judge"]
    judge: Judge | None = None
    if j["name"] == "blazepose":
        from .models.judge import BlazePoseJudge

        judge = BlazePoseJudge(min_landmarks=int(j["min_landmarks"]), min_visibility=float(j["min_visibility"]), min_iou=float(j["min_iou"]))
    elif j["name"] in ("ssdlite", "yolov8"):
        from .models.judge import DetectorJudge
        from .pairs import VERIFY_IOU

        if j["name"] == detector.name.split("-")[0]:
            raise ValueError(f"config judge.name = {j['name']!r}: the judge must be another model than the detector")
        judge = DetectorJudge(make_detector(j), float(j["min_score"]), VERIFY_IOU)
    elif j["name"] != "none":
        raise ValueError(f"config judge.name = {j['name']!r}: available {', '.join(JUDGES)}")
    r = c["remains"]
    remains = None
    if r["name"] == "mediapipe-selfie":
        from .models.judge import SelfieRemainsJudge

        remains = SelfieRemainsJudge(threshold=float(r["threshold"]), min_share=float(r["min_share"]), ring_px=int(r["ring_px"]))
    elif r["name"] != "none":
        raise ValueError(f"config remains.name = {r['name']!r}: available {', '.join(REMAINS)}")
    return PairGenerator(detector, segmenter, editor, prompts, relevance=RelevanceConfig(**c["relevance"]), bank=bank, judge=judge,
                         removal_grow=float(e["removal_grow"]), removal_min_px=int(e["removal_min_px"]), remains=remains)
