"""The reference trainer of the SALSA objective (issues 11, 25): a small CNN policy over the
camera image predicting 8 waypoints [x, y, yaw], whose head reads an intermediate feature map
as well as the last (the paper's mid-layer fusion); stage 1 on person-object and appearance
pairs, then stage 2 on frames with EWC towards stage 1's parameters (the diagonal Fisher over
safe frames); checkpoints after every epoch, a JSONL metrics log, and `salsa eval`
predictions for the held-out frames and pairs.

The advantage: the paper conditions the policy on a label (+1 person scene, -1 object scene).
A policy given the label can meet the hinge through the label rather than the image, and at
deployment nobody knows which scene a frame is. By default the policy is given no label: the
hinge between a person scene and its object scene can then be met only by what the images
show. `advantage_conditioning=True` is the paper's scheme, for the ablation.

Held out (deterministic): the last quarter of the bags by name (at least one); with a single
bag, the last quarter of its frames in time, so that a demo dataset can be scored too.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..reader import TIERS, open_dataset
from ..reader import Dataset as ReaderDataset
from .losses import ObjectiveConfig, bc_loss, ewc_loss, fisher_diagonal, stage1_loss, stage2_loss

IMAGE_HW = (96, 160)  # the policy's input: the 1280x720 frame scaled down 7.5x (keeps 16:9)
HOLDOUT_SHARE = 0.25


@dataclass(frozen=True)
class TrainConfig:
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    stage1_epochs: int = 3
    stage2_epochs: int = 3
    batch_size: int = 8
    learning_rate: float = 1e-3
    seed: int = 0
    # Which parts of the objective run: behaviour cloning alone is stage 1 with cf and inv off
    # and no stage 2 (the closed-loop experiment's rows).
    stage1: bool = True
    stage2: bool = True
    counterfactual: bool = True
    # Each part of the objective can be switched off for the ablations.
    mid_layer_fusion: bool = True
    ewc: bool = True
    ewc_frames: int = 64  # samples the Fisher is estimated over (one gradient each)
    # What the Fisher protects: "safe" (the paper's L_EWC: L_bc's gradient on NORMAL frames)
    # or "counterfactual" (its ablation B4: the stage-1 loss's on training object pairs).
    ewc_on: str = "safe"
    advantage_conditioning: bool = False


class Policy(nn.Module):
    """Camera image (B, 3, 96, 160) in [0, 1] (and, when conditioned, the advantage (B,)) ->
    (B, 8, 3) waypoints. Four conv blocks; the head reads the last one's pooled features and,
    with `mid_layer_fusion`, the second's (the intermediate map)."""

    MID_LAYER = 1  # the block whose map is fused (0-based)
    CHANNELS = (3, 16, 32, 64, 64)

    def __init__(self, mid_layer_fusion: bool = True, conditioned: bool = False):
        super().__init__()
        c = self.CHANNELS
        self.blocks = nn.ModuleList([nn.Sequential(nn.Conv2d(c[i], c[i + 1], 3, stride=2, padding=1), nn.ReLU()) for i in range(4)])
        self.mid_layer_fusion, self.conditioned = mid_layer_fusion, conditioned
        width = c[-1] + (c[self.MID_LAYER + 1] if mid_layer_fusion else 0) + (1 if conditioned else 0)
        self.head = nn.Sequential(nn.Linear(width, 128), nn.ReLU(), nn.Linear(128, 8 * 3))

    def layers(self, image: torch.Tensor) -> list[torch.Tensor]:
        """Each block's feature map, average-pooled: (B, channels) per layer (the probe's input)."""
        out, x = [], image
        for block in self.blocks:
            x = block(x)
            out.append(x.mean(dim=(2, 3)))
        return out

    def forward(self, image: torch.Tensor, advantage: torch.Tensor | None = None) -> torch.Tensor:
        f = self.layers(image)
        parts = [f[-1]] + ([f[self.MID_LAYER]] if self.mid_layer_fusion else [])
        if self.conditioned:
            if advantage is None:
                raise ValueError("a conditioned policy needs the advantage")
            parts.append(advantage[:, None])
        return self.head(torch.cat(parts, dim=1)).view(-1, 8, 3)


def _small(rgb: np.ndarray) -> torch.Tensor:
    t = torch.from_numpy(np.array(rgb)).permute(2, 0, 1)[None].float() / 255.0  # a writable copy of the read-only pixels
    return F.interpolate(t, size=IMAGE_HW, mode="area")[0]


