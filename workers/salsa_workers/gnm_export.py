"""A dataset in the GNM / ViNT / NoMaD training layout (visualnav-transformer's
`process_bags.py`, which OmniVLA's training code reads): one folder per trajectory with
numbered frames `0.jpg, 1.jpg, ...` and `traj_data.pkl`, a pickled dict of `position`
(N x 2 float64, the odometry x, y of each frame) and `yaw` (N float64).

    python -m salsa_workers.gnm_export DATASET --out DIR [--loader omnivla] [--rate HZ]
        [--image-size 160x120|full] [--keep-backwards]
    (or: salsa export DATASET --format gnm --out DIR ...)

What upstream's converter does, and the options that change it:

- **Rate.** Upstream samples a bag at 4 Hz. The export holds the dataset's frames
  (`label.rate_hz`, 3 Hz by default); `--rate HZ` keeps a frame when it is at least 1/HZ after
  the last one kept (the build's own rule), so it can lower the rate, never raise it: build
  with `label.rate_hz = 4` to export at upstream's 4 Hz.
- **Images.** Upstream stores 160 x 120 copies, the centre crop to 4:3 then a resize
  (`--image-size 160x120`, the default; JPEG quality 95). `--image-size full` keeps the camera
  JPEGs as stored; the loaders then crop and resize at every load.
- **Backward and stopped stretches.** Upstream cuts a bag where a step between two frames is
  not forward (`dx cos(yaw) + dy sin(yaw) < 1e-5` m, from the earlier frame's pose) and keeps
  the forward stretches as trajectories `<bag stem>_<k>`. So does the export, unless
  `--keep-backwards` (one trajectory `<bag stem>` per bag).

Every pair is a trajectory of its own, `<bag stem>__<pair_id>`: `context` frames before the
pair's frame and `horizon` after it, at the same rate from the pair's frame, at the recorded
positions, with the pair's frame replaced by its edited scene (the original with the patch
pasted, SPEC.md "Patches"). The loaders take sample t as the current image when `t >=
context_size` and `t < N - len_traj_pred` (waypoint spacing 1), so with `context` and
`horizon` equal to the loader's `context_size` and `len_traj_pred` (`--loader`: gnm and vint
5 and 5, nomad 3 and 8, omnivla 5 and 8) the edited frame is the current image of the
trajectory's only sample; a loader with a shorter prediction also samples the frames after
it. The context is the recorded past (only the pair's frame is edited). Where the bag has
fewer than `context` frames before the pair's frame (or the robot went backward there), the
window's first frame is repeated: a robot that has just started. A pair is left out, and
index.json's `left_out` says why, when it cannot be a current image:

- `short_future`: fewer than `horizon` frames after it in its bag at this rate;
- `backward_or_stopped`: the robot does not move forward over those frames (not with
  `--keep-backwards`);
- `outside_crop`: its patch lies outside the loaders' centre crop to 4:3, so every loader
  sees the original there.

`index.json` says which trajectory is which: the bag, the dataset frames it holds, the pair,
its kind, category, attributes, the frame that was edited, its advantage label (-1 for an
object scene) and the frame's labels; each trajectory's own entry is in its traj_data.pkl
too, under "salsa" (the loaders read only "position" and "yaw"). A bag name
or pair id from the files that is not of the SPEC's form ("Names") names no folder: it is
reported, the rest is exported, and the exit status is 1.

The split files the loaders read (`GNM_Dataset`, ViNT's and NoMaD's `ViNT_Dataset`:
`<data_split_folder>/traj_names.txt`, one trajectory folder a line) are written by bag, so no
bag's frames, nor the pairs made from them, are on both sides:
`data_splits/<dataset name>/{train,test}/traj_names.txt`, the last `1 - train_share` of the
bags by name in test (at least one bag each side where there are two or more; upstream's
`data_split.py` shuffles folder by folder, which puts a pair and its source bag on both
sides). `metric_waypoint_spacing`, the loaders' metres per step (`data_config.yaml`), is
measured from the exported recorded trajectories (the mean distance between consecutive
frames), printed and kept in index.json.
"""

from __future__ import annotations

