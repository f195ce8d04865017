"""The golden datasets (tests/fixtures/datasets/<format>/, README.md there): records as salsa
binaries of released formats wrote them. Python's reader and `salsa inspect` must read them as
the `mcap` package's stock ros1 decoder does (`expected.json`, written by make_golden.py), and
rebuild each edited scene from the original and the stored patch."""

from __future__ import annotations

import io
import json
import math
import zlib
from pathlib import Path

import numpy as np
import pytest
from conftest import run_salsa
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory
from PIL import Image

from salsa_workers.reader import open_dataset

GOLDEN = Path(__file__).parent / "fixtures" / "datasets"
FORMATS = ("2.1", "3.0")


def expected(fmt: str, file: str, topic: str) -> list[dict]:
    data = json.loads((GOLDEN / fmt / "expected.json").read_text())
    return [m["value"] for m in data[file] if m["topic"] == topic]


def same(a, b) -> bool:
    """Equal numbers, both unknown (None or NaN), or equal lists of them."""
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    unknown = lambda v: v is None or (isinstance(v, float) and math.isnan(v))  # noqa: E731
    return (unknown(a) and unknown(b)) or a == b


@pytest.mark.parametrize("fmt", FORMATS)
def test_the_reader_reads_a_released_dataset_as_the_stock_decoder_does(fmt):
    ds = open_dataset(GOLDEN / fmt)
    want = expected(fmt, "pairs.mcap", "/salsa/pairs")
    patches = expected(fmt, "pairs.mcap", "/salsa/pairs/patch")
    pairs = list(ds.pairs())
    assert len(pairs) == len(want) == 3
    assert sorted(p["kind"] for p in pairs) == ["appearance", "contrast", "object"]
    for p, w, patch in zip(pairs, want, patches):
        m = p["meta"]
        for key in ("pair_id", "bag", "frame_index", "stamp_ns", "variant", "kind", "attributes", "path_distance", "seed",
                    "psnr_outside_mask", "verified", "worker_id", "seam", "real_fill_share", "off_surface_share", "cloned_share"):
            # A field its format did not have reads as unknown (None).
            assert same(m[key], w.get(key)), (fmt, key, m[key], w.get(key))
        assert same([v for b in m["boxes"] for v in b], w["boxes"])
        assert (m["category"] or "", m["contrast"] or "") == (w["category"], w["contrast"])
        assert m["backends"] == json.loads(w["backends_json"])
        assert same([m["saliency"]["person"], m["saliency"]["edited"]], [w["saliency_person"], w["saliency_edited"]])
        rect = m["patch"]
        assert [rect["x"], rect["y"], rect["width"], rect["height"]] == [w["patch_x"], w["patch_y"], w["patch_width"], w["patch_height"]]
        # The edited scene is the original with the stored patch pasted, and nothing else.
        x, y, pw, ph = rect["x"], rect["y"], rect["width"], rect["height"]
        outside = np.ones(p["mask"].shape, bool)
        outside[y:y + ph, x:x + pw] = False
        assert np.array_equal(p["edited"][outside], p["original"][outside])
        assert patch["data"]["bytes"] > 0 and not np.array_equal(p["edited"], p["original"])
    frame = expected(fmt, "frames.mcap", "/salsa/frames")[0]
    f = ds.frames()[0]
    assert (f["bag"], f["index"], f["stamp_ns"], f["oracle_index"]) == (frame["bag"], frame["index"], frame["stamp_ns"], frame["oracle_index"])
    assert same([f["clearance"], f["weight"]], [frame["clearance"], frame["weight"]])
    camera = expected(fmt, "frames.mcap", "/salsa/camera/compressed")[0]["data"]
    with open(GOLDEN / fmt / "frames.mcap", "rb") as fh:
        jpeg = next(v.data for _, c, _, v in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages() if c.topic == "/salsa/camera/compressed")
    assert zlib.crc32(jpeg) == camera["crc32"]
    # The reader's image (RGB) is that JPEG, as another decoder (PIL) decodes it, to within
    # the decoders' rounding.
    pil = np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB")).astype(int)
    assert np.abs(pil - f["image"].astype(int)).mean() < 0.5


def test_a_released_build_and_the_next_give_the_same_people():
    """The 2.1 and 3.0 golden datasets are one bag built with one configuration by the
    binaries of those formats: JSON text in one, typed messages in the other, the same people
    for the reader (the fields 2.1 did not record read as unknown)."""
    old, new = (open_dataset(GOLDEN / fmt).frames()[0]["people"] for fmt in FORMATS)
    assert new and len(old) == len(new)
    for a, b in zip(old, new):
        assert (a["box"], a["relevant"], a["reason"], a["ground"], a["judged"]) == (b["box"], b["relevant"], b["reason"], b["ground"], b["judged"])
        assert [o["category"] for o in a["objects"]] == [o["category"] for o in b["objects"]]
    stored = expected("3.0", "pairs.mcap", "/salsa/people")[0]["people"]
    assert [p["relevant"] for p in stored] == [p["relevant"] for p in new]


@pytest.mark.parametrize("fmt", FORMATS)
def test_inspect_shows_a_released_dataset_as_the_reader_does(fmt):
    shown = [json.loads(line) for line in run_salsa("inspect", "pairs", "--json", GOLDEN / fmt).stdout.splitlines()]
    metas = [p["meta"] for p in open_dataset(GOLDEN / fmt).pairs()]
    assert [s["pair_id"] for s in shown] == [m["pair_id"] for m in metas]
    for s, m in zip(shown, metas):
        assert all(same(s[k], m[k]) for k in ("seam", "real_fill_share", "off_surface_share", "cloned_share", "psnr_outside_mask")), (s, m)
