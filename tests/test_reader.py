"""The Python reader (salsa_workers.reader, through the Rust `_codec.Dataset`) and the
PyTorch datasets, on a built dataset: what they return is checked against `salsa inspect`,
the stock MCAP reader and OpenCV's own decoding of the stored images."""

from __future__ import annotations

import json
import pickle

import cv2
import numpy as np
import pytest
from conftest import run_salsa
from mcap.reader import make_reader


@pytest.fixture(scope="module")
def inspected(built_dataset):
    pairs = [json.loads(l) for l in run_salsa("inspect", "pairs", built_dataset, "--json").stdout.splitlines()]
    frames = [json.loads(l) for l in run_salsa("inspect", "frames", built_dataset, "--json").stdout.splitlines()]
    return pairs, frames


def stored_images(built_dataset):
    """pair id -> (patch PNG, mask PNG) bytes, and (bag, index) -> JPEG, with the stock reader."""
    def data(msg):  # CompressedImage: seq, stamp (8), frame_id, format, data
        at = 12
        for _ in range(2):
            at += 4 + int.from_bytes(msg[at:at + 4], "little")
        return msg[at + 4:]
    pngs, jpegs = {}, {}
    with open(built_dataset / "pairs.mcap", "rb") as f:
        seqs = {}
        for _, ch, m in make_reader(f).iter_messages():
            seqs.setdefault(m.sequence, {})[ch.topic] = bytes(m.data)
    for s in seqs.values():
        if "/salsa/pairs" in s:
            n = int.from_bytes(s["/salsa/pairs"][:4], "little")
            pngs[s["/salsa/pairs"][4:4 + n].decode()] = (data(s["/salsa/pairs/patch"]), data(s["/salsa/pairs/mask"]))
    with open(built_dataset / "frames.mcap", "rb") as f:
        seqs = {}
        for _, ch, m in make_reader(f).iter_messages():
            seqs.setdefault(m.sequence, {})[ch.topic] = bytes(m.data)
    for s in seqs.values():
        rec = s["/salsa/frames"]
        n = int.from_bytes(rec[:4], "little")
        jpegs[(rec[4:4 + n].decode(), int.from_bytes(rec[4 + n:8 + n], "little"))] = data(s["/salsa/camera/compressed"])
    return pngs, jpegs


