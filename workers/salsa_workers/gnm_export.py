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
category, attributes, the frame that was edited, and the frame's labels.
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
from pathlib import Path

import cv2
import numpy as np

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


def export(dataset: str | Path, out: str | Path, context: int = 5, horizon: int = 8) -> dict:
    ds = open_dataset(dataset)
    h = ds.handle
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    by_bag: dict[str, list[int]] = {}
    for bag, index in h.frame_keys():
        by_bag.setdefault(bag, []).append(index)
    trajectories, frames_of = [], {}
    for bag in sorted(by_bag):
        indices = sorted(by_bag[bag], key=lambda i: h.frame_meta(bag, i)["stamp_ns"])
        stamps = [h.frame_meta(bag, i)["stamp_ns"] for i in indices]
        raw = [h.frame_raw(bag, i) for i in indices]
        if any(fmt.lower() not in ("jpeg", "jpg") for fmt, _ in raw):
            raise SystemExit(f"{dataset}: bag {bag} has images that are not JPEG; the GNM layout holds JPEGs")
        jpegs = [data for _, data in raw]
        poses = [h.frame_pose(bag, i) for i in indices]
        _write_trajectory(out / _stem(bag), jpegs, poses)
        rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9) if len(stamps) > 1 and stamps[-1] > stamps[0] else None
        trajectories.append({"name": _stem(bag), "kind": "recorded", "bag": bag, "frames": len(indices), "frame_indices": indices,
                             "rate_hz": None if rate is None else round(rate, 4)})
        frames_of[bag] = (indices, jpegs, poses)
    pairs = ds.pairs()
    for start in range(0, len(pairs), 16):
        for p in pairs.batch(range(start, min(start + 16, len(pairs)))):
            bag, index = p["bag"], p["frame_index"]
            indices, jpegs, poses = frames_of[bag]
            position = indices.index(index)
            lo, hi = max(0, position - context), min(len(indices), position + horizon + 1)
            ok, edited = cv2.imencode(".jpg", cv2.cvtColor(p["edited"], cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, EDITED_JPEG_QUALITY])
            assert ok
            window = list(jpegs[lo:hi])
            window[position - lo] = edited.tobytes()
            name = f"{_stem(bag)}__{p['pair_id']}"
            _write_trajectory(out / name, window, poses[lo:hi])
            meta = p["meta"]
            trajectories.append({"name": name, "kind": "pair", "bag": bag, "pair_id": p["pair_id"], "pair_kind": meta["kind"],
                                 "category": meta["category"], "attributes": meta["attributes"], "variant": meta["variant"],
                                 "frame_index": index, "edited_frame": position - lo, "frames": hi - lo, "frame_indices": indices[lo:hi],
                                 "source": _stem(bag), "source_frame": position, "tier": p["tier"], "weight": p["weight"],
                                 "people_ground": p["people_ground"]})
    listing = {"layout": "gnm", "dataset": str(dataset), "context": context, "horizon": horizon, "trajectories": trajectories}
    (out / "index.json").write_text(json.dumps(listing, indent=1, sort_keys=True) + "\n")
    return listing


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m salsa_workers.gnm_export", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--out", required=True)
    ap.add_argument("--context", type=int, default=5, help="frames before a pair's frame in its trajectory")
    ap.add_argument("--horizon", type=int, default=8, help="frames after it")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if out.exists() and any(out.iterdir()):
        print(f"{out} is not empty: export into a new folder", file=sys.stderr)
        return 2
    index = export(a.dataset, out, a.context, a.horizon)
    kinds = [t["kind"] for t in index["trajectories"]]
    print(f"exported {kinds.count('recorded')} recorded and {kinds.count('pair')} counterfactual trajectories to {out} (GNM layout)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
