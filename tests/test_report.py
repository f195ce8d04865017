"""`salsa report` on a built dataset: report.json cross-checked against figures this test
computes itself from the MCAP files with the stock reader and its ros1 decoder, and the page
rendered in headless Chromium: no console errors, every plot and sample image drawn."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
from collections import Counter

import pytest
from conftest import run_salsa
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory

CATEGORIES = ["trash_can", "traffic_cone", "fire_hydrant", "potted_plant", "stone_bollard", "yellow_parking_bollard", "recycling_bin"]
TIERS = {-1: "unknown", 0: "NORMAL", 1: "SLOW_AVOID", 2: "STOP"}


def messages(path, topic):
    with open(path, "rb") as f:
        for _, _channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[topic]):
            yield msg


@pytest.fixture(scope="module")
def report(built_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    r = run_salsa("report", built_dataset, "--out", out, check=False)
    assert r.returncode in (0, 1), r.stderr
    rep = json.loads((out / "report.json").read_text())
    return out, rep, r


def test_report_json_matches_the_files(built_dataset, report):
    out, rep, r = report
    frames = list(messages(built_dataset / "frames.mcap", "/salsa/frames"))
    people = list(messages(built_dataset / "pairs.mcap", "/salsa/people"))
    pairs = list(messages(built_dataset / "pairs.mcap", "/salsa/pairs"))
    assert rep["funnel"] == {
        "frames": len(frames),
        "frames_with_people": sum(p.status in (0, 2) for p in people),
        "relevant_frames": sum(p.status == 0 for p in people),
        "failed_frames": sum(p.status not in (0, 1, 2) for p in people),
        "pairs_generated": sum(p.pairs_made for p in people),
        "pairs_verified": len(pairs),
    }
    assert rep["tiers"] == {t: sum(TIERS[f.tier] == t for f in frames) for t in TIERS.values()}
    assert rep["near_collisions"] == sum(f.near_collision == 1 for f in frames)
    objects = [p for p in pairs if p.kind == "object"]
    assert rep["categories"] == {c: sum(p.category == c for p in objects) for c in CATEGORIES}
    assert rep["attributes"] == dict(Counter(a for p in pairs if p.kind == "appearance" for a in p.attributes))
    drops = Counter()
    for p in people:
        drops.update({1: ["no_people"], 2: ["no_relevant_people"], 3: ["worker_error"]}.get(p.status, []))
        drops.update(d.reason for d in p.dropped)
    assert rep["drops"] == dict(drops)
    # The seam measure, per kind, from the records as the stock decoder reads them.
    for kind in ("object", "appearance", "contrast"):
        seams = sorted(p.seam for p in pairs if p.kind == kind and p.seam > 0)
        if seams:
            assert rep["seam_by_kind"][kind]["n"] == len(seams) and rep["seam_by_kind"][kind]["max"] == pytest.approx(seams[-1])
    # The edit's statistics against its surroundings (SPEC.md, "Pairs"), per object category:
    # the drawn objects are blurred and noised to their surroundings, so their sharpness is
    # near the ring's (a flat render's plant read 1.9, its bin 1.6).
    det = rep["detectability_by_category"]
    assert set(det) == {c for c in CATEGORIES if rep["categories"][c] > 0}
    for c, d in det.items():
        assert d["sharpness_ratio"]["n"] <= rep["categories"][c] and d["noise_ratio"]["n"] <= rep["categories"][c]
        if d["sharpness_ratio"]["n"]:
            assert 0.5 <= d["sharpness_ratio"]["median"] <= 1.6, (c, d)
    clear = sorted(f.clearance for f in frames if f.clearance == f.clearance)
    assert rep["clearance"]["n"] == len(clear) and rep["clearance"]["min"] == pytest.approx(clear[0])
    assert sum(rep["clearance_hist"]["counts"]) == len(clear)
    assert sum(rep["oracle_hist"]) == sum(f.oracle_index >= 0 for f in frames)
    assert rep["psnr_outside_mask"]["min"] == pytest.approx(min(p.psnr_outside_mask for p in pairs))
    assert rep["saliency_person"]["n"] == len(objects)

    checks = {c["name"]: c for c in rep["checks"]}
    assert all(set(c) == {"name", "ok", "detail"} for c in rep["checks"])
    for c in CATEGORIES:
        assert checks[f"category {c} has pairs"]["ok"] == (rep["categories"][c] > 0)
    assert checks["edits stay inside their masks"]["ok"] == all(p.psnr_outside_mask >= 60 for p in pairs)
    failed = [c for c in rep["checks"] if not c["ok"]]
    assert rep["checks"][: len(failed)] == failed, "failed checks come first"
    assert r.returncode == (1 if failed else 0)
    for c in failed:
        assert f"check failed: {c['name']}" in r.stdout


def test_report_renders_in_chromium(report, tmp_path):
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("chromium not installed (.ci/run installs it)")
    out, rep, _ = report
    html = (out / "index.html").read_text()
    assert "http://" not in html and "https://" not in html, "the page must need no network"
    proc = subprocess.run(
        [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}", "--enable-logging=stderr", "--v=0",
         "--virtual-time-budget=10000", "--dump-dom", (out / "index.html").as_uri()],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    console = [l for l in proc.stderr.splitlines() if ":CONSOLE" in l]
    assert console == [], console
    body = re.search(r"<body([^>]*)>", proc.stdout).group(1)
    attrs = dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body))
    rows = [p["pair_id"] for group in (*rep["samples"].values(), *rep["worst"].values()) for p in group]
    assert int(attrs["images"]) == 3 * len(rows) > 0  # original, edited, mask overlay per row
    assert attrs["images-loaded"] == attrs["images"]
    # funnel, 2 drops, placements, 4 label, 4 pair, 3 saliency/mask plots, and a camera mount plot per robot
    assert int(attrs["plots"]) == 15 + len(rep["camera_mounts"]), attrs
    assert attrs["plots-drawn"] == attrs["plots-with-bars"] and int(attrs["plots-drawn"]) >= 12, attrs
    for c in rep["checks"]:
        assert f'data-check="{c["name"]}"' in proc.stdout


def test_camera_mount_plot_of_a_camera_where_the_profile_says(report):
    """The built bag's camera is the profile's: its LiDAR-placed people lie along the
    profile's curve, and the fitted camera is close to level."""
    out, rep, _ = report
    [m] = rep["camera_mounts"]
    assert m["robot"] == "jackal" and len(m["points"]) >= 5 and m["profile_curve"] and m["fitted_curve"]
    fit = m["fit"]
    assert abs(math.degrees(fit["pitch_rad"])) < 1.5 and fit["rms_px"] <= fit["profile_rms_px"] + 1e-9, fit
    html = (out / "index.html").read_text()
    assert 'class="plot camera-mount"' in html and "foot row against LiDAR distance" in html


