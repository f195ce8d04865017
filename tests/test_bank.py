"""The person bank from the dataset's own people (issue 15, part 6): `python -m
salsa_workers.bank` on a built dataset writes cutouts by the bank rule with their manifest,
the same folder twice; a build reads it as `[bank] source = "folder"`; a bank person is never
scaled up by more than 1.25x, and without one at scale the variant is dropped as
`no_bank_person_at_scale`; folders without provenance are refused."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from salsa_workers import bank
from salsa_workers.bank import rule

ROOT = Path(__file__).resolve().parents[1]


def pair_content(dataset: Path) -> dict:
    """pair id -> digests of its patch and mask, as the stock reader reads them (the file also
    records which worker made what, which differs with the number of workers)."""
    from mcap.reader import make_reader

    ids, parts = {}, {}
    with open(dataset / "pairs.mcap", "rb") as f:
        for _, ch, m in make_reader(f).iter_messages():
            if ch.topic == "/salsa/pairs":
                n = int.from_bytes(m.data[:4], "little")
                ids[m.sequence] = m.data[4:4 + n].decode()
            elif ch.topic in ("/salsa/pairs/patch", "/salsa/pairs/mask"):
                parts.setdefault(m.sequence, []).append(hashlib.sha256(bytes(m.data)).hexdigest())
    return {ids[s]: sorted(parts.get(s, [])) for s in ids}


def digest(folder: Path) -> str:
    h = hashlib.blake2b(digest_size=8)
    for f in sorted(folder.iterdir()):
        h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def dataset_bank(built_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("bank")
    runs = []
    for k in range(2):
        r = subprocess.run([sys.executable, "-m", "salsa_workers.bank", str(built_dataset), "--out", str(out / str(k)), "--frames", "20"],
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        runs.append(out / str(k))
    return runs


def test_the_bank_comes_from_the_datasets_people_by_the_rule(dataset_bank, built_dataset):
    first, second = dataset_bank
    assert digest(first) == digest(second), "the same dataset and models give the same folder"
    manifest = tomllib.loads((first / "manifest.toml").read_text())["person"]
    assert manifest, "the generated sidewalk has whole, unoccluded people"
    people = bank.folder_bank(first)
    assert len(people) == len(manifest)
    heights = [m.shape[0] for _, m in people]
    # The tallest boxes first (a mask may end a few pixels short of its box).
    assert all(a >= b - 8 for a, b in zip(heights, heights[1:])), heights
    for entry, (crop, mask) in zip(manifest, people):
        assert entry["source"].startswith("built.bag frame ") and entry["licence"]
        assert crop.shape[:2] == mask.shape and mask.shape[0] >= rule.BankRule().min_height_px
        # A cutout is a person's shape, not its box: the mask leaves the corners out.
        assert 0.3 <= (mask > 0).mean() < 0.95


def test_identity_variants_never_scale_a_person_up_more_than_the_rule(dataset_bank):
    from salsa_workers.models.editor import PatchMatchEditor, Prompts
    from salsa_workers.models.segment import PoseSegmenter
    from salsa_workers.models.ssdlite import SSDLiteDetector
    from salsa_workers.pairs import PairGenerator
    from salsa_workers.relevance import CameraModel, RelevanceConfig

    people = list(bank.folder_bank(dataset_bank[0]))
    cap = cv2.VideoCapture(str(ROOT.parent / "shared" / "data" / "vtest.avi"))
    ok, frame = cap.read()
    assert ok
    frame = cv2.resize(frame, (640, 480))
    # vtest's camera, as test_pairs.py assumes it.
    camera = CameraModel(640, 480, 600.0, 600.0, 320.0, 240.0, (0.0, 0.0, 7.0), (0.0, 0.5, 0.0), 0.0)
    waypoints = [[2.0 * i, 0.0, 0.0] for i in range(1, 9)]

    def identity(bank_people):
        gen = PairGenerator(SSDLiteDetector(0.3), PoseSegmenter(), PatchMatchEditor(), Prompts.load(),
                            relevance=RelevanceConfig(max_path_distance_m=1e3, max_range_m=1e3), bank=bank_people)
        r = gen.run(frame, waypoints, camera, "vtest.avi", 0, 0, 7)
        return [p for p in r.pairs + r.dropped if "identity" in p.attributes]

    # vtest's people (about 70 px here) are smaller than the sidewalk's: each identity variant
    # is made from a person scaled down.
    made = identity(people)
    assert len(made) == 2 and all(p.drop_reason != "no_bank_person_at_scale" for p in made), [p.drop_reason for p in made]
    # A bank of people too small to stand in for vtest's without being scaled up more than
    # 1.25x: the variants are dropped, not made from a blown-up cutout.
    small = [(cv2.resize(c, None, fx=0.3, fy=0.3, interpolation=cv2.INTER_AREA), cv2.resize(m, None, fx=0.3, fy=0.3, interpolation=cv2.INTER_NEAREST))
             for c, m in people]
    small = [(c, m) for c, m in small if m.shape[0] * rule.MAX_UPSCALE < min(p.boxes[0][3] - p.boxes[0][1] for p in made)]
    assert small
    dropped = identity(small)
    assert [p.drop_reason for p in dropped] == ["no_bank_person_at_scale"] * 2


def test_bank_folders_without_provenance_are_refused(tmp_path, dataset_bank):
    src = dataset_bank[0]
    (tmp_path / "a").mkdir()
    png = sorted(src.glob("*.png"))[0]
    (tmp_path / "a" / png.name).write_bytes(png.read_bytes())
    (tmp_path / "a" / "manifest.toml").write_text("")
    with pytest.raises(ValueError, match="not in"):
        bank.folder_bank(tmp_path / "a")
    (tmp_path / "a" / "manifest.toml").write_text(f'[[person]]\nfile = "{png.name}"\nsource = "here"\n')
    with pytest.raises(ValueError, match="`licence` is missing"):
        bank.folder_bank(tmp_path / "a")
    cv2.imwrite(str(tmp_path / "a" / png.name), np.zeros((20, 10, 3), np.uint8))
    (tmp_path / "a" / "manifest.toml").write_text(f'[[person]]\nfile = "{png.name}"\nsource = "here"\nlicence = "CC0"\n')
    with pytest.raises(ValueError, match="no alpha channel"):
        bank.folder_bank(tmp_path / "a")
    with pytest.raises(FileNotFoundError, match="bank.path"):
        bank.folder_bank(tmp_path / "nowhere")


def test_a_build_cuts_its_bank_from_its_own_people_first(make_bag, tmp_path):
    """`[worker.bank] source = "dataset"`: salsa build cuts the bank before the pairs, keeps
    it in the build's folder, and the identity variants come from it; one worker and two
    build the same pairs."""
    from conftest import run_salsa

    bag = make_bag("bankbuild", robot="jackal", scenario="sidewalk", seconds=6.0, camera_rate=10.0)
    config = tmp_path / "salsa.toml"
    config.write_text('[worker.bank]\nsource = "dataset"\n')
    built = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        r = run_salsa("build", bag, "--out", out, "--workers", str(workers), "--config", config)
        assert "cutting the person bank" in r.stderr
        built[workers] = out
    # The build's folder goes when it completes; its metadata (read by the stock reader) keeps
    # the bank's manifest.
    from mcap.reader import make_reader

    manifests = []
    for out in built.values():
        assert not (out / ".build").exists()
        with open(out / "pairs.mcap", "rb") as f:
            meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
        build = next(v for k, v in meta.items() if "bank_manifest" in v)
        people = tomllib.loads(build["bank_manifest"])["person"]
        assert people and all("bankbuild.bag frame" in p["source"] for p in people)
        assert '"dataset"' in build["worker_config"]
        manifests.append(build["bank_manifest"])
    assert manifests[0] == manifests[1]
    assert pair_content(built[1]) == pair_content(built[2])
    # Each identity variant is made from the bank or dropped by its rule; none for want of
    # a bank. (This short bag's relevant people are one tall walker, whom the bank holds
    # and must not stand in for himself; its other people are too small to scale up.)
    made = sum('"identity"' in line for line in run_salsa("inspect", "pairs", built[2], "--json").stdout.splitlines())
    report = tmp_path / "report"
    run_salsa("report", built[2], "--out", report, check=False)
    drops = json.loads((report / "report.json").read_text())["drops"]
    assert "no_bank_person" not in drops
    assert made + drops.get("no_other_bank_person", 0) + drops.get("no_bank_person_at_scale", 0) > 0, drops


def test_video_cutouts_leave_the_floor_behind():
    """The video bank's people (vtest.avi) without the patch of floor their shadow put in the
    difference mask, judged by mediapipe's selfie segmenter, which the bank does not use: of each
    cutout's lowest quarter, the share it does not call person was 0.13-0.62 (0.37 on average)
    before the shadow rule and is 0.02-0.36 (0.14) now, while each cutout still holds at least
    0.80 of what it calls the person (as before, within 0.02)."""
    from salsa_testkit.people import default_video
    from salsa_workers.models.judge import SelfieRemainsJudge

    selfie = SelfieRemainsJudge()
    floor, body = [], []
    for crop, mask in bank.person_bank(default_video(), 12):
        h, w = crop.shape[:2]
        # The segmenter sees the person with some of the scene around them, as in a photo.
        padded = cv2.copyMakeBorder(crop, h // 4, h // 4, w, w, cv2.BORDER_REPLICATE)
        person = selfie.person_pixels(padded, (0, 0, padded.shape[1], padded.shape[0]))[h // 4:h // 4 + h, w:2 * w]
        feet = np.zeros((h, w), bool)
        feet[int(0.75 * h):] = True
        kept = mask > 0
        floor.append(float((kept & feet & ~person).sum() / max(1, (kept & feet).sum())))
        body.append(float((kept & person).sum() / max(1, person.sum())))
    assert np.mean(floor) <= 0.2 and max(floor) <= 0.45, floor
    assert min(body) >= 0.75, body
