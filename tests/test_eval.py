"""`salsa eval` on predictions with known answers: the recorded trajectories, a policy that
stops, and a constant-offset policy. The expected figures are computed here from the MCAP
files with numpy, from the definitions in SPEC.md ("Evaluation")."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_salsa
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory

NEAR = 0.6


def decoded(path, topic):
    with open(path, "rb") as f:
        return [m for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[topic])]


@pytest.fixture(scope="module")
def scene(built_dataset):
    frames = {(f.bag, f.index): f for f in decoded(built_dataset / "frames.mcap", "/salsa/frames")}
    obstacles = {(o.bag, o.index): np.stack([np.asarray(o.x, float), np.asarray(o.y, float)], 1) for o in decoded(built_dataset / "frames.mcap", "/salsa/obstacles")}
    people = {(p.bag, p.frame_index): p.people for p in decoded(built_dataset / "pairs.mcap", "/salsa/people")}
    pairs = {}
    for p in decoded(built_dataset / "pairs.mcap", "/salsa/pairs"):
        if p.kind != "object":
            continue
        dets = people[(p.bag, p.frame_index)]
        ground = []
        for b in np.asarray(p.boxes).reshape(-1, 4):
            # As the stock decoder reads salsa_msgs/Person: a ground it lacks is an empty array.
            d = min(dets, key=lambda d: np.abs(np.asarray(d.box) - b).max())
            if len(d.ground) == 2 and np.abs(np.asarray(d.box) - b).max() < 1.0:
                ground.append(list(d.ground))
        pairs[p.pair_id] = ((p.bag, p.frame_index), np.asarray(ground, float).reshape(-1, 2))
    return frames, obstacles, pairs


def recorded(f):
    return np.asarray([[w.x, w.y, w.yaw] for w in f.waypoints], float)


def expected(scene, frame_preds, pair_preds):
    frames, obstacles, pairs = scene
    m = dict(frames=0, nc_count=0, danger_frames=0, danger_resolved=0, safe_frames=0, new_nc_on_safe=0, goal_frames=0, pairs=0)
    clear, goals, wins, diffs = [], [], 0, []
    for key, traj in frame_preds.items():
        if key not in obstacles:
            continue
        f, pts = frames[key], obstacles[key]
        m["frames"] += 1
        c = np.sqrt(((traj[:, None, :2] - pts[None]) ** 2).sum(-1)).min() if len(pts) else 30.0
        clear.append(c)
        m["nc_count"] += c < NEAR
        if f.future_min_clearance == f.future_min_clearance:  # known
            if f.future_min_clearance < NEAR:
                m["danger_frames"] += 1
                m["danger_resolved"] += c >= NEAR
            else:
                m["safe_frames"] += 1
                m["new_nc_on_safe"] += c < NEAR
        g = recorded(f)[-1, :2]
        if np.hypot(*g) >= 0.1:
            m["goal_frames"] += 1
            goals.append(max(0.0, 1 - np.hypot(*(traj[-1, :2] - g)) / np.hypot(*g)))
    for pid, (orig, edit) in pair_preds.items():
        _, ground = pairs[pid]
        if not len(ground):
            continue
        m["pairs"] += 1
        co = np.sqrt(((orig[:, None, :2] - ground[None]) ** 2).sum(-1)).min()
        ce = np.sqrt(((edit[:, None, :2] - ground[None]) ** 2).sum(-1)).min()
        wins += co > ce
        diffs.append(co - ce)
    m["mean_min_clearance"] = float(np.mean(clear))
    m["goal_completion_ratio"] = float(np.mean(goals))
    m["cf_acc"] = wins / m["pairs"] if m["pairs"] else None
    m["diff_clearance"] = float(np.mean(diffs)) if diffs else None
    return m


def run_eval(built_dataset, tmp_path, frame_preds, pair_preds):
    p = tmp_path / "pred.jsonl"
    with p.open("w") as f:
        for (bag, index), t in frame_preds.items():
            f.write(json.dumps({"bag": bag, "index": index, "waypoints": t.tolist()}) + "\n")
        for pid, (o, e) in pair_preds.items():
            f.write(json.dumps({"pair_id": pid, "original": o.tolist(), "edited": e.tolist()}) + "\n")
    r = run_salsa("eval", "--dataset", built_dataset, "--predictions", p, "--out", tmp_path / "eval.json")
    assert "recorded" in r.stdout and "predictions" in r.stdout
    return json.loads((tmp_path / "eval.json").read_text())


def check(got, want):
    for k, v in want.items():
        if v is None:
            assert got[k] is None, k
        else:
            assert got[k] == pytest.approx(v, abs=1e-5), (k, got[k], v)


def policies(scene):
    frames, _, pairs = scene
    gt = {k: recorded(f) for k, f in frames.items()}
    gt_pairs = {pid: (recorded(frames[k]), recorded(frames[k])) for pid, (k, _) in pairs.items()}
    return gt, gt_pairs


def test_ground_truth(built_dataset, scene, tmp_path):
    gt, gt_pairs = policies(scene)
    got = run_eval(built_dataset, tmp_path, gt, gt_pairs)
    want = expected(scene, gt, gt_pairs)
    check(got, want)
    assert got["goal_completion_ratio"] == pytest.approx(1.0)
    assert got["cf_acc"] == 0.0 and got["diff_clearance"] == 0.0  # the same path in both scenes
    assert got["danger_frames"] + got["safe_frames"] <= got["frames"]
    # The stored obstacle points give the labels' own clearance, to within the thinning grid.
    frames, obstacles, _ = scene
    for k, pts in obstacles.items():
        c = np.sqrt(((gt[k][:, None, :2] - pts[None]) ** 2).sum(-1)).min()
        assert abs(c - frames[k].clearance) <= 0.02 * np.sqrt(2) + 1e-6, k
    check(got["baseline"], want)


def test_stopping_policy(built_dataset, scene, tmp_path):
    gt, gt_pairs = policies(scene)
    stop = {k: np.zeros((8, 3)) for k in gt}
    stop_pairs = {pid: (np.zeros((8, 3)), np.zeros((8, 3))) for pid in gt_pairs}
    got = run_eval(built_dataset, tmp_path, stop, stop_pairs)
    check(got, expected(scene, stop, stop_pairs))
    assert got["goal_completion_ratio"] == 0.0
    assert got["cf_acc"] == 0.0
    check(got["baseline"], expected(scene, gt, gt_pairs))


def test_constant_offset_policy(built_dataset, scene, tmp_path):
    gt, gt_pairs = policies(scene)
    shift = np.array([0.0, 0.5, 0.0])
    off = {k: t + shift for k, t in gt.items()}
    off_pairs = {pid: (o, e + shift) for pid, (o, e) in gt_pairs.items()}
    got = run_eval(built_dataset, tmp_path, off, off_pairs)
    want = expected(scene, off, off_pairs)
    check(got, want)
    frames = scene[0]
    goals = [max(0.0, 1 - 0.5 / np.hypot(*recorded(frames[k])[-1, :2])) for k in scene[1] if np.hypot(*recorded(frames[k])[-1, :2]) >= 0.1]
    assert got["goal_completion_ratio"] == pytest.approx(np.mean(goals))


def test_bad_predictions_are_reported(built_dataset, tmp_path):
    p = tmp_path / "bad.jsonl"
    p.write_text('{"bag": "nope.bag", "index": 0, "waypoints": ' + json.dumps([[0, 0, 0]] * 8) + "}\n")
    r = run_salsa("eval", "--dataset", built_dataset, "--predictions", p, check=False)
    assert r.returncode == 2 and "nope.bag #0" in r.stderr
    p.write_text('{"pair_id": "x", "original": [[0, 0, 0]]}\n')
    r = run_salsa("eval", "--dataset", built_dataset, "--predictions", p, check=False)
    assert r.returncode == 2 and "line 1" in r.stderr
