"""Builds the worker's pipeline (detector, segmenter, editor, relevance, person bank) from a
config dict, by backend name. Unknown names and missing weights are errors that name the
config key."""

from __future__ import annotations

from .relevance import RelevanceConfig

DEFAULTS = {
    "detector": {"name": "ssdlite", "score_threshold": 0.3, "weights": None},
    "segmenter": {"name": "mediapipe-pose"},
    "editor": {"name": "patchmatch", "patch_size": 3},
    "relevance": {},
    # Where appearance variants take other people from: "vtest" is the person bank cut from
    # ../shared/data/vtest.avi (real people); with none, identity variants are dropped.
    "bank": {"source": "vtest"},
}

DETECTORS = ("ssdlite",)
SEGMENTERS = ("mediapipe-pose", "grabcut")
EDITORS = ("patchmatch",)


def merged(config: dict | None) -> dict:
    out = {k: dict(v) for k, v in DEFAULTS.items()}
    for k, v in (config or {}).items():
        if k not in out:
            raise ValueError(f"config: unknown section [{k}] (known: {', '.join(sorted(out))})")
        out[k].update(v)
    return out


def build(config: dict | None = None):
    from .models.editor import PatchMatchEditor, Prompts
    from .pairs import PairGenerator

    c = merged(config)
    d = c["detector"]
    if d["name"] == "ssdlite":
        from .models.ssdlite import SSDLiteDetector

        detector = SSDLiteDetector(score_threshold=float(d["score_threshold"]), weights=d.get("weights"))
    else:
        raise ValueError(f"config detector.name = {d['name']!r}: available {', '.join(DETECTORS)}")
    s = c["segmenter"]
    if s["name"] == "mediapipe-pose":
        from .models.segment import PoseSegmenter

        segmenter = PoseSegmenter()
    elif s["name"] == "grabcut":
        from .models.segment import GrabCutSegmenter

        segmenter = GrabCutSegmenter()
    else:
        raise ValueError(f"config segmenter.name = {s['name']!r}: available {', '.join(SEGMENTERS)}")
    e = c["editor"]
    if e["name"] != "patchmatch":
        raise ValueError(f"config editor.name = {e['name']!r}: available {', '.join(EDITORS)}")
    prompts = Prompts.load()
    editor = PatchMatchEditor(prompts, patch_size=int(e["patch_size"]))
    bank = []
    if c["bank"].get("source") == "vtest":
        from .scandgen.people import person_bank

        bank = list(person_bank())
    elif c["bank"].get("source") not in (None, "none"):
        raise ValueError(f"config bank.source = {c['bank']['source']!r}: available vtest, none")
    return PairGenerator(detector, segmenter, editor, prompts, relevance=RelevanceConfig(**c["relevance"]), bank=bank)