def test_both_judges_are_counted_from_the_people_records(built_dataset, report):
    """The report's per-judge rates (the detector, the independent judge and the leftover-limb
    check), recounted here from the verdicts on every person record of pairs.mcap (stock
    reader), and the page's table of them."""
    out, rep, _ = report
    want: dict = {}
    disagree = 0
    for msg in messages(built_dataset / "pairs.mcap", "/salsa/people"):
        for person in msg.people:
            for v in person.judged:
                j = want.setdefault(v.judge, {"role": v.role, "object_checked": 0, "object_person_gone": 0,
                                              "appearance_checked": 0, "appearance_person_present": 0})
                if v.variant.startswith("object"):
                    j["object_checked"] += 1
                    j["object_person_gone"] += not v.person
                elif v.variant.startswith("appearance"):
                    j["appearance_checked"] += 1
                    j["appearance_person_present"] += v.person
            # The independent judge against the detector, on the same person of the same pair.
            detector = {v.variant: v.person for v in person.judged if v.judge == "ssdlite-mobilenetv2"}
            disagree += sum(v.person != detector[v.variant] for v in person.judged if v.role == "judge")
    assert set(want) == {"ssdlite-mobilenetv2", "blazepose", "mediapipe-selfie"}, want
    assert want["blazepose"]["role"] == "judge" and want["mediapipe-selfie"]["role"] == "remains", want
    assert rep["judges"] == want and rep["judge_disagreements"] == disagree
    assert want["blazepose"]["object_checked"] > 0
    # The leftover-limb check looks at object pairs' holes only.
    assert want["mediapipe-selfie"]["object_checked"] > 0 and want["mediapipe-selfie"]["appearance_checked"] == 0
    html = (out / "index.html").read_text()
    assert 'class="judges"' in html and "blazepose" in html


def test_the_edit_classifier_goes_on_the_page(built_dataset, tmp_path):
    """python -m salsa_workers.detectability on the built dataset, then `salsa report
    --classifier`: the AUCs on the page and in report.json as the classifier wrote them, its
    easiest pairs among those shown for review (with their crops); a result naming a pair
    the dataset lacks is refused with the pair's id."""
    from salsa_workers.detectability import main as detectability

    result = tmp_path / "classifier.json"
    assert detectability([str(built_dataset), "--json", str(result)]) == 0
    written = json.loads(result.read_text())
    assert written["held_out_pairs"] > 0 and written["auc"]["all"] is not None
    out = tmp_path / "report"
    r = run_salsa("report", built_dataset, "--out", out, "--classifier", result, check=False)
    assert r.returncode in (0, 1), r.stderr
    rep = json.loads((out / "report.json").read_text())
    assert rep["classifier"]["auc"] == written["auc"] and rep["classifier"]["auc_interval"] == written["auc_interval"]
    shown = rep["worst"]["easiest for the edit classifier"]
    assert [p["pair_id"] for p in shown] == [p["pair_id"] for p in written["easiest"][:8]]
    page = (out / "index.html").read_text()
    for group, (lo, hi) in written["auc_interval"].items():
        assert f'data-group="{group}"' in page and f"{lo:.3f} to {hi:.3f}" in page
    for p in shown:
        assert (out / "img" / f"{p['pair_id']}-edited.jpg").exists()
    written["easiest"][0]["pair_id"] = "0" * 20
    result.write_text(json.dumps(written))
    r = run_salsa("report", built_dataset, "--out", tmp_path / "again", "--classifier", result, check=False)
    assert r.returncode == 2 and "0" * 20 in r.stderr and str(result) in r.stderr, r.stderr
