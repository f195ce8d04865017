"""The SALSA objective as plain PyTorch functions (issue 11; the paper's definitions).

Trajectories are (B, 8, 3) tensors of waypoints [x, y, yaw] in the robot frame (metres,
radians), as `salsa inspect frames` and `salsa eval` have them. People positions are
(B, P, 2) ground points [x, y] with a (B, P) boolean mask of which are real (pairs replace
1 to n people, so batches are padded).

Stage 1, social behavioural alignment, on person-object pairs:
    L = L_bc + lambda_cf * L_cf + lambda_inv * L_inv (+ lambda_sem * L_sem)
Stage 2, temporal safety alignment, on frames: regression to each frame's `target`
weighted by its `weight`, plus elastic weight consolidation towards stage 1's parameters:
    L = L_hindsight + lambda_ewc / 2 * sum_i F_i (theta_i - theta*_i)^2
with F the diagonal Fisher information over safe (NORMAL) frames.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class ObjectiveConfig:
    """Margins, weights and lambdas of the objective (the paper's values by default)."""

    margin_m: float = 0.15  # m of L_cf: the person must get this much more room than the object
    lambda_cf: float = 1.0
    lambda_inv: float = 0.3
    # L_sem belongs to a VLA's token head: it counts only where the policy has one (a hook;
    # the reference policy has none).
    lambda_sem: float = 3.0
    # Stage 2's EWC. The paper gives no value; the Fisher is normalized to a mean of 1 over the
    # parameters (`fisher_diagonal`), so that lambda weighs a mean squared parameter change
    # against the hindsight loss whatever the network's size.
    lambda_ewc: float = 1.0
    # Advantage labels the policy is conditioned on in stage 1.
    advantage_person: float = 1.0
    advantage_object: float = -1.0


def bc_loss(predicted: torch.Tensor, recorded: torch.Tensor) -> torch.Tensor:
    """L_bc: mean squared error between the predicted and the recorded trajectory, over the
    batch, the waypoints and their three components."""
    return torch.mean((predicted - recorded) ** 2)


def clearance_to_people(trajectory: torch.Tensor, people: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    """(B,) least distance (m) from any waypoint's (x, y) to any present person's ground
    point. A sample without a present person gets +inf."""
    d = torch.cdist(trajectory[..., :2], people)  # (B, 8, P)
    d = d.masked_fill(~present[:, None, :], float("inf"))
    return d.amin(dim=(1, 2))


def counterfactual_loss(person_scene: torch.Tensor, object_scene: torch.Tensor, people: torch.Tensor, present: torch.Tensor,
                        margin_m: float = 0.15) -> torch.Tensor:
    """L_cf = max(0, m - (c_person - c_object)): c_person is the clearance of the trajectory
    predicted for the person scene from the replaced people's ground positions, c_object the
    clearance of the one predicted for the matched object scene from the same positions.
    Mean over the samples that have a person."""
    c_person = clearance_to_people(person_scene, people, present)
    c_object = clearance_to_people(object_scene, people, present)
    keep = torch.isfinite(c_person) & torch.isfinite(c_object)
    if not keep.any():
        return person_scene.sum() * 0.0
    return torch.clamp(margin_m - (c_person[keep] - c_object[keep]), min=0.0).mean()


def invariance_loss(first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
    """L_inv: mean squared difference between the trajectories predicted for two appearance
    variants of the same pedestrian scene."""
    return torch.mean((first - second) ** 2)


def stage1_loss(*, predicted_person: torch.Tensor, recorded: torch.Tensor, predicted_object: torch.Tensor | None = None,
                people: torch.Tensor | None = None, present: torch.Tensor | None = None,
                appearance: tuple[torch.Tensor, torch.Tensor] | None = None, config: ObjectiveConfig = ObjectiveConfig(),
                semantic: Callable[[], torch.Tensor] | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """The stage-1 loss and its terms (for the log). Terms whose inputs are absent count 0."""
    terms = {"bc": bc_loss(predicted_person, recorded)}
    total = terms["bc"]
    if predicted_object is not None and people is not None and present is not None:
        terms["cf"] = counterfactual_loss(predicted_person, predicted_object, people, present, config.margin_m)
        total = total + config.lambda_cf * terms["cf"]
    if appearance is not None:
        terms["inv"] = invariance_loss(*appearance)
        total = total + config.lambda_inv * terms["inv"]
    if semantic is not None and config.lambda_sem:
        terms["sem"] = semantic()
        total = total + config.lambda_sem * terms["sem"]
    return total, {k: float(v.detach()) for k, v in terms.items()}


def stage2_loss(predicted: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Stage 2: each frame's squared error to its `target` (the recorded path for NORMAL, the
    oracle scaled by 0.3 for SLOW_AVOID, zeros for STOP) times its `weight`, averaged over the
    frames (a frame's error is the mean over its waypoints and components)."""
    per_frame = ((predicted - target) ** 2).mean(dim=(1, 2))
    return (weight * per_frame).mean()


def fisher_diagonal(params: list[torch.Tensor], per_sample_losses: Callable[[], list[torch.Tensor]]) -> list[torch.Tensor]:
    """The diagonal empirical Fisher information F_i = E[(dL/dtheta_i)^2] over the samples
    whose losses `per_sample_losses` gives (one gradient per sample), normalized to a mean of
    1 over every parameter (see ObjectiveConfig.lambda_ewc)."""
    sums = [torch.zeros_like(p) for p in params]
    losses = per_sample_losses()
    for loss in losses:
        grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
        for s, g in zip(sums, grads):
            if g is not None:
                s += g.detach() ** 2
    n = max(1, len(losses))
    fisher = [s / n for s in sums]
    mean = torch.cat([f.flatten() for f in fisher]).mean()
    return [f / mean if mean > 0 else f for f in fisher]


def ewc_loss(params: list[torch.Tensor], anchor: list[torch.Tensor], fisher: list[torch.Tensor], lambda_ewc: float) -> torch.Tensor:
    """L_EWC = lambda / 2 * sum_i F_i (theta_i - theta*_i)^2."""
    total = sum(((f * (p - a) ** 2).sum() for p, a, f in zip(params, anchor, fisher)), torch.zeros(()))
    return 0.5 * lambda_ewc * total
