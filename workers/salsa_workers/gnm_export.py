"""A dataset in the GNM / ViNT / NoMaD training layout (visualnav-transformer's
`process_bags.py`, which OmniVLA's training code reads): one folder per trajectory with
numbered frames `0.jpg, 1.jpg, ...` and `traj_data.pkl`, a pickled dict of `position`
(N x 2 float64, the odometry x, y of each frame) and `yaw` (N float64), at the dataset's
frame rate.

    python -m salsa_workers.gnm_export DATASET --out DIR [--context 5] [--horizon 8]
    (or: salsa export DATASET --format gnm --out DIR)

Every bag is a trajectory (`<bag stem>/`, its camera JPEGs as stored). Every pair is a
trajectory of its own (`<bag stem>__<pair_id>/`): the frames from `context` before the pair's
frame to `horizon` after it, with the same positions, the pair's frame replaced by its edited
scene (the original with the patch pasted, SPEC.md "Patches"; JPEG quality 95, the layout has
only JPEGs). `index.json` says which trajectory is which: the bag, the pair, its kind,
category, attributes, the frame that was edited, and the frame's labels. A bag name or pair
id from the files that is not of the SPEC's form ("Names") names no folder: it is reported,
the rest is exported, and the exit status is 1.

The split files the loaders read (`GNM_Dataset`, ViNT's and NoMaD's `ViNT_Dataset`:
`<data_split_folder>/traj_names.txt`, one trajectory folder a line) are written by bag, so no
bag's frames, nor the pairs made from them, are on both sides:
`data_splits/<dataset name>/{train,test}/traj_names.txt`, the last `1 - train_share` of the
bags by name in test (at least one bag each side where there are two or more; upstream's
`data_split.py` shuffles folder by folder, which puts a pair and its source bag on both
sides). `metric_waypoint_spacing`, the loaders' metres per step (`data_config.yaml`), is
measured from the recorded trajectories (the mean distance between consecutive frames),
printed and kept in index.json.
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
from pathlib import Path

import cv2
import numpy as np

from . import _codec
from .reader import open_dataset

EDITED_JPEG_QUALITY = 95


def _stem(bag: str) -> str:
    return bag[:-4] if bag.endswith(".bag") else bag


def _write_trajectory(folder: Path, jpegs: list[bytes], poses: list[tuple[float, float, float]]):
    folder.mkdir(parents=True, exist_ok=False)
    for i, data in enumerate(jpegs):
        (folder / f"{i}.jpg").write_bytes(data)
    traj = {"position": np.array([[x, y] for x, y, _ in poses], dtype=np.float64), "yaw": np.array([yaw for _, _, yaw in poses], dtype=np.float64)}
    with open(folder / "traj_data.pkl", "wb") as f:
        pickle.dump(traj, f)


def _named(check, value: str, what: str, refused: list[str]) -> bool:
    """Whether a name from the dataset file has the SPEC's form and may name a folder."""
    try:
        check(value)
        return True
    except _codec.SchemaError as e:
        refused.append(f"{what} not exported: {e}")
        return False


def split_by_bag(bags: list[str], train_share: float) -> tuple[list[str], list[str]]:
    """(train bags, test bags): the last `1 - train_share` of the bags by name in test,
    rounded, at least one bag on each side where there are two or more."""
    if not 0.0 < train_share <= 1.0:
        raise ValueError(f"train-share {train_share}: between 0 (exclusive) and 1")
    ordered = sorted(bags)
    test = round((1.0 - train_share) * len(ordered))
    if len(ordered) >= 2 and train_share < 1.0:
        test = min(max(test, 1), len(ordered) - 1)
    return ordered[:len(ordered) - test], ordered[len(ordered) - test:]


def waypoint_spacing(positions: list[np.ndarray]) -> float | None:
    """The mean distance (m) between consecutive frames over every trajectory; None without
    a step."""
    steps = np.concatenate([np.linalg.norm(np.diff(p, axis=0), axis=1) for p in positions if len(p) > 1] or [np.zeros(0)])
    return float(steps.mean()) if len(steps) else None


def write_splits(out: Path, trajectories: list[dict], dataset_name: str, train_share: float) -> dict:
    """`out/data_splits/<dataset_name>/{train,test}/traj_names.txt`, every trajectory with its
    bag's side; returns {side: [bag, ...]}."""
    train, test = split_by_bag(sorted({t["bag"] for t in trajectories}), train_share)
    sides = {"train": train, "test": test}
    for side, bags in sides.items():
        folder = out / "data_splits" / dataset_name / side
        folder.mkdir(parents=True, exist_ok=True)
        names = [t["name"] for t in trajectories if t["bag"] in bags]
        (folder / "traj_names.txt").write_text("".join(f"{n}\n" for n in names))
    return sides