def split(frames: list[dict]) -> set[tuple[str, int]]:
    """The held-out frames' (bag, index): the last quarter of the bags, or of a single bag's
    frames in time."""
    bags = sorted({f["bag"] for f in frames})
    if len(bags) > 1:
        held = set(bags[len(bags) - max(1, math.ceil(HOLDOUT_SHARE * len(bags))):])
        return {(f["bag"], f["index"]) for f in frames if f["bag"] in held}
    ordered = sorted(frames, key=lambda f: f["stamp_ns"])
    return {(f["bag"], f["index"]) for f in ordered[len(ordered) - max(1, math.ceil(HOLDOUT_SHARE * len(ordered))):]}


Ref = tuple  # ("frame", position in the frames view) or ("pair", position in the pairs view)


class DatasetImages(torch.utils.data.Dataset):
    """The policy's inputs, decoded from the dataset when asked: a frame's ref gives its image
    (3, H, W), a pair's its original and edited scenes (2, 3, H, W). Each process that reads
    (every DataLoader worker) opens the dataset itself: its files are memory-mapped, so nothing
    of it is held but the pages being read."""

    def __init__(self, path: str):
        self.path = path
        self._ds: ReaderDataset | None = None

    def __getstate__(self):
        return {"path": self.path, "_ds": None}

    def __getitem__(self, ref: Ref) -> torch.Tensor:
        return self.__getitems__([ref])[0]

    def __getitems__(self, refs: list[Ref]) -> list[torch.Tensor]:
        if self._ds is None:
            self._ds = open_dataset(self.path)
        ds = self._ds
        out: dict[Ref, torch.Tensor] = {}
        frames = [r for r in refs if r[0] == "frame"]
        for r, f in zip(frames, ds.frames().batch([r[1] for r in frames])):
            out[r] = _small(f["image"])
        pairs = [r for r in refs if r[0] == "pair"]
        for r, p in zip(pairs, ds.pairs().batch([r[1] for r in pairs])):
            out[r] = torch.stack([_small(p["original"]), _small(p["edited"])])
        return [out[r] for r in refs]


class TensorImages(torch.utils.data.Dataset):
    """Images already in memory, by ref (a dataset made in code)."""

    def __init__(self, table: dict[Ref, torch.Tensor]):
        self.table = table

    def __getitem__(self, ref: Ref) -> torch.Tensor:
        return self.table[ref]


@dataclass
class Data:
    """What training reads: the labels of every frame and pair, read once, and where their
    images come from (decoded when a step needs them, at the policy's resolution)."""

    frames: dict[tuple[str, int], dict]  # key -> {image: ref, waypoints, target, weight, tier_id}
    object_pairs: list[dict]  # {pair_id, key, images: ref (original, edited), people}
    appearance_groups: list[list[Ref]]  # per frame: its appearance variants' pairs (their edited scenes)
    held_out: set[tuple[str, int]]
    images: torch.utils.data.Dataset


def load(dataset: str) -> Data:
    ds = open_dataset(dataset)
    frames, metas = {}, []
    for position, f in enumerate(ds.frames().metadata()):
        key = (f["bag"], f["index"])
        metas.append({"bag": f["bag"], "index": f["index"], "stamp_ns": f["stamp_ns"]})
        frames[key] = {"image": ("frame", position), "waypoints": torch.tensor(f["waypoints"], dtype=torch.float32),
                       "target": None if f["target"] is None else torch.tensor(f["target"], dtype=torch.float32),
                       "weight": float(f["weight"] or 0.0), "tier_id": f["tier_id"]}
    held = split(metas)
    objects: list[dict] = []
    groups: dict[tuple[str, int], list[Ref]] = {}
    for position, p in enumerate(ds.pairs().metadata()):
        key = (p["bag"], p["frame_index"])
        if p["kind"] == "object":
            objects.append({"pair_id": p["pair_id"], "key": key, "images": ("pair", position),
                            "people": torch.tensor(p["people_ground"], dtype=torch.float32).reshape(-1, 2)})
        elif p["kind"] == "appearance" and key not in held:
            groups.setdefault(key, []).append(("pair", position))
    return Data(frames, objects, [g for _, g in sorted(groups.items()) if len(g) >= 2], held, DatasetImages(str(dataset)))


def _as_list(batch: list[torch.Tensor]) -> list[torch.Tensor]:
    return batch