import argparse
import io
import json
import pickle
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from . import _codec
from .reader import open_dataset

EDITED_JPEG_QUALITY = 95
# (context_size, len_traj_pred) in each loader's own training config, waypoint spacing 1:
# visualnav-transformer's config/{gnm,vint,nomad}.yaml and OmniVLA's config_nav.
LOADERS = {"gnm": (5, 5), "vint": (5, 5), "nomad": (3, 8), "omnivla": (5, 8)}
UPSTREAM_IMAGE_SIZE = (160, 120)
# The loaders centre-crop every image to this width / height before resizing it.
LOADER_ASPECT = 4 / 3
# Upstream's `is_backwards`: a step shorter than this along the heading is not forward.
FORWARD_EPS_M = 1e-5
# A rate this much above the frames' own is more than the dataset holds.
RATE_SLACK = 1.05
LEFT_OUT_REASONS = ("short_future", "backward_or_stopped", "outside_crop")


@dataclass(frozen=True)
class Options:
    context: int = LOADERS["omnivla"][0]
    horizon: int = LOADERS["omnivla"][1]
    rate_hz: float | None = None
    image_size: tuple[int, int] | None = UPSTREAM_IMAGE_SIZE
    filter_backwards: bool = True
    dataset_name: str = "scand"
    train_share: float = 0.8


def _stem(bag: str) -> str:
    return bag[:-4] if bag.endswith(".bag") else bag


def loader_crop(width: int, height: int) -> tuple[int, int, int, int]:
    """(left, top, right, bottom) of the loaders' centre crop to 4:3 (torchvision's
    `center_crop` as `resize_and_aspect_crop` calls it)."""
    if width > height:
        w, h = int(height * LOADER_ASPECT), height
    else:
        w, h = width, int(width / LOADER_ASPECT)
    left, top = int(round((width - w) / 2.0)), int(round((height - h) / 2.0))
    return left, top, left + w, top + h


def resample(stamps_ns: list[int], rate_hz: float | None, anchor: int = 0) -> list[int]:
    """Positions into time-ordered `stamps_ns` kept at `rate_hz`: the anchor, then each frame at
    least 1/rate after the last kept (and, before the anchor, at least 1/rate before the next
    kept). Every position without a rate."""
    if rate_hz is None:
        return list(range(len(stamps_ns)))
    step = round(1e9 / rate_hz)
    kept = [anchor]
    for i in range(anchor + 1, len(stamps_ns)):
        if stamps_ns[i] - stamps_ns[kept[-1]] >= step:
            kept.append(i)
    earlier = [anchor]
    for i in range(anchor - 1, -1, -1):
        if stamps_ns[earlier[-1]] - stamps_ns[i] >= step:
            earlier.append(i)
    return earlier[:0:-1] + kept


def forward(pose_from: tuple[float, float, float], pose_to: tuple[float, float, float]) -> bool:
    """Whether the step between two frames goes forward along the first one's heading."""
    (x0, y0, yaw0), (x1, y1, _) = pose_from, pose_to
    return (x1 - x0) * np.cos(yaw0) + (y1 - y0) * np.sin(yaw0) >= FORWARD_EPS_M


def forward_stretches(poses: list[tuple[float, float, float]]) -> list[tuple[int, int]]:
    """(first, last) of each maximal run of two or more frames whose every step is forward."""
    runs, start = [], 0
    for i in range(1, len(poses) + 1):
        if i == len(poses) or not forward(poses[i - 1], poses[i]):
            if i - 1 > start:
                runs.append((start, i - 1))
            start = i
    return runs


def _sized(img: Image.Image, size: tuple[int, int]) -> bytes:
    """Upstream's copy of a frame: the centre crop to 4:3, resized."""
    buf = io.BytesIO()
    img.crop(loader_crop(*img.size)).resize(size).save(buf, format="JPEG", quality=EDITED_JPEG_QUALITY)
    return buf.getvalue()


def _stored(jpeg: bytes, size: tuple[int, int] | None) -> bytes:
    """A recorded frame's JPEG: as stored, or at `size`."""
    return jpeg if size is None else _sized(Image.open(io.BytesIO(jpeg)).convert("RGB"), size)


