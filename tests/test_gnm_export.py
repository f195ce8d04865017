"""`salsa export --format gnm` (issues 11 and 25), read back by a loader written from the
layout's description in visualnav-transformer (the GNM / ViNT / NoMaD training code, which
OmniVLA's `GNM_Dataset` shares): each trajectory folder holds `0.jpg .. N-1.jpg` and
`traj_data.pkl`, a pickle of {"position": (N, 2) array, "yaw": (N,) array}; sample t of a
trajectory has t as its current image when `context_size <= t < N - len_traj_pred`
(`_build_index`, waypoint spacing 1). Nothing of salsa's writer is used to read it.
`bench/gnm_loaders.py` runs the loaders' own code on it."""

import json
import pickle
import subprocess
import sys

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


def current_images(n: int, context_size: int, len_traj_pred: int) -> list[int]:
    """The frames the loaders sample as the current image of an N-frame trajectory."""
    return list(range(context_size, n - len_traj_pred))


def export_gnm(dataset, out, *args):
    return subprocess.run([sys.executable, "-m", "salsa_workers.gnm_export", str(dataset), "--out", str(out), *args],
                          capture_output=True, text=True)


def test_gnm_export_round_trips_through_an_independent_loader(built_dataset, tmp_path):
    """Full-size images and every frame: the recorded trajectories are the bag's frames as
    stored, and each pair's the same frames with its own replaced."""
    out = tmp_path / "gnm"
    r = run_salsa("export", built_dataset, "--format", "gnm", "--out", out, "--image-size", "full", "--keep-backwards", "--loader", "vint")
    assert "counterfactual trajectories" in r.stdout
    index = json.loads((out / "index.json").read_text())
    assert (index["context"], index["horizon"], index["image_size"], index["filter_backwards"]) == (5, 5, None, False)
    recorded = [t for t in index["trajectories"] if t["kind"] == "recorded"]
    pairs = [t for t in index["trajectories"] if t["kind"] == "pair"]
    frames = inspect_frames(built_dataset)
    all_pairs = run_salsa("inspect", "pairs", built_dataset, "--json").stdout.splitlines()
    assert len(recorded) == len({f["bag"] for f in frames}) and len(pairs) + len(index["left_out"]) == len(all_pairs) and pairs
    sources = {}
    for t in recorded:
        position, yaw, images = load_trajectory(out / t["name"])
        assert position.shape == (t["frames"], 2) and yaw.shape == (t["frames"],) and position.dtype == np.float64
        assert all(img.shape == (720, 1280, 3) for img in images)
        # The robot moves: positions along the recorded path, at the dataset's frame rate.
        assert np.linalg.norm(position[-1] - position[0]) > 1.0 and t["rate_hz"] > 0
        # Frame stamps in order and every frame of the bag there.
        assert t["frames"] == sum(f["bag"] == t["bag"] for f in frames)
        stamps = {f["index"]: f["stamp_ns"] for f in frames if f["bag"] == t["bag"]}
        assert t["frame_indices"] == sorted(stamps, key=stamps.get)
        sources[t["bag"]] = {frame: (position[i], yaw[i], images[i]) for i, frame in enumerate(t["frame_indices"])}
    for t in pairs[:: max(1, len(pairs) // 6)]:
        position, yaw, images = load_trajectory(out / t["name"])
        src = sources[t["bag"]]
        assert t["frames"] == len(images) == index["context"] + index["horizon"] + 1 and t["edited_frame"] == index["context"]
        assert t["frame_indices"][t["edited_frame"]] == t["frame_index"]
        for i, frame in enumerate(t["frame_indices"]):
            assert np.array_equal(position[i], src[frame][0]) and yaw[i] == src[frame][1]
            if i == t["edited_frame"]:
                if t["variant"] != "contrast/original":
                    assert np.abs(images[i].astype(int) - src[frame][2].astype(int)).max() > 40, t["name"]
            elif i >= t["padded_before"]:
                assert np.array_equal(images[i], src[frame][2])
        assert t["pair_kind"] in ("object", "appearance", "contrast") and (t["category"] is None) == (t["pair_kind"] != "object")
        # The labels travel in the file every loader opens.
        with open(out / t["name"] / "traj_data.pkl", "rb") as f:
            assert pickle.load(f)["salsa"] == t and t["advantage_edited"] == (-1.0 if t["pair_kind"] == "object" else 1.0)
    assert run_salsa("export", built_dataset, "--format", "gnm", "--out", tmp_path / "x", "--limit", "3", check=False).returncode != 0
    # The loaders' split files: one bag, so every trajectory in train and none in test; the
    # spacing printed is the mean step of the recorded positions, as the pickles hold them.
    train = (out / "data_splits" / "scand" / "train" / "traj_names.txt").read_text().splitlines()
    assert sorted(train) == sorted(t["name"] for t in index["trajectories"])
    assert (out / "data_splits" / "scand" / "test" / "traj_names.txt").read_text() == ""
    steps = np.concatenate([np.linalg.norm(np.diff([p for p, _, _ in sorted_frames(sources, t)], axis=0), axis=1) for t in recorded])
    assert index["metric_waypoint_spacing"] == pytest.approx(float(steps.mean()), abs=1e-4)
    assert f"metric_waypoint_spacing: {index['metric_waypoint_spacing']}" in r.stdout


def sorted_frames(sources, t):
    return [sources[t["bag"]][frame] for frame in t["frame_indices"]]


def test_the_default_export_is_what_the_loaders_sample(built_dataset, tmp_path):
    """Upstream's defaults: 160 x 120 images, forward stretches only, and each pair's edited
    frame the current image of OmniVLA's one sample of its trajectory (context 5, 8 ahead);
    the pairs too near the bag's end for 8 frames ahead are listed as left out, and no other."""
    out = tmp_path / "gnm"
    r = export_gnm(built_dataset, out)
    assert r.returncode == 0, r.stderr
    index = json.loads((out / "index.json").read_text())
    assert (index["context"], index["horizon"], index["image_size"], index["filter_backwards"]) == (5, 8, [160, 120], True)
    frames = inspect_frames(built_dataset)
    order = {f["index"]: k for k, f in enumerate(sorted(frames, key=lambda f: f["stamp_ns"]))}
    for t in index["trajectories"]:
        position, yaw, images = load_trajectory(out / t["name"])
        assert all(img.shape == (120, 160, 3) for img in images)
        if t["kind"] == "recorded":
            # upstream's is_backwards, from the earlier frame's heading
            ahead = [(position[i + 1] - position[i]) @ [np.cos(yaw[i]), np.sin(yaw[i])] for i in range(len(position) - 1)]
            assert min(ahead) >= 1e-5 and t["name"].startswith("built_")
        else:
            assert current_images(t["frames"], 5, 8) == [t["edited_frame"]] == [5]
            assert order[t["frame_indices"][-1]] - order[t["frame_index"]] == 8
            # ViNT's shorter prediction (5) also takes the edited frame as a current image.
            assert t["edited_frame"] in current_images(t["frames"], 5, 5)
    last = max(order.values())
    left = index["left_out"]
    assert all(x["reason"] == "short_future" and last - order[x["frame_index"]] < 8 for x in left)
    pairs = [json.loads(line) for line in run_salsa("inspect", "pairs", built_dataset, "--json").stdout.splitlines()]
    near_end = [p for p in pairs if last - order[p["frame_index"]] < 8]
    assert left and len(left) == len(near_end) and f"{len(left)} short_future" in r.stdout
    # The edited scene survives the crop and the resize.
    edited = next(t for t in index["trajectories"] if t["kind"] == "pair" and t["pair_kind"] == "object")
    recorded = next(t for t in index["trajectories"] if t["kind"] == "recorded" and edited["frame_index"] in t["frame_indices"])
    a = load_trajectory(out / edited["name"])[2][5].astype(int)
    b = load_trajectory(out / recorded["name"])[2][recorded["frame_indices"].index(edited["frame_index"])].astype(int)
    assert np.abs(a - b).max() > 40


def test_a_lower_rate_keeps_frames_a_step_apart_and_a_higher_one_is_refused(built_dataset, tmp_path):
    out = tmp_path / "slow"
    r = export_gnm(built_dataset, out, "--rate", "1.5", "--keep-backwards", "--horizon", "2")
    assert r.returncode == 0, r.stderr
    index = json.loads((out / "index.json").read_text())
    stamps = {f["index"]: f["stamp_ns"] for f in inspect_frames(built_dataset)}
    for t in index["trajectories"]:
        gaps = np.diff([stamps[i] for i in t["frame_indices"][t.get("padded_before", 0):]])
        assert gaps.min() >= round(1e9 / 1.5) and gaps.max() < 2 * round(1e9 / 1.5)
    r = export_gnm(built_dataset, tmp_path / "fast", "--rate", "4")
    assert r.returncode == 2 and "label.rate_hz = 4" in r.stderr and not (tmp_path / "fast" / "index.json").exists()


def test_the_crop_is_torchvisions():
    """The box the loaders keep (torchvision's centre crop to 4:3), for landscape and portrait."""
    import torch
    import torchvision.transforms.functional as TF

    from salsa_workers.gnm_export import LOADER_ASPECT, loader_crop

    for width, height in ((1280, 720), (640, 480), (481, 360), (300, 500)):
        image = torch.arange(width * height).reshape(1, height, width)
        w, h = (int(height * LOADER_ASPECT), height) if width > height else (width, int(width / LOADER_ASPECT))
        cropped = TF.center_crop(image, [h, w])
        left, top, right, bottom = loader_crop(width, height)
        assert torch.equal(cropped, image[:, top:bottom, left:right]), (width, height)


def test_resampling_and_forward_stretches_on_hand_made_tracks():
    from salsa_workers.gnm_export import forward_stretches, resample

    ms = 1_000_000
    stamps = [0, 300 * ms, 600 * ms, 900 * ms, 1200 * ms, 1500 * ms]
    assert resample(stamps, None) == [0, 1, 2, 3, 4, 5]
    assert resample(stamps, 1 / 0.6) == [0, 2, 4]
    # From a pair's frame, forward and back.
    assert resample(stamps, 1 / 0.6, anchor=3) == [1, 3, 5]
    assert resample(stamps, 2.0, anchor=1) == [1, 3, 5]
    # Heading along x; a step back at 3 -> 4, standing still at 6 -> 7.
    poses = [(0.0, 0, 0), (0.4, 0, 0), (0.8, 0, 0), (1.2, 0, 0), (1.0, 0, 0), (1.3, 0, 0), (1.6, 0, 0), (1.6, 0, 0), (1.9, 0, 0)]
    assert forward_stretches(poses) == [(0, 3), (4, 6), (7, 8)]
    # Sideways is not forward: the heading turned 90 degrees.
    assert forward_stretches([(0.0, 0.0, np.pi / 2), (0.5, 0.0, np.pi / 2)]) == []


@pytest.mark.parametrize("args", [["--context", "0", "--horizon", "0"]])
def test_a_pair_trajectory_can_be_its_frame_alone(built_dataset, tmp_path, args):
    out = tmp_path / "gnm"
    assert export_gnm(built_dataset, out, *args).returncode == 0
    index = json.loads((out / "index.json").read_text())
    pair = next(t for t in index["trajectories"] if t["kind"] == "pair")
    position, yaw, images = load_trajectory(out / pair["name"])
    assert len(images) == 1 and pair["edited_frame"] == 0 and position.shape == (1, 2) and not index["left_out"]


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


def test_a_pair_window_stops_where_the_robot_does_not_go_forward():
    """On a hand-made track: a step back before the pair's frame shortens its context (the
    window's first frame repeated instead); standing still within the frames after it leaves
    the pair out, unless backward stretches are kept; too few frames after it, likewise."""
    from salsa_workers.gnm_export import Options, pair_window

    stamps = [i * 333_000_000 for i in range(12)]
    xs = [0.0, 0.4, 0.2, 0.6, 1.0, 1.4, 1.8, 2.2, 2.6, 2.6, 3.0, 3.4]  # back at 1 -> 2, standing at 8 -> 9
    poses = [(x, 0.0, 0.0) for x in xs]
    o = Options(context=3, horizon=3)
    assert pair_window(stamps, poses, 4, o) == ([2, 2, 3, 4, 5, 6, 7], 1)
    assert pair_window(stamps, poses, 6, o) == "backward_or_stopped"
    assert pair_window(stamps, poses, 6, Options(context=3, horizon=3, filter_backwards=False)) == ([3, 4, 5, 6, 7, 8, 9], 0)
    assert pair_window(stamps, poses, 10, o) == "short_future"
    assert pair_window(stamps, poses, 1, o) == "backward_or_stopped"  # its next step goes back
    assert pair_window(stamps, poses, 0, Options(context=3, horizon=1)) == ([0, 0, 0, 0, 1], 3)  # the bag's first frame