class ImageFeed:
    """Each training step's images, streamed from `Data.images` through a PyTorch DataLoader
    with `workers` processes, and kept, once decoded, while the kept images take at most
    `cache_mb` (nothing is dropped once kept, so a step planned on a kept image finds it)."""

    def __init__(self, images: torch.utils.data.Dataset, workers: int = 2, cache_mb: float = 1024.0):
        self.images, self.workers, self.budget = images, workers, int(cache_mb * 2**20)
        self.kept: dict[Ref, torch.Tensor] = {}
        self.kept_bytes = 0
        self.decoded = 0  # images decoded (a pair counts once), over the feed's life

    def steps(self, plan: list[list[Ref]]):
        """Yields, for each step of `plan`, its refs' tensors in order."""
        wanted = [[r for r in dict.fromkeys(step) if r not in self.kept] for step in plan]
        in_memory = isinstance(self.images, TensorImages)
        loader = torch.utils.data.DataLoader(self.images, batch_sampler=[w for w in wanted if w], collate_fn=_as_list,
                                             num_workers=0 if in_memory else self.workers)
        fetched = iter(loader)
        for step, want in zip(plan, wanted):
            got = dict(zip(want, next(fetched))) if want else {}
            self.decoded += 0 if in_memory else len(got)
            for r, t in got.items():
                size = t.element_size() * t.nelement()
                if r not in self.kept and self.kept_bytes + size <= self.budget:
                    # A copy: a tensor from a worker holds a shared-memory file descriptor for
                    # as long as it lives, and a few thousand kept would exhaust the process's.
                    self.kept[r] = t.clone()
                    self.kept_bytes += size
            yield [got[r] if r in got else self.kept[r] for r in step]


def _people(batch: list[dict]) -> tuple[torch.Tensor, torch.Tensor]:
    n = max(1, max(len(b["people"]) for b in batch))
    people, present = torch.zeros(len(batch), n, 2), torch.zeros(len(batch), n, dtype=torch.bool)
    for i, b in enumerate(batch):
        people[i, :len(b["people"])] = b["people"]
        present[i, :len(b["people"])] = True
    return people, present


def initial_policy(config: TrainConfig) -> Policy:
    """The network a run with `config` starts from: its weights follow from its seed alone."""
    torch.manual_seed(config.seed)
    return Policy(config.mid_layer_fusion, config.advantage_conditioning)


def _chunks(items: list, size: int) -> list[list]:
    return [items[s:s + size] for s in range(0, len(items), size)]