def _edited(rgb: np.ndarray, size: tuple[int, int] | None) -> bytes:
    """An edited scene's JPEG, full size or at `size`."""
    if size is not None:
        return _sized(Image.fromarray(rgb), size)
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, EDITED_JPEG_QUALITY])
    assert ok
    return data.tobytes()


def _write_trajectory(folder: Path, jpegs: list[bytes], poses: list[tuple[float, float, float]], labels: dict):
    """The folder; its traj_data.pkl carries `labels` (the trajectory's index.json entry) under
    "salsa", beside the two arrays the loaders read, so a loader that wants them has them."""
    folder.mkdir(parents=True, exist_ok=False)
    for i, data in enumerate(jpegs):
        (folder / f"{i}.jpg").write_bytes(data)
    traj = {"position": np.array([[x, y] for x, y, _ in poses], dtype=np.float64), "yaw": np.array([yaw for _, _, yaw in poses], dtype=np.float64),
            "salsa": labels}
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


def pair_window(stamps_ns: list[int], poses: list[tuple[float, float, float]], position: int, o: Options) -> tuple[list[int], int] | str:
    """The bag positions of a pair's trajectory with the first repeated to fill the context,
    and how many repeats; or why the pair cannot be a loader's current image."""
    kept = resample(stamps_ns, o.rate_hz, anchor=position)
    k = kept.index(position)
    before, after = kept[max(0, k - o.context):k], kept[k + 1:k + 1 + o.horizon]
    if len(after) < o.horizon:
        return "short_future"
    if o.filter_backwards:
        path = [position, *after]
        if not all(forward(poses[a], poses[b]) for a, b in zip(path, path[1:])):
            return "backward_or_stopped"
        path = [*before, position]
        backward = [j for j in range(1, len(path)) if not forward(poses[path[j - 1]], poses[path[j]])]
        if backward:
            before = before[backward[-1]:]
    pad = o.context - len(before)
    window = [*before, position, *after]
    return [window[0]] * pad + window, pad


