"""Reading a salsa dataset from Python through the Rust reader (`_codec.Dataset`): random
access by position and by pair id, filters, iteration, images as numpy arrays, trajectories
in metres, in the OmniVLA encoding and as step deltas, and the labels.

    from salsa_workers.reader import open_dataset
    ds = open_dataset("demo-out/dataset")
    pairs = ds.pairs(kind="object")          # a view; len(), [i], by_id(), iteration
    p = pairs[0]                             # dict: images, trajectories, labels, metadata
    frames = ds.frames()                     # every frame in time order

Objects here hold only the dataset's path until first used, so they pickle into DataLoader
worker processes and each process maps the files itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import _codec

# Metric spacing of SCAND's waypoints that OmniVLA normalises by (x and y divided by it).
SCAND_WAYPOINT_SPACING_M = 0.38
TIERS = {"NORMAL": 0, "SLOW_AVOID": 1, "STOP": 2}


def omnivla_encoding(traj: np.ndarray, spacing_m: float = SCAND_WAYPOINT_SPACING_M) -> np.ndarray:
    """(N, 3) metres and radians -> (N, 4): x / spacing, y / spacing, cos(yaw), sin(yaw)."""
    t = np.asarray(traj, dtype=np.float32)
    return np.stack([t[:, 0] / spacing_m, t[:, 1] / spacing_m, np.cos(t[:, 2]), np.sin(t[:, 2])], axis=1).astype(np.float32)


def step_deltas(traj: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 3): each waypoint minus the one before (the first minus the origin);
    yaw differences wrapped to [-pi, pi)."""
    t = np.asarray(traj, dtype=np.float32)
    d = np.diff(np.vstack([np.zeros((1, 3), np.float32), t]), axis=0)
    d[:, 2] = (d[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return d.astype(np.float32)


def _array(pixels) -> np.ndarray:
    data, (h, w, c) = pixels
    a = np.frombuffer(data, dtype=np.uint8).reshape(h, w, c)
    return a[:, :, 0] if c == 1 else a


def people_ground(boxes, people: list[_codec.Person] | None) -> list[list[float]]:
    """The ground points [x, y] (m, robot frame) of a pair's edited people: each box matched
    to the frame's detection with the same box (within 1 px, as `salsa eval` matches them);
    people without a ground point are left out."""
    out = []
    for b in boxes:
        best = min(((max(abs(p - q) for p, q in zip(d["box"], b)), d) for d in people or []), key=lambda t: t[0], default=None)
        if best is not None and best[0] < 1.0 and (ground := best[1]["ground"]) is not None:
            out.append(list(ground))
    return out


def _trajectories(prefix: str, traj, spacing_m: float) -> dict:
    if traj is None:
        return {f"{prefix}": None, f"{prefix}_omnivla": None, f"{prefix}_deltas": None}
    t = np.asarray(traj, dtype=np.float32).reshape(-1, 3)
    return {prefix: t, f"{prefix}_omnivla": omnivla_encoding(t, spacing_m), f"{prefix}_deltas": step_deltas(t)}


def frame_sample(meta: dict, image: np.ndarray | None, spacing_m: float) -> dict:
    """A frame's fields as arrays: the image (H, W, 3 RGB), trajectories, labels."""
    out = {"bag": meta["bag"], "index": meta["index"], "stamp_ns": meta["stamp_ns"], "image": image,
           "tier": meta["tier"], "tier_id": TIERS.get(meta["tier"], -1), "clearance": meta["clearance"],
           "future_min_clearance": meta["future_min_clearance"], "near_collision": meta["near_collision"],
           "oracle_index": meta["oracle_index"], "weight": meta["weight"]}
    out |= _trajectories("waypoints", meta["waypoints"], spacing_m)
    out |= _trajectories("target", meta["target"], spacing_m)
    return out


@dataclass
class Dataset:
    """A salsa dataset folder."""

    path: str
    spacing_m: float = SCAND_WAYPOINT_SPACING_M
    _handle: _codec.Dataset | None = field(default=None, repr=False, compare=False)

    @property
    def handle(self) -> _codec.Dataset:
        if self._handle is None:
            self._handle = _codec.Dataset(str(self.path))
        return self._handle

    def __getstate__(self):
        return {"path": self.path, "spacing_m": self.spacing_m, "_handle": None}

    def pairs(self, kind=None, category=None, attribute=None, tier=None, bag=None) -> Pairs:
        return Pairs(self, self.handle.filter(kind=kind, category=category, attribute=attribute, tier=tier, bag=bag))

    def frames(self) -> Frames:
        return Frames(self, self.handle.frame_keys())


def open_dataset(path, spacing_m: float = SCAND_WAYPOINT_SPACING_M) -> Dataset:
    ds = Dataset(str(path), spacing_m)
    _ = ds.handle  # fail now, with the reason, if it is not a dataset
    return ds


class _View:
    """A sequence of a dataset's samples; `batch` loads several at once (images decoded in
    parallel), and iteration goes 16 at a time."""

    what = "sample"

    def __init__(self, ds: Dataset, entries: list):
        self.ds, self.entries = ds, list(entries)

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, i: int) -> dict:
        if not -len(self) <= i < len(self):
            raise IndexError(f"{self.what} {i} of {len(self)}")
        return self.batch([i % len(self)])[0]

    def __iter__(self):
        for start in range(0, len(self), 16):
            yield from self.batch(range(start, min(start + 16, len(self))))

    def batch(self, positions) -> list[dict]:
        raise NotImplementedError


class Pairs(_View):
    """Pairs of a dataset (all, or those a filter kept), in dataset order."""

    what = "pair"

    @property
    def indices(self) -> list[int]:
        return self.entries

    def by_id(self, pair_id: str) -> dict:
        return self._load([self.ds.handle.pair_index(pair_id)])[0]

    def ids(self) -> list[str]:
        every = self.ds.handle.pair_ids()
        return [every[i] for i in self.indices]

    def batch(self, positions) -> list[dict]:
        """Several pairs at once: their images are decoded in parallel."""
        return self._load([self.indices[p] for p in positions])

    def metadata(self) -> list[dict]:
        """Every pair's sample without its images (no pixel is decoded)."""
        return self._load(self.indices, pixels=False)

    def _load(self, indices: list[int], pixels: bool = True) -> list[dict]:
        h = self.ds.handle
        images = h.pair_pixels(indices) if pixels else [None] * len(indices)
        out = []
        people: dict[tuple[str, int], list[_codec.Person] | None] = {}  # a frame's people, read once for all its pairs
        for i, decoded in zip(indices, images):
            meta = h.pair_meta(i)
            key = (meta["bag"], meta["frame_index"])
            if key not in people:
                people[key] = h.frame_people(*key)
            frame = frame_sample(h.frame_meta(meta["bag"], meta["frame_index"]), None, self.ds.spacing_m)
            del frame["image"]
            frame["frame_index"] = frame.pop("index")
            # The scenes' advantage labels (issue 11): +1 where a person is, -1 for an object scene.
            edited_advantage = -1.0 if meta["kind"] == "object" else 1.0
            scenes = {} if decoded is None else dict(zip(("original", "edited", "mask"), map(_array, decoded)))
            out.append({"pair_id": meta["pair_id"], "kind": meta["kind"], "meta": meta, **scenes,
                        "people_ground": people_ground(meta["boxes"], people[key]),
                        "advantage_original": 1.0, "advantage_edited": edited_advantage, **frame})
        return out


class Frames(_View):
    """Frames of a dataset in time order."""

    what = "frame"

    @property
    def keys(self) -> list[tuple[str, int]]:
        return self.entries

    def metadata(self) -> list[dict]:
        """Every frame's sample without its image and people (no pixel is decoded)."""
        h = self.ds.handle
        return [{k: v for k, v in frame_sample(h.frame_meta(bag, index), None, self.ds.spacing_m).items() if k != "image"}
                for bag, index in self.keys]

    def batch(self, positions) -> list[dict]:
        keys = [self.keys[p] for p in positions]
        h = self.ds.handle
        out = []
        for (bag, index), pixels in zip(keys, h.frame_pixels(keys)):
            s = frame_sample(h.frame_meta(bag, index), _array(pixels), self.ds.spacing_m)
            s["people"] = h.frame_people(bag, index)
            out.append(s)
        return out