class Trainer:
    """`workers` and `cache_mb` say how images are read (ImageFeed); they change no result."""

    def __init__(self, data: Data, config: TrainConfig, run: Path, workers: int = 2, cache_mb: float = 1024.0):
        if config.ewc_on not in ("safe", "counterfactual"):
            raise ValueError(f"ewc_on = {config.ewc_on!r}: safe or counterfactual")
        self.data, self.config, self.run = data, config, run
        self.feed = ImageFeed(data.images, workers, cache_mb)
        self.policy = initial_policy(config)
        self.optim = torch.optim.Adam(self.policy.parameters(), lr=config.learning_rate)
        self.done: list[tuple[int, int]] = []  # (stage, epoch) finished
        # Stage 1's parameters and their Fisher over safe frames, once stage 2 starts.
        self.ewc: dict[str, list[torch.Tensor]] | None = None

    def advantage(self, n: int, value: float) -> torch.Tensor | None:
        return torch.full((n,), value) if self.config.advantage_conditioning else None

    def safe_frames(self) -> list[tuple[str, int]]:
        """The training frames labelled NORMAL, evenly spaced, at most `ewc_frames`."""
        d = self.data
        safe = [k for k, f in sorted(d.frames.items()) if k not in d.held_out and f["tier_id"] == TIERS["NORMAL"]]
        step = max(1, math.ceil(len(safe) / max(1, self.config.ewc_frames)))
        return safe[::step][:self.config.ewc_frames]

    def consolidate(self):
        """theta* and F: the gradient at stage 1's parameters of each safe frame's L_bc (the
        paper's safe-frame Fisher), or of each training pair's stage-1 loss (`ewc_on`)."""
        d, c, params = self.data, self.config, [p for p in self.policy.parameters()]
        keys = self.safe_frames()
        pairs = [p for p in d.object_pairs if p["key"] not in d.held_out and p["key"] in d.frames]
        pairs = pairs[::max(1, math.ceil(len(pairs) / max(1, c.ewc_frames)))][:c.ewc_frames]

        def safe_losses() -> list[torch.Tensor]:
            out = []
            images = [t for step in self.feed.steps(_chunks([d.frames[k]["image"] for k in keys], c.batch_size)) for t in step]
            for k, image in zip(keys, images):
                pred = self.policy(image[None], self.advantage(1, c.objective.advantage_person))
                out.append(bc_loss(pred, d.frames[k]["waypoints"][None]))
            return out

        def pair_losses() -> list[torch.Tensor]:
            out = []
            scenes = [t for step in self.feed.steps(_chunks([p["images"] for p in pairs], c.batch_size)) for t in step]
            for p, (original, edited) in zip(pairs, scenes):
                people, present = _people([p])
                person = self.policy(original[None], self.advantage(1, c.objective.advantage_person))
                obj = self.policy(edited[None], self.advantage(1, c.objective.advantage_object))
                loss, _ = stage1_loss(predicted_person=person, recorded=d.frames[p["key"]]["waypoints"][None], predicted_object=obj,
                                      people=people, present=present, config=c.objective)
                out.append(loss)
            return out

        losses, samples = (safe_losses, keys) if c.ewc_on == "safe" else (pair_losses, pairs)
        fisher = fisher_diagonal(params, losses) if samples else [torch.zeros_like(p) for p in params]
        self.ewc = {"anchor": [p.detach().clone() for p in params], "fisher": fisher}

    def plan(self) -> list[tuple[int, int]]:
        c = self.config
        return [(1, e) for e in range(c.stage1_epochs if c.stage1 else 0)] + [(2, e) for e in range(c.stage2_epochs if c.stage2 else 0)]

    def checkpoint(self) -> Path:
        return self.run / "checkpoint.pt"

    def save(self):
        tmp = self.checkpoint().with_suffix(".tmp")
        torch.save({"policy": self.policy.state_dict(), "optim": self.optim.state_dict(), "done": self.done, "config": asdict(self.config),
                    "ewc": self.ewc}, tmp)
        tmp.replace(self.checkpoint())

    def resume(self) -> bool:
        if not self.checkpoint().exists():
            return False
        state = torch.load(self.checkpoint(), weights_only=False)
        if state["config"] != asdict(self.config):
            raise SystemExit(f"{self.checkpoint()}: made with another configuration; start a new --out or drop --resume")
        self.policy.load_state_dict(state["policy"])
        self.optim.load_state_dict(state["optim"])
        self.done = [tuple(d) for d in state["done"]]
        self.ewc = state.get("ewc")
        return True

    def log(self, record: dict):
        with open(self.run / "metrics.jsonl", "a") as f:
            f.write(json.dumps(record, sort_keys=True) + "\n")

    def step(self, loss: torch.Tensor):
        self.optim.zero_grad()
        loss.backward()
        self.optim.step()

    def stage1_epoch(self, epoch: int, rng: np.random.Generator, progress) -> dict:
        c, d = self.config, self.data
        train = [p for p in d.object_pairs if p["key"] not in d.held_out and p["key"] in d.frames]
        if not train:
            return {}
        order = rng.permutation(len(train))
        sums: dict[str, float] = {}
        steps = 0
        batches = [[train[i] for i in chunk] for chunk in _chunks(list(order), c.batch_size)]
        with_group = c.counterfactual and bool(d.appearance_groups)
        # Each step's images: its pairs' scenes, then two appearance variants of one frame.
        plan = [[b["images"] for b in batch] + (d.appearance_groups[(step + epoch) % len(d.appearance_groups)][:2] if with_group else [])
                for step, batch in enumerate(batches)]
        for batch, images in zip(batches, self.feed.steps(plan)):
            scenes = torch.stack(images[:len(batch)])
            recorded = torch.stack([d.frames[b["key"]]["waypoints"] for b in batch])
            plus = self.advantage(len(batch), c.objective.advantage_person)
            person = self.policy(scenes[:, 0], plus)
            kwargs: dict = {}
            if c.counterfactual:
                people, present = _people(batch)
                minus = self.advantage(len(batch), c.objective.advantage_object)
                kwargs = {"predicted_object": self.policy(scenes[:, 1], minus), "people": people, "present": present}
                if with_group:
                    variants = torch.stack([variant[1] for variant in images[len(batch):]])
                    pred = self.policy(variants, self.advantage(2, c.objective.advantage_person))
                    kwargs["appearance"] = (pred[:1], pred[1:])
            loss, terms = stage1_loss(predicted_person=person, recorded=recorded, config=c.objective, **kwargs)
            self.step(loss)
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
            sums["total"] = sums.get("total", 0.0) + float(loss.detach())
            steps += 1
            progress.update(1)
        return {k: v / steps for k, v in sums.items()}

    def stage2_epoch(self, epoch: int, rng: np.random.Generator, progress) -> dict:
        c, d = self.config, self.data
        train = [k for k, f in sorted(d.frames.items()) if k not in d.held_out and f["target"] is not None]
        if not train:
            return {}
        # Tier-balanced: each tier drawn as often as the others, with replacement.
        tiers = np.array([d.frames[k]["tier_id"] for k in train])
        counts = {t: int((tiers == t).sum()) for t in set(tiers.tolist())}
        p = np.array([1.0 / counts[t] for t in tiers.tolist()])
        order = rng.choice(len(train), size=len(train), p=p / p.sum())
        if c.ewc and c.stage1 and self.ewc is None:
            self.consolidate()
        params = list(self.policy.parameters())
        total, ewc_total, steps = 0.0, 0.0, 0
        batches = [[train[i] for i in chunk] for chunk in _chunks(list(order), c.batch_size)]
        for keys, images in zip(batches, self.feed.steps([[d.frames[k]["image"] for k in keys] for keys in batches])):
            image = torch.stack(images)
            pred = self.policy(image, self.advantage(len(keys), c.objective.advantage_person))
            target = torch.stack([d.frames[k]["target"] for k in keys])
            weight = torch.tensor([d.frames[k]["weight"] for k in keys])
            loss = stage2_loss(pred, target, weight)
            total += float(loss.detach())
            if c.ewc and self.ewc is not None:
                protect = ewc_loss(params, self.ewc["anchor"], self.ewc["fisher"], c.objective.lambda_ewc)
                ewc_total += float(protect.detach())
                loss = loss + protect
            self.step(loss)
            steps += 1
            progress.update(1)
        return {"stage2": total / steps, **({"ewc": ewc_total / steps} if c.ewc and self.ewc is not None else {})}

    def fit(self, resume: bool = False):
        from tqdm import tqdm

        if resume and self.resume():
            print(f"resumed from {self.checkpoint()}: {len(self.done)} epochs done", file=sys.stderr)
        todo = [e for e in self.plan() if e not in self.done]
        c, d = self.config, self.data
        n1 = math.ceil(sum(p["key"] not in d.held_out for p in d.object_pairs) / c.batch_size)
        n2 = math.ceil(sum(k not in d.held_out and f["target"] is not None for k, f in d.frames.items()) / c.batch_size)
        with tqdm(total=sum(n1 if s == 1 else n2 for s, _ in todo), desc="training", unit="step") as progress:
            for stage, epoch in todo:
                # Each epoch's order from (seed, stage, epoch) alone: a resumed run draws as an uninterrupted one.
                rng = np.random.default_rng([c.seed, stage, epoch])
                terms = (self.stage1_epoch if stage == 1 else self.stage2_epoch)(epoch, rng, progress)
                self.done.append((stage, epoch))
                self.log({"stage": stage, "epoch": epoch, **{k: round(v, 6) for k, v in terms.items()}})
                self.save()

    @torch.no_grad()
    def predict(self) -> Path:
        """`salsa eval`'s JSONL for the held-out frames and object pairs (a conditioned policy
        at advantage +1: how it is run)."""
        d = self.data
        out = self.run / "predictions.jsonl"
        self.policy.eval()
        with open(out, "w") as f:
            held = _chunks(sorted(k for k in d.frames if k in d.held_out), 32)
            for keys, images in zip(held, self.feed.steps([[d.frames[k]["image"] for k in keys] for keys in held])):
                pred = self.policy(torch.stack(images), self.advantage(len(keys), self.config.objective.advantage_person))
                for (bag, index), w in zip(keys, pred.tolist()):
                    f.write(json.dumps({"bag": bag, "index": index, "waypoints": w}) + "\n")
            pairs = _chunks([p for p in d.object_pairs if p["key"] in d.held_out], 16)
            for chunk, scenes in zip(pairs, self.feed.steps([[p["images"] for p in chunk] for chunk in pairs])):
                for p, both_scenes in zip(chunk, scenes):
                    both = self.policy(both_scenes, self.advantage(2, self.config.objective.advantage_person)).tolist()
                    f.write(json.dumps({"pair_id": p["pair_id"], "original": both[0], "edited": both[1]}) + "\n")
        self.policy.train()
        return out