def export(dataset: str | Path, out: str | Path, context: int = 5, horizon: int = 8, dataset_name: str = "scand",
           train_share: float = 0.8) -> tuple[dict, list[str]]:
    """Writes the layout and its split files; returns index.json's content and what was
    refused (bags or pairs whose names would not be one path component)."""
    split_by_bag([], train_share)  # a bad share fails before anything is written
    ds = open_dataset(dataset)
    h = ds.handle
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stamps: dict[str, list[tuple[int, int]]] = {}
    for bag, index in h.frame_keys():
        stamps.setdefault(bag, []).append((h.frame_meta(bag, index)["stamp_ns"], index))
    trajectories: list[dict] = []
    refused: list[str] = []
    # Per bag, its frames in time order and their poses; the JPEGs stay in the mapped file
    # until written.
    frames_of: dict[str, tuple[list[int], list[tuple[float, float, float]]]] = {}
    jpeg = lambda bag, index: h.frame_raw(bag, index)[1]  # noqa: E731
    for bag in sorted(stamps):
        if not _named(_codec.check_bag_name, bag, f"bag {bag!r}", refused):
            continue
        ordered = sorted(stamps[bag])
        indices = [i for _, i in ordered]
        formats = {h.frame_raw(bag, i)[0].lower() for i in indices}
        if not formats <= {"jpeg", "jpg"}:
            raise SystemExit(f"{dataset}: bag {bag} has images that are not JPEG ({sorted(formats)}); the GNM layout holds JPEGs")
        poses = [h.frame_pose(bag, i) for i in indices]
        _write_trajectory(out / _stem(bag), [jpeg(bag, i) for i in indices], poses)
        span = (ordered[-1][0] - ordered[0][0]) * 1e-9
        rate = (len(ordered) - 1) / span if span > 0 else None
        trajectories.append({"name": _stem(bag), "kind": "recorded", "bag": bag, "frames": len(indices), "frame_indices": indices,
                             "rate_hz": None if rate is None else round(rate, 4)})
        frames_of[bag] = (indices, poses)
    pairs = ds.pairs()
    for start in range(0, len(pairs), 16):
        for p in pairs.batch(range(start, min(start + 16, len(pairs)))):
            bag, index = p["bag"], p["frame_index"]
            if bag not in frames_of or not _named(_codec.check_pair_id, p["pair_id"], f"pair {p['pair_id']!r}", refused):
                continue
            indices, poses = frames_of[bag]
            position = indices.index(index)
            lo, hi = max(0, position - context), min(len(indices), position + horizon + 1)
            ok, edited = cv2.imencode(".jpg", cv2.cvtColor(p["edited"], cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, EDITED_JPEG_QUALITY])
            assert ok
            window = [edited.tobytes() if i == index else jpeg(bag, i) for i in indices[lo:hi]]
            name = f"{_stem(bag)}__{p['pair_id']}"
            _write_trajectory(out / name, window, poses[lo:hi])
            meta = p["meta"]
            trajectories.append({"name": name, "kind": "pair", "bag": bag, "pair_id": p["pair_id"], "pair_kind": meta["kind"],
                                 "category": meta["category"], "attributes": meta["attributes"], "variant": meta["variant"],
                                 "frame_index": index, "edited_frame": position - lo, "frames": hi - lo, "frame_indices": indices[lo:hi],
                                 "source": _stem(bag), "source_frame": position, "tier": p["tier"], "weight": p["weight"],
                                 "people_ground": p["people_ground"]})
    sides = write_splits(out, trajectories, dataset_name, train_share)
    spacing = waypoint_spacing([np.array([[x, y] for x, y, _ in poses]) for _, poses in frames_of.values()])
    listing = {"layout": "gnm", "dataset": str(dataset), "context": context, "horizon": horizon, "dataset_name": dataset_name,
               "split": {"train_share": train_share, **sides}, "metric_waypoint_spacing": None if spacing is None else round(spacing, 4),
               "trajectories": trajectories}
    (out / "index.json").write_text(json.dumps(listing, indent=1, sort_keys=True) + "\n")
    return listing, refused


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m salsa_workers.gnm_export", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--out", required=True)
    ap.add_argument("--context", type=int, default=5, help="frames before a pair's frame in its trajectory")
    ap.add_argument("--horizon", type=int, default=8, help="frames after it")
    ap.add_argument("--dataset-name", default="scand", help="the split files' folder: data_splits/NAME/{train,test}")
    ap.add_argument("--train-share", type=float, default=0.8, help="the share of the bags (by name) in train; the rest in test")
    a = ap.parse_args(argv)
    if not a.dataset_name or "/" in a.dataset_name or a.dataset_name in (".", ".."):
        print(f"--dataset-name {a.dataset_name!r}: one folder name", file=sys.stderr)
        return 2
    out = Path(a.out)
    if out.exists() and any(out.iterdir()):
        print(f"{out} is not empty: export into a new folder", file=sys.stderr)
        return 2
    try:
        listing, refused = export(a.dataset, out, a.context, a.horizon, a.dataset_name, a.train_share)
    except ValueError as e:
        print(f"--{e}", file=sys.stderr)
        return 2
    for why in refused:
        print(f"{a.dataset}: {why}", file=sys.stderr)
    kinds = [t["kind"] for t in listing["trajectories"]]
    print(f"exported {kinds.count('recorded')} recorded and {kinds.count('pair')} counterfactual trajectories to {out} (GNM layout)"
          + (f"; {len(refused)} refused" if refused else ""))
    split = listing["split"]
    print(f"split by bag: {len(split['train'])} bags in {out}/data_splits/{a.dataset_name}/train, {len(split['test'])} in test"
          + ("" if split["test"] else " (one bag: nothing to test on without sharing it)" if len(split["train"]) == 1 else ""))
    rates = sorted({t["rate_hz"] for t in listing["trajectories"] if t["kind"] == "recorded" and t["rate_hz"]})
    if listing["metric_waypoint_spacing"] is not None:
        print(f"metric_waypoint_spacing: {listing['metric_waypoint_spacing']} (data_config.yaml; the mean step between exported frames, "
              f"at {', '.join(f'{r:g}' for r in rates)} Hz)")
    return 1 if refused else 0


if __name__ == "__main__":
    sys.exit(main())