def export(dataset: str | Path, out: str | Path, options: Options = Options()) -> tuple[dict, list[str]]:
    """Writes the layout and its split files; returns index.json's content and what was
    refused (bags or pairs whose names would not be one path component)."""
    o = options
    split_by_bag([], o.train_share)  # a bad share fails before anything is written
    ds = open_dataset(dataset)
    h = ds.handle
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stamps: dict[str, list[tuple[int, int]]] = {}
    for bag, index in h.frame_keys():
        stamps.setdefault(bag, []).append((h.frame_meta(bag, index)["stamp_ns"], index))
    trajectories: list[dict] = []
    refused: list[str] = []
    left_out: list[dict] = []
    # Per bag, its frames in time order (dataset indices, stamps, poses); the JPEGs stay in
    # the mapped file until written.
    frames_of: dict[str, tuple[list[int], list[int], list[tuple[float, float, float]]]] = {}
    spaced: list[np.ndarray] = []
    # A recorded frame's resized JPEG, made once for every pair window around it: kept for one
    # bag at a time (some 5 kB a frame); full size, the stored bytes need no work.
    exported: dict[str, dict[int, bytes]] = {}

    def jpeg(bag: str, index: int) -> bytes:
        if o.image_size is None:
            return h.frame_raw(bag, index)[1]
        if bag not in exported:
            exported.clear()
            exported[bag] = {}
        frames = exported[bag]
        if index not in frames:
            frames[index] = _stored(h.frame_raw(bag, index)[1], o.image_size)
        return frames[index]

    # Every bag checked before anything is written: a refused export leaves no trajectory.
    for bag in sorted(stamps):
        if not _named(_codec.check_bag_name, bag, f"bag {bag!r}", refused):
            continue
        ordered = sorted(stamps[bag])
        indices, bag_stamps = [i for _, i in ordered], [s for s, _ in ordered]
        formats = {h.frame_raw(bag, i)[0].lower() for i in indices}
        if not formats <= {"jpeg", "jpg"}:
            raise SystemExit(f"{dataset}: bag {bag} has images that are not JPEG ({sorted(formats)}); the GNM layout holds JPEGs")
        if o.rate_hz is not None and len(ordered) > 1:
            held = 1e9 / float(np.median(np.diff(bag_stamps)))
            if o.rate_hz > held * RATE_SLACK:
                raise ValueError(f"rate {o.rate_hz:g}: bag {bag} holds frames at {held:.3g} Hz (label.rate_hz); build it with "
                                 f"label.rate_hz = {o.rate_hz:g} to export at that rate")
        frames_of[bag] = (indices, bag_stamps, [h.frame_pose(bag, i) for i in indices])
    for bag, (indices, bag_stamps, poses) in frames_of.items():
        kept = resample(bag_stamps, o.rate_hz)
        kept_poses = [poses[i] for i in kept]
        if o.filter_backwards:
            parts = [(f"{_stem(bag)}_{k}", kept[a:b + 1]) for k, (a, b) in enumerate(forward_stretches(kept_poses))]
        else:
            parts = [(_stem(bag), kept)]
        for name, run in parts:
            run_stamps = [bag_stamps[i] for i in run]
            span = (run_stamps[-1] - run_stamps[0]) * 1e-9
            trajectories.append({"name": name, "kind": "recorded", "bag": bag, "frames": len(run), "frame_indices": [indices[i] for i in run],
                                 "rate_hz": round((len(run) - 1) / span, 4) if span > 0 else None})
            _write_trajectory(out / name, [jpeg(bag, indices[i]) for i in run], [poses[i] for i in run], trajectories[-1])
            spaced.append(np.array([poses[i][:2] for i in run]))
    pairs = ds.pairs()
    for start in range(0, len(pairs), 16):
        for p in pairs.batch(range(start, min(start + 16, len(pairs)))):
            bag, index = p["bag"], p["frame_index"]
            if bag not in frames_of or not _named(_codec.check_pair_id, p["pair_id"], f"pair {p['pair_id']!r}", refused):
                continue
            indices, bag_stamps, poses = frames_of[bag]
            position = indices.index(index)
            meta = p["meta"]
            patch = meta["patch"]
            left, top, right, bottom = loader_crop(p["edited"].shape[1], p["edited"].shape[0])
            inside = patch["x"] < right and patch["x"] + patch["width"] > left and patch["y"] < bottom and patch["y"] + patch["height"] > top
            window = pair_window(bag_stamps, poses, position, o) if inside else "outside_crop"
            if isinstance(window, str):
                left_out.append({"pair_id": p["pair_id"], "bag": bag, "frame_index": index, "reason": window})
                continue
            run, padded = window
            images = [_edited(p["edited"], o.image_size) if i == position else jpeg(bag, indices[i]) for i in run]
            name = f"{_stem(bag)}__{p['pair_id']}"
            trajectories.append({"name": name, "kind": "pair", "bag": bag, "pair_id": p["pair_id"], "pair_kind": meta["kind"],
                                 "category": meta["category"], "attributes": meta["attributes"], "variant": meta["variant"],
                                 "frame_index": index, "edited_frame": o.context, "padded_before": padded, "frames": len(run),
                                 "frame_indices": [indices[i] for i in run], "tier": p["tier"], "weight": p["weight"],
                                 "advantage_edited": p["advantage_edited"], "people_ground": p["people_ground"]})
            _write_trajectory(out / name, images, [poses[i] for i in run], trajectories[-1])
    sides = write_splits(out, trajectories, o.dataset_name, o.train_share)
    spacing = waypoint_spacing(spaced)
    listing = {"layout": "gnm", "dataset": str(dataset), "context": o.context, "horizon": o.horizon, "dataset_name": o.dataset_name,
               "rate_hz": o.rate_hz, "image_size": None if o.image_size is None else list(o.image_size), "filter_backwards": o.filter_backwards,
               "split": {"train_share": o.train_share, **sides}, "metric_waypoint_spacing": None if spacing is None else round(spacing, 4),
               "trajectories": trajectories, "left_out": left_out}
    (out / "index.json").write_text(json.dumps(listing, indent=1, sort_keys=True) + "\n")
    return listing, refused


