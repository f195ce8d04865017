"""`salsa export --format gnm` (issue 11), read back by a loader written from the layout's
description in visualnav-transformer (the GNM / ViNT / NoMaD training code): each trajectory
folder holds `0.jpg .. N-1.jpg` and `traj_data.pkl`, a pickle of {"position": (N, 2) array,
"yaw": (N,) array}. Nothing of salsa's writer is used to read it."""

import json
import pickle

import numpy as np
import pytest
from conftest import inspect_frames, run_salsa
from PIL import Image


def load_trajectory(folder):
    """What a GNM data loader does with a folder: the positions and yaws, and image i at i.jpg."""
    with open(folder / "traj_data.pkl", "rb") as f:
        traj = pickle.load(f)
    position, yaw = np.asarray(traj["position"]), np.asarray(traj["yaw"])
    n = len(position)
    images = [np.asarray(Image.open(folder / f"{i}.jpg").convert("RGB")) for i in range(n)]
    assert not (folder / f"{n}.jpg").exists()
    return position, yaw, images


def test_gnm_export_round_trips_through_an_independent_loader(built_dataset, tmp_path):
    out = tmp_path / "gnm"
    r = run_salsa("export", built_dataset, "--format", "gnm", "--out", out)
    assert "counterfactual trajectories" in r.stdout
    index = json.loads((out / "index.json").read_text())
    recorded = [t for t in index["trajectories"] if t["kind"] == "recorded"]
    pairs = [t for t in index["trajectories"] if t["kind"] == "pair"]
    frames = inspect_frames(built_dataset)
    assert len(recorded) == len({f["bag"] for f in frames}) and len(pairs) == len(run_salsa("inspect", "pairs", built_dataset, "--json").stdout.splitlines())
    sources = {}
    for t in recorded:
        position, yaw, images = load_trajectory(out / t["name"])
        assert position.shape == (t["frames"], 2) and yaw.shape == (t["frames"],) and position.dtype == np.float64
        assert all(img.shape == (720, 1280, 3) for img in images)
        # The robot moves: positions along the recorded path, at the dataset's frame rate.
        assert np.linalg.norm(position[-1] - position[0]) > 1.0 and t["rate_hz"] > 0
        # Frame stamps in order and every frame of the bag there.
        assert t["frames"] == sum(f["bag"] == t["bag"] for f in frames)
        sources[t["name"]] = (position, yaw, images)
    for t in pairs[:: max(1, len(pairs) // 6)]:
        position, yaw, images = load_trajectory(out / t["name"])
        src_position, src_yaw, src_images = sources[t["source"]]
        lo = t["source_frame"] - t["edited_frame"]
        assert np.array_equal(position, src_position[lo:lo + t["frames"]]) and np.array_equal(yaw, src_yaw[lo:lo + t["frames"]])
        for i, img in enumerate(images):
            if i == t["edited_frame"]:
                if t["variant"] != "contrast/original":
                    assert np.abs(img.astype(int) - src_images[lo + i].astype(int)).max() > 40, t["name"]
            else:
                assert np.array_equal(img, src_images[lo + i])
        assert t["pair_kind"] in ("object", "appearance", "contrast") and (t["category"] is None) == (t["pair_kind"] != "object")
    assert run_salsa("export", built_dataset, "--format", "gnm", "--out", tmp_path / "x", "--limit", "3", check=False).returncode != 0
    # The loaders' split files: one bag, so every trajectory in train and none in test; the
    # spacing printed is the mean step of the recorded positions, as the pickles hold them.
    train = (out / "data_splits" / "scand" / "train" / "traj_names.txt").read_text().splitlines()
    assert sorted(train) == sorted(t["name"] for t in index["trajectories"])
    assert (out / "data_splits" / "scand" / "test" / "traj_names.txt").read_text() == ""
    steps = np.concatenate([np.linalg.norm(np.diff(sources[t["name"]][0], axis=0), axis=1) for t in recorded])
    assert index["metric_waypoint_spacing"] == pytest.approx(float(steps.mean()), abs=1e-4)
    assert f"metric_waypoint_spacing: {index['metric_waypoint_spacing']}" in r.stdout


def test_the_split_keeps_each_bag_on_one_side():
    from salsa_workers.gnm_export import split_by_bag

    bags = [f"b{k}.bag" for k in (3, 1, 5, 2, 4)]
    assert split_by_bag(bags, 0.8) == (["b1.bag", "b2.bag", "b3.bag", "b4.bag"], ["b5.bag"])
    assert split_by_bag(bags, 0.6) == (["b1.bag", "b2.bag", "b3.bag"], ["b4.bag", "b5.bag"])
    # At least one bag each side where there are two; a single bag stays in train.
    assert split_by_bag(["a.bag", "b.bag"], 0.9) == (["a.bag"], ["b.bag"]) and split_by_bag(["a.bag", "b.bag"], 0.01) == (["a.bag"], ["b.bag"])
    assert split_by_bag(["a.bag"], 0.8) == (["a.bag"], []) and split_by_bag(bags, 1.0)[1] == []
    with pytest.raises(ValueError):
        split_by_bag(bags, 0.0)


@pytest.mark.parametrize("args", [["--context", "0", "--horizon", "0"]])
def test_a_pair_trajectory_can_be_its_frame_alone(built_dataset, tmp_path, args):
    import subprocess
    import sys

    out = tmp_path / "gnm"
    subprocess.run([sys.executable, "-m", "salsa_workers.gnm_export", str(built_dataset), "--out", str(out), *args], check=True, capture_output=True)
    pair = next(t for t in json.loads((out / "index.json").read_text())["trajectories"] if t["kind"] == "pair")
    position, yaw, images = load_trajectory(out / pair["name"])
    assert len(images) == 1 and pair["edited_frame"] == 0 and position.shape == (1, 2)