def test_pairs_by_position_id_and_filter(built_dataset, inspected):
    from salsa_workers.reader import open_dataset

    pairs, frames = inspected
    ds = open_dataset(built_dataset)
    every = ds.pairs()
    assert len(every) == len(pairs) and every.ids() == [p["pair_id"] for p in pairs]
    assert len(ds.pairs(kind="object")) == sum(p["kind"] == "object" for p in pairs)
    cat = next(p["category"] for p in pairs if p["category"])
    assert ds.pairs(category=cat).ids() == [p["pair_id"] for p in pairs if p["category"] == cat]
    assert len(ds.pairs(attribute="identity")) == sum("identity" in p["attributes"] for p in pairs)
    tiers = {(f["bag"], f["index"]): f["tier"] for f in frames}
    assert len(ds.pairs(tier="SLOW_AVOID")) == sum(tiers[(p["bag"], p["frame_index"])] == "SLOW_AVOID" for p in pairs)
    pngs, jpegs = stored_images(built_dataset)
    by_frame = {(f["bag"], f["index"]): f for f in frames}
    for i in (0, len(every) // 2, len(every) - 1):
        p = every[i]
        q = every.by_id(pairs[i]["pair_id"])
        assert p["pair_id"] == q["pair_id"] == pairs[i]["pair_id"] and p["meta"] == q["meta"]
        assert {k: v for k, v in p["meta"].items() if k != "worker_id"} == {k: v for k, v in pairs[i].items() if k != "worker_id"}
        patch = cv2.cvtColor(cv2.imdecode(np.frombuffer(pngs[p["pair_id"]][0], np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        mask = cv2.imdecode(np.frombuffer(pngs[p["pair_id"]][1], np.uint8), cv2.IMREAD_UNCHANGED)
        x, y, w, h = (p["meta"]["patch"][k] for k in ("x", "y", "width", "height"))
        assert np.array_equal(p["edited"][y:y + h, x:x + w], patch) and np.array_equal(p["mask"][y:y + h, x:x + w], mask)
        outside = np.ones(p["mask"].shape, bool)
        outside[y:y + h, x:x + w] = False
        # SPEC.md, "Patches": outside the patch the edited scene is the reader's original.
        assert np.array_equal(p["edited"][outside], p["original"][outside]) and not p["mask"][outside].any()
        original = cv2.cvtColor(cv2.imdecode(np.frombuffer(jpegs[(p["bag"], p["frame_index"])], np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        assert p["original"].shape == original.shape == (720, 1280, 3)
        assert np.abs(p["original"].astype(int) - original).mean() < 1.0  # two JPEG decoders
        f = by_frame[(p["bag"], p["frame_index"])]
        assert np.allclose(p["waypoints"], f["waypoints"], atol=1e-6) and p["tier"] == f["tier"] and p["weight"] == f["weight"]
        w = np.asarray(f["waypoints"])
        assert np.allclose(p["waypoints_omnivla"], np.stack([w[:, 0] / 0.38, w[:, 1] / 0.38, np.cos(w[:, 2]), np.sin(w[:, 2])], 1), atol=1e-5)
        assert np.allclose(np.cumsum(p["waypoints_deltas"][:, :2], 0), w[:, :2], atol=1e-5)
    with pytest.raises(KeyError, match="no pair"):
        every.by_id("nope")
    with pytest.raises(IndexError):
        every[len(every)]


def test_frames_in_time_order_with_labels_and_people(built_dataset, inspected):
    from salsa_workers.reader import open_dataset

    _, frames = inspected
    view = open_dataset(built_dataset).frames()
    got = list(view)
    assert [(g["bag"], g["index"]) for g in got] == [(f["bag"], f["index"]) for f in frames]
    for g, f in zip(got, frames):
        assert g["image"].shape == (720, 1280, 3) and g["people"] == f["people"]
        assert g["tier"] == f["tier"] and g["clearance"] == f["clearance"]
        assert (g["target"] is None) == (f["target"] is None)


def test_not_a_dataset(tmp_path):
    from salsa_workers.reader import open_dataset

    with pytest.raises(FileNotFoundError, match="not a salsa dataset"):
        open_dataset(tmp_path)


@pytest.mark.slow
def test_pytorch_datasets_in_a_dataloader_with_workers(built_dataset, inspected):
    import torch

    from salsa_workers.torch_data import FrameDataset, PairDataset, collate

    pairs, frames = inspected
    ds = PairDataset(built_dataset, kind="object")
    pickle.loads(pickle.dumps(ds))  # what DataLoader workers receive
    loader = torch.utils.data.DataLoader(ds, batch_size=4, num_workers=2, collate_fn=collate)
    seen = []
    for batch in loader:
        b = len(batch["pair_id"])
        assert batch["original"].shape == (b, 3, 720, 1280) and batch["original"].dtype == torch.uint8
        assert batch["edited"].shape == (b, 3, 720, 1280) and batch["mask"].shape == (b, 720, 1280)
        assert batch["waypoints"].shape == (b, 8, 3) and batch["waypoints_omnivla"].shape == (b, 8, 4)
        assert batch["weight"].shape == (b,)
        seen += batch["pair_id"]
    assert seen == [p["pair_id"] for p in pairs if p["kind"] == "object"]
    frames_loader = torch.utils.data.DataLoader(FrameDataset(built_dataset), batch_size=5, num_workers=2, collate_fn=collate)
    n = 0
    for batch in frames_loader:
        assert batch["image"].shape[1:] == (3, 720, 1280) and batch["target"].shape[1:] == (8, 3)
        assert batch["target_known"].tolist() == [t is not None for t in (frames[n + i]["target"] for i in range(len(batch["index"])))]
        n += len(batch["index"])
    assert n == len(frames)