def _image_size(text: str) -> tuple[int, int] | None:
    if text == "full":
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: WIDTHxHEIGHT (upstream's is 160x120) or full") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: a positive width and height")
    return w, h


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m salsa_workers.gnm_export", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--out", required=True)
    ap.add_argument("--loader", choices=sorted(LOADERS), default="omnivla",
                    help="the loader whose context_size and len_traj_pred set --context and --horizon [omnivla: 5 and 8]")
    ap.add_argument("--context", type=int, help="frames before a pair's frame in its trajectory (the loader's context_size)")
    ap.add_argument("--horizon", type=int, help="frames after it (the loader's len_traj_pred)")
    ap.add_argument("--rate", type=float, help="frames per second kept (at most the dataset's; upstream's is 4) [every frame]")
    ap.add_argument("--image-size", type=_image_size, default=UPSTREAM_IMAGE_SIZE,
                    help="WIDTHxHEIGHT after the centre crop to 4:3, or full for the stored JPEGs [160x120, upstream's]")
    ap.add_argument("--keep-backwards", action="store_true", help="do not cut the bags where the robot goes backward or stands")
    ap.add_argument("--dataset-name", default="scand", help="the split files' folder: data_splits/NAME/{train,test}")
    ap.add_argument("--train-share", type=float, default=0.8, help="the share of the bags (by name) in train; the rest in test")
    a = ap.parse_args(argv)
    if not a.dataset_name or "/" in a.dataset_name or a.dataset_name in (".", ".."):
        print(f"--dataset-name {a.dataset_name!r}: one folder name", file=sys.stderr)
        return 2
    context, horizon = LOADERS[a.loader]
    context, horizon = (context if a.context is None else a.context), (horizon if a.horizon is None else a.horizon)
    if context < 0 or horizon < 0 or (a.rate is not None and not (a.rate > 0 and np.isfinite(a.rate))):
        print("--context and --horizon: 0 or more; --rate: a positive number", file=sys.stderr)
        return 2
    out = Path(a.out)
    if out.exists() and any(out.iterdir()):
        print(f"{out} is not empty: export into a new folder", file=sys.stderr)
        return 2
    options = Options(context=context, horizon=horizon, rate_hz=a.rate, image_size=a.image_size, filter_backwards=not a.keep_backwards,
                      dataset_name=a.dataset_name, train_share=a.train_share)
    try:
        listing, refused = export(a.dataset, out, options)
    except ValueError as e:
        print(f"--{e}", file=sys.stderr)
        return 2
    for why in refused:
        print(f"{a.dataset}: {why}", file=sys.stderr)
    kinds = [t["kind"] for t in listing["trajectories"]]
    print(f"exported {kinds.count('recorded')} recorded and {kinds.count('pair')} counterfactual trajectories to {out} (GNM layout)"
          + (f"; {len(refused)} refused" if refused else ""))
    reasons = [x["reason"] for x in listing["left_out"]]
    if reasons:
        print(f"{len(reasons)} pairs left out, none of whose frames a loader would sample as the current image: "
              + ", ".join(f"{reasons.count(r)} {r}" for r in LEFT_OUT_REASONS if r in reasons) + " (index.json: left_out)")
    split = listing["split"]
    print(f"split by bag: {len(split['train'])} bags in {out}/data_splits/{a.dataset_name}/train, {len(split['test'])} in test"
          + ("" if split["test"] else " (one bag: nothing to test on without sharing it)" if len(split["train"]) == 1 else ""))
    rates = sorted({t["rate_hz"] for t in listing["trajectories"] if t["kind"] == "recorded" and t["rate_hz"]})
    if listing["metric_waypoint_spacing"] is not None:
        at = f"{rates[0]:.3g}" if rates[0] == rates[-1] else f"{rates[0]:.3g} to {rates[-1]:.3g}"
        print(f"metric_waypoint_spacing: {listing['metric_waypoint_spacing']} (data_config.yaml; the mean step between exported frames, at {at} Hz)")
    return 1 if refused else 0


if __name__ == "__main__":
    sys.exit(main())
