"""A built dataset read by Foxglove's own TypeScript readers (`@mcap/core`, `@foxglove/rosmsg`,
`@foxglove/rosmsg-serialization`, installed from npm into target/node-readers on first use;
tests/foxglove_read.mjs): every message of frames.mcap and pairs.mcap decodes from the
schemas in the file with every CRC checked, and what it says agrees with salsa's Python
reader: the same pairs with the same records, each patch PNG of its record's rectangle inside
its frame, the mask beside it, the camera images JPEGs of the frame's size."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["@mcap/core@2.2.2", "@foxglove/rosmsg@5.0.5", "@foxglove/rosmsg-serialization@2.0.4"]

# The readers come from npm on first use: the fast tier stays off the network.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def node_readers() -> Path:
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node and npm are not installed: Foxglove's TypeScript readers need them")
    where = ROOT / "target" / "node-readers"
    if not all((where / "node_modules" / p.rsplit("@", 1)[0]).exists() for p in PACKAGES):
        where.mkdir(parents=True, exist_ok=True)
        r = subprocess.run(["npm", "install", "--prefix", str(where), "--no-audit", "--no-fund", "--silent", *PACKAGES],
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"npm install {' '.join(PACKAGES)}: {r.stderr}"
    script = where / "foxglove_read.mjs"
    shutil.copyfile(Path(__file__).parent / "foxglove_read.mjs", script)  # resolves packages from its own folder
    return script


def read(script: Path, mcap: Path) -> dict:
    r = subprocess.run(["node", str(script), str(mcap)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_foxglove_reads_every_message_and_agrees_with_our_reader(node_readers, built_dataset):
    from salsa_workers.reader import open_dataset

    frames = read(node_readers, built_dataset / "frames.mcap")
    pairs = read(node_readers, built_dataset / "pairs.mcap")
    ds = open_dataset(built_dataset)
    ours = {p["pair_id"]: p["meta"] for p in ds.pairs()}

    assert frames["counts"]["/salsa/frames"] == len(ds.frames())
    images = frames["messages"]["/salsa/camera/compressed"]
    assert len(images) == len(ds.frames())
    width, height = ds.frames()[0]["image"].shape[1], ds.frames()[0]["image"].shape[0]
    assert all(m["message"]["data"]["format"] == "jpeg" and (m["message"]["data"]["width"], m["message"]["data"]["height"]) == (width, height)
               for m in images)
    assert "salsa.dataset" in frames["metadata"]

    records = pairs["messages"]["/salsa/pairs"]
    assert {r["message"]["pair_id"] for r in records} == set(ours) and len(records) == len(ours)
    patches = {m["sequence"]: m["message"] for m in pairs["messages"]["/salsa/pairs/patch"]}
    masks = {m["sequence"]: m["message"] for m in pairs["messages"]["/salsa/pairs/mask"]}
    for r in records:
        rec, meta = r["message"], ours[r["message"]["pair_id"]]
        assert (rec["bag"], rec["frame_index"], rec["variant"], rec["kind"]) == (meta["bag"], meta["frame_index"], meta["variant"], meta["kind"])
        assert rec["seam"] == pytest.approx(meta["seam"]) and rec["psnr_outside_mask"] == pytest.approx(meta["psnr_outside_mask"])
        assert rec["real_fill_share"] == pytest.approx(meta["real_fill_share"])
        rect = (rec["patch_x"], rec["patch_y"], rec["patch_width"], rec["patch_height"])
        assert rect == tuple(meta["patch"][k] for k in ("x", "y", "width", "height"))
        assert rect[0] + rect[2] <= width and rect[1] + rect[3] <= height
        for image in (patches[r["sequence"]], masks[r["sequence"]]):
            assert image["header"]["frame_id"] == rec["pair_id"]
            assert (image["data"]["format"], image["data"]["width"], image["data"]["height"]) == ("png", rect[2], rect[3])
    assert pairs["counts"]["/salsa/people"] == len(ds.frames()), "every frame's people, with or without pairs"
    # A frame's people are fields to Foxglove (salsa_msgs/Person, a value not known an empty
    # array), the very records salsa's reader gives.
    pairs_of_values = {"box", "ground", "contact_px"}
    lists = {"judged", "objects"}

    def as_ours(person: dict) -> dict:
        return {k: v if k in lists or k in pairs_of_values and v != [] else (v[0] if v else None) if isinstance(v, list) else v
                for k, v in person.items()}

    people = 0
    for m in pairs["messages"]["/salsa/people"]:
        rec = m["message"]
        theirs = [as_ours(p) for p in rec["people"]]
        assert theirs == ds.handle.frame_people(rec["bag"], rec["frame_index"]), (rec["bag"], rec["frame_index"])
        people += len(theirs)
    assert people > 0 and any(p["judged"] for m in pairs["messages"]["/salsa/people"] for p in m["message"]["people"])
    assert "salsa.build" in pairs["metadata"] and json.loads(pairs["metadata"]["salsa.build"]["counts"])
