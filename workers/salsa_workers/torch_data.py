"""PyTorch map-style datasets over a salsa dataset: pairs (person scene and counterfactual
scene with their trajectories, labels and weights) and frames, and a collate function.
They pickle to DataLoader workers (num_workers > 0) by path; each worker maps the files.

    from torch.utils.data import DataLoader
    from salsa_workers.torch_data import PairDataset, collate
    loader = DataLoader(PairDataset("demo-out/dataset", kind="object"), batch_size=8, num_workers=2, collate_fn=collate)
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .reader import SCAND_WAYPOINT_SPACING_M, Dataset

# Fields that become tensors; the others (ids, metadata) stay lists in a batch.
_IMAGE_KEYS = ("original", "edited", "mask", "image")
_ARRAY_KEYS = ("waypoints", "waypoints_omnivla", "waypoints_deltas", "target", "target_omnivla", "target_deltas")
_NUMBER_KEYS = ("tier_id", "clearance", "future_min_clearance", "weight", "oracle_index", "advantage_original", "advantage_edited")


def _tensors(sample: dict) -> dict:
    out = {}
    for k, v in sample.items():
        if k in _IMAGE_KEYS and v is not None:
            t = torch.from_numpy(np.ascontiguousarray(v))
            out[k] = t.permute(2, 0, 1).contiguous() if t.dim() == 3 else t  # (C, H, W) uint8; masks (H, W)
        elif k in _ARRAY_KEYS and v is not None:
            out[k] = torch.from_numpy(np.asarray(v, dtype=np.float32))
        elif k in _NUMBER_KEYS:
            out[k] = torch.tensor(float("nan") if v is None else float(v), dtype=torch.float32)
        else:
            out[k] = v
    return out


class PairDataset(torch.utils.data.Dataset):
    def __init__(self, path, spacing_m: float = SCAND_WAYPOINT_SPACING_M, **filters):
        self.ds = Dataset(str(path), spacing_m)
        self.view = self.ds.pairs(**filters)

    def __len__(self) -> int:
        return len(self.view)

    def __getitem__(self, i: int) -> dict:
        return _tensors(self.view[i])


class FrameDataset(torch.utils.data.Dataset):
    def __init__(self, path, spacing_m: float = SCAND_WAYPOINT_SPACING_M):
        self.ds = Dataset(str(path), spacing_m)
        self.view = self.ds.frames()

    def __len__(self) -> int:
        return len(self.view)

    def __getitem__(self, i: int) -> dict:
        s = _tensors(self.view[i])
        s.pop("people", None)
        return s


def collate(samples: list[dict]) -> dict:
    """Tensors of the same shape are stacked; an unknown (None) trajectory becomes NaNs and
    `<key>_known` says which; everything else is a list."""
    out: dict[str, Any] = {}
    for k in samples[0]:
        vals = [s[k] for s in samples]
        if k in _ARRAY_KEYS:
            shape = next((v.shape for v in vals if v is not None), None)
            if shape is None:
                out[k] = None
                continue
            out[f"{k}_known"] = torch.tensor([v is not None for v in vals])
            out[k] = torch.stack([v if v is not None else torch.full(shape, float("nan")) for v in vals])
        elif all(isinstance(v, torch.Tensor) for v in vals) and len({tuple(v.shape) for v in vals}) == 1:
            out[k] = torch.stack(vals)
        else:
            out[k] = vals
    return out


class AppearanceGroups(torch.utils.data.Sampler):
    """A batch sampler over a PairDataset: each batch is the appearance variants of one frame
    (at least two), for L_inv; frames in dataset order, or shuffled by `generator`."""

    def __init__(self, pairs: PairDataset, generator: torch.Generator | None = None):
        h = pairs.ds.handle
        groups: dict[tuple[str, int], list[int]] = {}
        for position, i in enumerate(pairs.view.indices):
            meta = h.pair_meta(i)
            if meta["kind"] == "appearance":
                groups.setdefault((meta["bag"], meta["frame_index"]), []).append(position)
        self.groups = [g for _, g in sorted(groups.items()) if len(g) >= 2]
        self.generator = generator

    def __len__(self) -> int:
        return len(self.groups)

    def __iter__(self):
        order = torch.randperm(len(self.groups), generator=self.generator).tolist() if self.generator is not None else range(len(self.groups))
        for g in order:
            yield list(self.groups[g])


def tier_balanced_sampler(frames: FrameDataset, generator: torch.Generator | None = None) -> torch.utils.data.WeightedRandomSampler:
    """Draws frames with replacement so that each tier (NORMAL, SLOW_AVOID, STOP, unknown)
    comes as often as the others, len(frames) draws an epoch."""
    h = frames.ds.handle
    tiers = [h.frame_meta(bag, index)["tier"] for bag, index in frames.view.entries]
    counts = {t: tiers.count(t) for t in set(tiers)}
    weights = [1.0 / counts[t] for t in tiers]
    return torch.utils.data.WeightedRandomSampler(weights, num_samples=len(tiers), replacement=True, generator=generator)
