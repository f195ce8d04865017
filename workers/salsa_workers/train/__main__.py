"""python -m salsa_workers.train DATASET --out RUN [--resume]: the reference trainer of the
SALSA objective (stage 1 on pairs, then stage 2 on frames), on a CPU. RUN gets
checkpoint.pt, metrics.jsonl, config.json, predictions.jsonl, which `salsa eval
--dataset DATASET --predictions RUN/predictions.jsonl` scores, and probe.json: the layer-wise
probe of the trained policy and of the network it started from. `salsa report DATASET --run
RUN` shows all of it."""

from __future__ import annotations

import argparse
import json
import resource
import sys
from dataclasses import asdict
from pathlib import Path

from .losses import ObjectiveConfig
from .probe import probe
from .trainer import TrainConfig, Trainer, initial_policy, load


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m salsa_workers.train", description=__doc__)
    ap.add_argument("dataset")
    ap.add_argument("--out", required=True, help="the run's folder")
    ap.add_argument("--resume", action="store_true", help="carry on from RUN/checkpoint.pt")
    ap.add_argument("--stage1-epochs", type=int, default=TrainConfig.stage1_epochs)
    ap.add_argument("--stage2-epochs", type=int, default=TrainConfig.stage2_epochs)
    ap.add_argument("--batch-size", type=int, default=TrainConfig.batch_size)
    ap.add_argument("--lr", type=float, default=TrainConfig.learning_rate)
    ap.add_argument("--seed", type=int, default=TrainConfig.seed)
    ap.add_argument("--margin", type=float, default=ObjectiveConfig.margin_m, help="L_cf's margin m, metres")
    ap.add_argument("--lambda-cf", type=float, default=ObjectiveConfig.lambda_cf)
    ap.add_argument("--lambda-inv", type=float, default=ObjectiveConfig.lambda_inv)
    ap.add_argument("--lambda-ewc", type=float, default=ObjectiveConfig.lambda_ewc, help="stage 2's EWC weight (the Fisher has mean 1)")
    ap.add_argument("--no-ewc", action="store_true", help="stage 2 without EWC (the ablation)")
    ap.add_argument("--ewc-on", choices=["safe", "counterfactual"], default=TrainConfig.ewc_on,
                    help="the Fisher over safe frames (the paper's L_EWC) or over object pairs (its ablation B4)")
    ap.add_argument("--no-mid-layer-fusion", action="store_true", help="the head reads the last feature map only (the ablation)")
    ap.add_argument("--advantage-conditioning", action="store_true",
                    help="the paper's +1/-1 advantage input (the policy can then meet the hinge through the label)")
    ap.add_argument("--recipe", choices=["both", "bc", "stage1", "stage2"], default="both",
                    help="both stages; behaviour cloning only (stage 1's L_bc); stage 1 only; or L_bc then stage 2")
    ap.add_argument("--no-probe", action="store_true", help="write no probe.json (the layer-wise probe after training)")
    ap.add_argument("--loader-workers", type=int, default=2, help="DataLoader processes decoding images")
    ap.add_argument("--cache-mb", type=float, default=1024.0,
                    help="decoded images (at the policy's size) kept in memory up to this many MiB; the rest are decoded at each use")
    a = ap.parse_args(argv)
    recipe = {"both": (True, True, True), "bc": (True, False, False), "stage1": (True, False, True), "stage2": (True, True, False)}[a.recipe]
    objective = ObjectiveConfig(margin_m=a.margin, lambda_cf=a.lambda_cf, lambda_inv=a.lambda_inv, lambda_ewc=a.lambda_ewc)
    config = TrainConfig(objective=objective, stage1_epochs=a.stage1_epochs, stage2_epochs=a.stage2_epochs, batch_size=a.batch_size,
                         learning_rate=a.lr, seed=a.seed, stage1=recipe[0], stage2=recipe[1], counterfactual=recipe[2],
                         ewc=not a.no_ewc, ewc_on=a.ewc_on, mid_layer_fusion=not a.no_mid_layer_fusion, advantage_conditioning=a.advantage_conditioning)
    run = Path(a.out)
    if run.exists() and any(run.iterdir()) and not a.resume:
        print(f"{run} is not empty: pass --resume to carry on, or another --out", file=sys.stderr)
        return 2
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.json").write_text(json.dumps({"dataset": str(a.dataset), **asdict(config)}, indent=2, sort_keys=True) + "\n")
    print(f"loading {a.dataset}", file=sys.stderr)
    data = load(a.dataset)
    print(f"{len(data.frames)} frames ({len(data.held_out)} held out), {len(data.object_pairs)} object pairs, "
          f"{len(data.appearance_groups)} frames with appearance variants", file=sys.stderr)
    trainer = Trainer(data, config, run, workers=a.loader_workers, cache_mb=a.cache_mb)
    trainer.fit(resume=a.resume)
    print(f"predictions: {trainer.predict()}", file=sys.stderr)
    feed = trainer.feed
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    print(f"images: {feed.decoded} decoded, {len(feed.kept)} kept in memory ({feed.kept_bytes / 2**20:.1f} MiB of {a.cache_mb:g}); "
          f"this process's peak memory {peak:.0f} MiB", file=sys.stderr)
    if not a.no_probe:
        try:
            result = {"trained": probe(data, trainer.policy), "untrained": probe(data, initial_policy(config))}
        except ValueError as e:
            print(f"no probe.json: {e}", file=sys.stderr)
        else:
            (run / "probe.json").write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
            print(f"probe: {run / 'probe.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
