"""Builds the worker's pipeline (detector, segmenter, editor, judge, relevance, person bank) from a
config dict, by backend name. Unknown names and missing weights are errors that name the
config key."""

from __future__ import annotations

from typing import Any

from .models.interfaces import Detector, Editor, Judge, Segmenter
from .relevance import RelevanceConfig

DEFAULTS: dict[str, dict[str, Any]] = {
    "detector": {"name": "ssdlite", "score_threshold": 0.3, "weights": None, "tile_px": 384, "tile_overlap": 0.5, "tile_overlap_x": 0.2},
    "segmenter": {"name": "mediapipe-pose"},
    # removal_grow: a removed person's hole is their mask and its convex hull grown by this
    # share of their height, and by removal_min_px at least, with the contact shadow under the
    # feet (removal_grow 0: the mask grown 6 px).
    # "exemplar": objects from the RGBA cutouts of real objects in the folder `exemplars`
    # (`<category>/<name>.png` and a manifest.toml of their sources and licences; none ship),
    # the renderer for categories without any.
    "editor": {"name": "patchmatch", "patch_size": 3, "removal_grow": 0.05, "removal_min_px": 8, "exemplars": None},
    "relevance": {},
    # Where identity variants take other people from (bank.py): "folder", the RGBA cutouts and
    # manifest.toml at `path`; "dataset", the dataset's own people, which `salsa build` cuts
    # into such a folder before the pairs; "video", people cut from a fixed-camera video at
    # `path` (or $SALSA_PERSON_BANK; a test fixture); without any, or with "none", identity
    # variants are dropped as no_bank_person, and as no_bank_person_at_scale where no bank
    # person is within 1.25x of the replaced person's height.
    "bank": {"source": "video", "path": None},
    # The second opinion of verification (SPEC.md, "Pairs"): "blazepose" (embedded),
    # "ssdlite" or "yolov8" (a detector of another family than the build's, with its
    # `weights` and `score_threshold`), or "none".
    "judge": {"name": "blazepose"},
}

DETECTORS = ("ssdlite", "yolov8")
SEGMENTERS = ("mediapipe-pose", "grabcut", "sam2")
EDITORS = ("patchmatch", "exemplar", "flux-fill")
JUDGES = ("blazepose", "ssdlite", "yolov8", "none")


def merged(config: dict | None) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {k: dict(v) for k, v in DEFAULTS.items()}
    for k, v in (config or {}).items():
        if k not in out:
            raise ValueError(f"config: unknown section [{k}] (known: {', '.join(sorted(out))})")
        out[k].update(v)
    return out


def make_detector(d: dict[str, Any]) -> Detector:
    """The detector backend of a `[detector]` (or detector `[judge]`) section."""
    detector: Detector
    if d["name"] == "ssdlite":
        from .models.ssdlite import SSDLiteDetector

        detector = SSDLiteDetector(score_threshold=float(d.get("score_threshold", 0.3)), weights=d.get("weights"), tile_px=int(d.get("tile_px", 384)),
                                   tile_overlap=float(d.get("tile_overlap", 0.5)), tile_overlap_x=float(d.get("tile_overlap_x", 0.2)))
    elif d["name"] == "yolov8":
        from .models.production import YOLOv8Detector

        detector = YOLOv8Detector(weights=d.get("weights"), score_threshold=float(d.get("score_threshold", 0.3)), imgsz=int(d.get("imgsz", 640)),
                                  device=d.get("device", "cpu"))
    else:
        raise ValueError(f"config detector.name = {d['name']!r}: available {', '.join(DETECTORS)}")
    return detector


def build(config: dict | None = None):
    from .models.editor import PatchMatchEditor, Prompts
    from .pairs import PairGenerator

    c = merged(config)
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

        segmenter = SAM2Segmenter(checkpoint=s.get("checkpoint"), model_cfg=s.get("model_cfg", "configs/sam2.1/sam2.1_hiera_t.yaml"),
                                  device=s.get("device", "cpu"), crop_context=float(s.get("crop_context", 1.5)))
    else:
        raise ValueError(f"config segmenter.name = {s['name']!r}: available {', '.join(SEGMENTERS)}")
    e = c["editor"]
    prompts = Prompts.load()
    if e["name"] == "patchmatch":
        editor = PatchMatchEditor(prompts, patch_size=int(e["patch_size"]))
    elif e["name"] == "exemplar":
        from .models.editor import ExemplarEditor

        if not e.get("exemplars"):
            raise ValueError("config editor.exemplars is not set: the exemplar editor needs a folder of <category>/<name>.png cutouts and their manifest.toml")
        editor = ExemplarEditor(e["exemplars"], prompts, patch_size=int(e["patch_size"]))
    elif e["name"] == "flux-fill":
        from .models.production import FluxFillEditor

        editor = FluxFillEditor(prompts, model_dir=e.get("model_dir"), steps=int(e.get("steps", 28)),
                                guidance_scale=float(e.get("guidance_scale", 30.0)), size=int(e.get("size", 512)), device=e.get("device", "cpu"))
    else:
        raise ValueError(f"config editor.name = {e['name']!r}: available {', '.join(EDITORS)}")
    bank: list = []
    source = c["bank"].get("source")
    if source == "video":
        from .bank import configured_video, person_bank

        video = configured_video(c["bank"].get("path"))
        if video is not None:
            bank = list(person_bank(video))
    elif source == "folder":
        from pathlib import Path

        from .bank import folder_bank

        if not c["bank"].get("path"):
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

        judge = BlazePoseJudge(min_landmarks=int(j.get("min_landmarks", 8)), min_visibility=float(j.get("min_visibility", 0.5)),
                               min_iou=float(j.get("min_iou", 0.3)))
    elif j["name"] in ("ssdlite", "yolov8"):
        from .models.judge import DetectorJudge
        from .pairs import VERIFY_IOU, VERIFY_SCORE

        if j["name"] == detector.name.split("-")[0]:
            raise ValueError(f"config judge.name = {j['name']!r}: the judge must be another model than the detector")
        judge = DetectorJudge(make_detector(j), float(j.get("min_score", VERIFY_SCORE)), VERIFY_IOU)
    elif j["name"] != "none":
        raise ValueError(f"config judge.name = {j['name']!r}: available {', '.join(JUDGES)}")
    return PairGenerator(detector, segmenter, editor, prompts, relevance=RelevanceConfig(**c["relevance"]), bank=bank, judge=judge,
                         removal_grow=float(e.get("removal_grow", 0.05)), removal_min_px=int(e.get("removal_min_px", 8)))
