"""python -m salsa_workers.train.probe DATASET [--checkpoint RUN/checkpoint.pt] [--json OUT]:
the paper's layer-wise probe (issue 25). Per layer of the reference policy (the input image
itself, then each conv block's pooled map), a linear probe is fitted to tell person scenes
from their matched object scenes on the training split's object pairs and scored on the
held-out pairs (the trainer's split). Prints the accuracy per layer.

With a checkpoint it is the representation analysis: where the person/object distinction is
linearly decodable. Without one (an untrained network), it is a dataset check: a probe that
separates the two scenes well at the input layer or through random features separates them
by something the edit left (a seam, a fill's texture, a colour shift) as much as by the
person, and a policy can learn that shortcut.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

from .trainer import Data, ImageFeed, Policy, TrainConfig, initial_policy, load

INPUT_HW = (12, 20)  # the input layer's probe reads the image at this size (720 values)


def probe_accuracy(person: torch.Tensor, objects: torch.Tensor, train: torch.Tensor, steps: int = 300, weight_decay: float = 1e-3,
                   seed: int = 0) -> float:
    """Accuracy on the pairs not in `train` of a logistic regression fitted on those in it:
    `person` and `objects` are (N, D) features of the N pairs' two scenes.

    Each pair's features are taken relative to the pair's mean. Two frames differ far more than
    a person from the object in its place, and the held-out frames (later ones, or another
    bag's) differ from the training frames as a whole: fitted on the raw features, the probe's
    bias put every held-out scene on one side and it scored exactly 0.5 at every layer while
    ranking each held-out person scene above its object scene. Relative to the pair, what is
    left is what the edit changed. Features are then standardized on the training pairs, with
    a floor on the scale (a hundredth of the median feature's) so that a feature nearly
    constant in training does not dominate the held-out scores."""
    torch.manual_seed(seed)
    middle = (person.float() + objects.float()) / 2
    x = torch.cat([person.float() - middle, objects.float() - middle])
    y = torch.cat([torch.ones(len(person)), torch.zeros(len(objects))])
    fit = torch.cat([train, train])
    mean, std = x[fit].mean(dim=0), x[fit].std(dim=0)
    x = (x - mean) / std.clamp(min=max(1e-6, 0.01 * float(std.median())))
    w = torch.zeros(x.shape[1], requires_grad=True)
    b = torch.zeros((), requires_grad=True)
    opt = torch.optim.Adam([w, b], lr=0.05, weight_decay=weight_decay)
    for _ in range(steps):
        opt.zero_grad()
        F.binary_cross_entropy_with_logits(x[fit] @ w + b, y[fit]).backward()
        opt.step()
    with torch.no_grad():
        test = ~fit
        return float((((x[test] @ w + b) > 0).float() == y[test]).float().mean())


def _cat(parts: list[list[torch.Tensor]]) -> list[torch.Tensor]:
    return [torch.cat(layer) for layer in zip(*parts)]


@torch.no_grad()
def layer_features(policy: Policy, images: torch.Tensor) -> list[torch.Tensor]:
    """The input (downsampled) and each block's pooled features, for each image."""
    blocks: list[list[torch.Tensor]] = []
    for s in range(0, len(images), 64):
        for i, f in enumerate(policy.layers(images[s:s + 64])):
            if i == len(blocks):
                blocks.append([])
            blocks[i].append(f)
    return [F.interpolate(images, size=INPUT_HW, mode="area").flatten(1)] + [torch.cat(b) for b in blocks]


def probe(data: Data, policy: Policy) -> dict[str, float | int]:
    """Accuracy per layer on the held-out object pairs; `pairs` and `held_out_pairs` counts."""
    pairs = [p for p in data.object_pairs if p["key"] in data.frames]
    held = torch.tensor([p["key"] in data.held_out for p in pairs])
    if held.all() or not held.any():  # one split empty: alternate the pairs instead
        held = torch.arange(len(pairs)) % 2 == 1
    if len(pairs) < 4:
        raise ValueError(f"{len(pairs)} object pairs: the probe needs at least 4")
    policy.eval()
    # 64 pairs' scenes at a time, streamed: only the features are kept.
    person_parts, object_parts = [], []
    for scenes in ImageFeed(data.images, cache_mb=0).steps([[p["images"] for p in pairs[s:s + 64]] for s in range(0, len(pairs), 64)]):
        both = torch.stack(scenes)
        person_parts.append(layer_features(policy, both[:, 0]))
        object_parts.append(layer_features(policy, both[:, 1]))
    person, objects = _cat(person_parts), _cat(object_parts)
    names = ["input"] + [f"block{i + 1}" for i in range(len(person) - 1)]
    out: dict[str, float | int] = {"pairs": len(pairs), "held_out_pairs": int(held.sum())}
    for name, a, b in zip(names, person, objects):
        out[name] = round(probe_accuracy(a, b, ~held), 4)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m salsa_workers.train.probe", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--checkpoint", help="a run's checkpoint.pt (without: an untrained network, the dataset check)")
    ap.add_argument("--seed", type=int, default=0, help="the untrained network's seed")
    ap.add_argument("--json", help="also write the accuracies here")
    a = ap.parse_args(argv)
    if a.checkpoint:
        state = torch.load(a.checkpoint, weights_only=False)
        c = state["config"]
        policy = Policy(c.get("mid_layer_fusion", True), c.get("advantage_conditioning", False))
        policy.load_state_dict(state["policy"])
        what = a.checkpoint
    else:
        policy = initial_policy(TrainConfig(seed=a.seed))
        what = f"an untrained network (seed {a.seed})"
    try:
        result = probe(load(a.dataset), policy)
    except ValueError as e:
        print(f"{a.dataset}: {e}", file=sys.stderr)
        return 2
    print(f"layer-wise probe of {what}: person scenes against their object scenes, {result['held_out_pairs']} of "
          f"{result['pairs']} pairs held out")
    for k, v in result.items():
        if k not in ("pairs", "held_out_pairs"):
            print(f"  {k:8s} {v:.3f}")
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
