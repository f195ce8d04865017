"""The SALSA objective's losses (issue 11), each against a value worked out by hand."""

import re

import pytest

torch = pytest.importorskip("torch")

from salsa_workers.train.losses import (  # noqa: E402
    ObjectiveConfig,
    bc_loss,
    clearance_to_people,
    counterfactual_loss,
    ewc_loss,
    fisher_diagonal,
    invariance_loss,
    stage1_loss,
    stage2_loss,
)


def straight(y: float) -> "torch.Tensor":
    """8 waypoints at x = 1..8 m, all at lateral offset y, heading 0."""
    return torch.tensor([[float(i), y, 0.0] for i in range(1, 9)])


def test_bc_is_the_mean_squared_error_over_every_component():
    recorded = torch.zeros(1, 8, 3)
    assert bc_loss(torch.ones(1, 8, 3), recorded).item() == pytest.approx(1.0)
    one_off = recorded.clone()
    one_off[0, 3, 1] = 2.0  # one of 24 numbers off by 2: 4 / 24
    assert bc_loss(one_off, recorded).item() == pytest.approx(4 / 24)


def test_clearance_is_the_least_waypoint_distance_to_a_present_person():
    traj = torch.stack([straight(0.0), straight(0.0)])
    people = torch.tensor([[[3.0, 1.0], [0.0, 0.0]], [[4.5, 2.0], [0.0, 0.0]]])
    present = torch.tensor([[True, False], [True, False]])
    # (3, 1) is 1 m from the waypoint (3, 0); (4.5, 2) is sqrt(0.25 + 4) from (4, 0) and (5, 0).
    assert clearance_to_people(traj, people, present).tolist() == pytest.approx([1.0, 4.25 ** 0.5])
    # The padding person at the origin (0.0 m from nothing, 1 m from (1, 0)) is not counted.
    assert clearance_to_people(traj, people, torch.tensor([[True, True], [False, False]])).tolist() == [1.0, float("inf")]


def test_counterfactual_hinge_asks_for_the_margin_more_room_from_the_person():
    people = torch.tensor([[[3.0, 1.0]], [[3.0, 1.0]]])
    present = torch.ones(2, 1, dtype=torch.bool)
    # Sample 1: person scene at y = 0 (1.0 m), object scene at y = 0.5 (0.5 m): 0.5 >= 0.15, no loss.
    # Sample 2: person scene at y = 0.9 (0.1 m), object scene at y = 0 (1.0 m): 0.15 - (0.1 - 1.0) = 1.05.
    person = torch.stack([straight(0.0), straight(0.9)])
    obj = torch.stack([straight(0.5), straight(0.0)])
    assert counterfactual_loss(person, obj, people, present, margin_m=0.15).item() == pytest.approx((0.0 + 1.05) / 2)
    # Exactly the margin apart: zero.
    assert counterfactual_loss(straight(0.0)[None], straight(0.15)[None], people[:1], present[:1]).item() == pytest.approx(0.0, abs=1e-6)


def test_invariance_is_the_mse_between_two_appearance_variants():
    # y differs by 0.3 at all 8 waypoints: 8 * 0.09 / 24.
    assert invariance_loss(straight(0.0)[None], straight(0.3)[None]).item() == pytest.approx(8 * 0.09 / 24)


def test_stage1_sums_the_terms_with_their_lambdas():
    config = ObjectiveConfig(lambda_cf=2.0, lambda_inv=0.5)
    recorded = straight(0.0)[None]
    person, obj = straight(0.9)[None], straight(0.0)[None]
    people, present = torch.tensor([[[3.0, 1.0]]]), torch.ones(1, 1, dtype=torch.bool)
    total, terms = stage1_loss(predicted_person=person, recorded=recorded, predicted_object=obj, people=people, present=present,
                               appearance=(straight(0.0)[None], straight(0.3)[None]), config=config)
    bc = 8 * 0.81 / 24  # y off by 0.9 at every waypoint
    cf = 0.15 - (0.1 - 1.0)
    inv = 8 * 0.09 / 24
    assert terms == pytest.approx({"bc": bc, "cf": cf, "inv": inv})
    assert total.item() == pytest.approx(bc + 2.0 * cf + 0.5 * inv)
    # The semantic hook counts only with a lambda.
    hooked, t2 = stage1_loss(predicted_person=person, recorded=recorded, config=ObjectiveConfig(lambda_sem=0.25), semantic=lambda: torch.tensor(4.0))
    assert t2 == pytest.approx({"bc": bc, "sem": 4.0}) and hooked.item() == pytest.approx(bc + 1.0)


def test_stage2_weights_each_frames_error():
    predicted = torch.zeros(2, 8, 3)
    target = torch.stack([torch.ones(8, 3), torch.zeros(8, 3)])
    # Frame 1 is off by 1 everywhere (error 1) with weight 2; frame 2 is exact with weight 1.
    assert stage2_loss(predicted, target, torch.tensor([2.0, 1.0])).item() == pytest.approx((2.0 * 1.0 + 1.0 * 0.0) / 2)


def test_reference_trainer_runs_both_stages_resumes_and_salsa_eval_scores_it(built_dataset, tmp_path):
    """Issue 11: `python -m salsa_workers.train` on a built dataset: both stages logged, a
    checkpoint that --resume carries on from (and refuses to reuse with other settings), and
    predictions that `salsa eval` scores for the held-out frames and object pairs."""
    import json
    import subprocess
    import sys

    from conftest import run_salsa

    run = tmp_path / "run"
    train = [sys.executable, "-m", "salsa_workers.train", str(built_dataset), "--out", str(run), "--stage1-epochs", "1", "--stage2-epochs", "1"]
    r = subprocess.run(train, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    (run / "stderr.txt").write_text(r.stderr)
    log = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [(m["stage"], m["epoch"]) for m in log] == [(1, 0), (2, 0)]
    assert {"bc", "cf", "total"} <= set(log[0]) and all(v >= 0 for v in log[0].values()) and log[1]["stage2"] >= 0
    # Issue 25: the same run with 1 MiB allowed for decoded images, far less than the dataset's
    # images take at the policy's size, streams them through a DataLoader worker (each decoded
    # again at each use) and learns exactly what the run that kept them all learnt.
    streamed = tmp_path / "streamed"
    r = subprocess.run([*train[:5], str(streamed), *train[6:], "--cache-mb", "1", "--loader-workers", "1", "--no-probe"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    kept = re.search(r"images: (\d+) decoded, (\d+) kept in memory \(([\d.]+) MiB of 1\)", r.stderr)
    whole = re.search(r"images: (\d+) decoded, (\d+) kept in memory \(([\d.]+) MiB", (run / "stderr.txt").read_text())
    assert kept and whole and float(kept[3]) <= 1.0 and float(whole[3]) > 10 * 1.0, (r.stderr[-500:], whole)
    assert int(kept[1]) > int(whole[1]) >= int(whole[2])  # decoded again at each use, against once
    for name in ("metrics.jsonl", "predictions.jsonl"):
        assert (streamed / name).read_bytes() == (run / name).read_bytes(), name
    # A second epoch of each stage from the checkpoint: only the new epochs run.
    more = [a if a != "1" else "2" for a in train] + ["--resume"]
    r = subprocess.run(more, capture_output=True, text=True, timeout=600)
    assert r.returncode != 0 and "another configuration" in r.stderr  # epochs are part of the configuration
    r = subprocess.run(train + ["--resume"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and "2 epochs done" in r.stderr, r.stderr[-2000:]
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 2
    predictions = [json.loads(line) for line in (run / "predictions.jsonl").read_text().splitlines()]
    frames = [p for p in predictions if "index" in p]
    pairs = [p for p in predictions if "pair_id" in p]
    assert frames and all(len(p["waypoints"]) == 8 and len(p["waypoints"][0]) == 3 for p in frames)
    out = tmp_path / "eval.json"
    r = run_salsa("eval", "--dataset", built_dataset, "--predictions", run / "predictions.jsonl", "--out", out)
    scored = json.loads(out.read_text())
    # Frames without a scan, and pairs whose people have no ground point, are not scored.
    assert 0 < scored["frames"] <= len(frames) and scored["frames"] + scored["frames_without_scan"] >= len(frames), scored
    assert scored["pairs"] <= len(pairs), scored
    assert "predictions" in r.stdout
    # The probe of the trained policy and of the network it started from.
    probe = json.loads((run / "probe.json").read_text())
    layers = ["input", "block1", "block2", "block3", "block4"]
    assert set(probe) == {"trained", "untrained"} and all(0.0 <= probe[n][k] <= 1.0 for n in probe for k in layers), probe
    # The input layer reads the images, not the network: trained or not, the same probe.
    assert probe["trained"]["input"] == probe["untrained"]["input"]

    # Issue 25: `salsa report --run` shows the run: each term per epoch as the trainer logged
    # it, the held-out metrics as `salsa eval` scored them, and the probe.
    page = tmp_path / "report"
    r = run_salsa("report", built_dataset, "--out", page, "--run", run, check=False)
    assert r.returncode in (0, 1), r.stderr  # 1: a failed dataset check, which this test is not about
    shown = json.loads((page / "report.json").read_text())["run"]
    assert [(e["stage"], e["epoch"], e["terms"]) for e in shown["epochs"]] == [
        (m["stage"], m["epoch"], {k: v for k, v in m.items() if k not in ("stage", "epoch")}) for m in log]
    held = shown["held_out"]
    assert {k: held[k] for k in ("frames", "nc_count", "pairs", "cf_acc", "diff_clearance")} == {
        k: scored[k] for k in ("frames", "nc_count", "pairs", "cf_acc", "diff_clearance")}
    assert shown["probe"] == probe
    html = (page / "index.html").read_text()
    assert "<h2>Training run</h2>" in html and html.count('class="plot loss"') == len({k for m in log for k in m} - {"stage", "epoch"})
    assert all(f'data-layer="{k}"' in html for k in layers)
    # A folder that is not a run is named in the error.
    r = run_salsa("report", built_dataset, "--out", page, "--run", tmp_path, check=False)
    assert r.returncode == 2 and "metrics.jsonl" in r.stderr and "training run" in r.stderr, r.stderr


def test_pairs_carry_their_peoples_ground_and_advantage_and_the_samplers_group_and_balance(built_dataset):
    import json
    from collections import Counter

    from conftest import run_salsa

    from salsa_workers.torch_data import AppearanceGroups, FrameDataset, PairDataset, tier_balanced_sampler

    objects = PairDataset(built_dataset, kind="object")
    sample = objects[0]
    assert sample["advantage_original"].item() == 1.0 and sample["advantage_edited"].item() == -1.0
    # The ground points are the frame's detections' whose boxes the pair edited, in the
    # pair's order of its boxes (which need not be the detections' order).
    frame = next(f for f in (json.loads(line) for line in run_salsa("inspect", "frames", built_dataset, "--json").stdout.splitlines())
                 if (f["bag"], f["index"]) == (sample["bag"], sample["frame_index"]))
    grounds = [d["ground"] for b in sample["meta"]["boxes"] for d in frame["people"] if max(abs(p - q) for p, q in zip(d["box"], b)) < 1.0]
    assert sample["people_ground"] == [g for g in grounds if g is not None] and sample["people_ground"]
    pairs = PairDataset(built_dataset)
    groups = list(AppearanceGroups(pairs))
    assert groups and all(len(g) >= 2 for g in groups)
    for g in groups:
        metas = [pairs.view.ds.handle.pair_meta(pairs.view.indices[i]) for i in g]
        assert {m["kind"] for m in metas} == {"appearance"} and len({(m["bag"], m["frame_index"]) for m in metas}) == 1
    frames = FrameDataset(built_dataset)
    tiers = [frames.ds.handle.frame_meta(b, i)["tier"] for b, i in frames.view.entries]
    drawn = Counter(tiers[i] for i in tier_balanced_sampler(frames, torch.Generator().manual_seed(0)))
    present = set(tiers)
    if len(present) > 1:
        # Rare tiers come up far more often than their share; each near an equal share.
        assert all(abs(drawn[t] / len(tiers) - 1 / len(present)) < 0.25 for t in present), (Counter(tiers), drawn)


def test_the_defaults_are_the_paper_s_lambdas():
    c = ObjectiveConfig()
    assert (c.lambda_cf, c.lambda_sem, c.lambda_inv, c.margin_m) == (1.0, 3.0, 0.3, 0.15)


def test_ewc_is_half_lambda_times_the_fisher_weighted_squared_change():
    p = [torch.tensor([1.0, 2.0]), torch.tensor([[0.5]])]
    anchor = [torch.tensor([0.0, 2.0]), torch.tensor([[0.0]])]
    fisher = [torch.tensor([2.0, 5.0]), torch.tensor([[4.0]])]
    assert ewc_loss(p, anchor, fisher, 3.0).item() == pytest.approx(0.5 * 3.0 * (2.0 * 1.0 + 0.0 + 4.0 * 0.25))


def test_the_fisher_is_the_mean_squared_gradient_normalized_and_ewc_keeps_what_safe_frames_need():
    """Two weights; the safe frames' loss depends on the first only: its Fisher is all of it,
    and under EWC a stage-2 loss pulling both weights moves the first far less."""
    torch.manual_seed(0)
    xs = [torch.tensor([1.0, 0.0]), torch.tensor([2.0, 0.0]), torch.tensor([-1.0, 0.0])]
    w = torch.tensor([0.5, 0.5], requires_grad=True)
    fisher = fisher_diagonal([w], lambda: [((x @ w) - 1.0) ** 2 for x in xs])
    grads = [2 * ((x @ w) - 1.0) * x for x in xs]
    expected = torch.stack([g.detach() ** 2 for g in grads]).mean(dim=0)
    assert torch.allclose(fisher[0], expected / expected.mean()) and fisher[0][1] == 0.0

    def stage2(with_ewc: bool) -> torch.Tensor:
        v = w.detach().clone().requires_grad_(True)
        opt = torch.optim.SGD([v], lr=0.05)
        anchor = [w.detach().clone()]
        for _ in range(200):
            opt.zero_grad()
            loss = ((v - torch.tensor([3.0, 3.0])) ** 2).sum()  # stage 2 wants both weights at 3
            if with_ewc:
                loss = loss + ewc_loss([v], anchor, fisher, 10.0)
            loss.backward()
            opt.step()
        return v.detach() - anchor[0]

    free, protected = stage2(False), stage2(True)
    assert protected[0].abs() < 0.25 * free[0].abs()  # the weight safe frames need stays
    assert protected[1] == pytest.approx(free[1].item(), rel=1e-4)  # the other is free to move


def test_the_policy_reads_the_mid_layer_and_takes_no_label_unless_conditioned():
    from salsa_workers.train.trainer import Policy

    image = torch.rand(2, 3, 96, 160)
    fused, last_only = Policy(mid_layer_fusion=True), Policy(mid_layer_fusion=False)
    assert fused(image).shape == (2, 8, 3) and last_only(image).shape == (2, 8, 3)
    assert fused.head[0].in_features == 64 + 32 and last_only.head[0].in_features == 64
    assert [f.shape[1] for f in fused.layers(image)] == [16, 32, 64, 64]
    conditioned = Policy(conditioned=True)
    assert conditioned(image, torch.ones(2)).shape == (2, 8, 3)
    with pytest.raises(ValueError, match="advantage"):
        conditioned(image)


def test_a_probe_tells_separable_scenes_apart_and_not_identical_ones():
    from salsa_workers.train.probe import probe_accuracy

    torch.manual_seed(0)
    n = 40
    train = torch.arange(n) % 2 == 0
    base = torch.randn(n, 8)
    shifted = base.clone()
    shifted[:, 3] += 8.0  # one direction tells them apart
    assert probe_accuracy(shifted, base, train) == 1.0
    assert probe_accuracy(base, base.clone(), train) == pytest.approx(0.5, abs=0.1)
    # Scenes that differ far more from frame to frame than a person from its object, and
    # held-out frames unlike the training ones as a whole: the matched pairs still tell.
    scenes = 50.0 * torch.randn(n, 8) + 200.0 * (~train).float()[:, None]
    person = scenes.clone()
    person[:, 5] += 1.0 + 0.3 * torch.randn(n)
    assert probe_accuracy(person, scenes, train) >= 0.9
    # With the labels swapped at random in each pair, there is nothing to tell.
    swap = (torch.rand(n) < 0.5)[:, None]
    assert probe_accuracy(torch.where(swap, scenes, person), torch.where(swap, person, scenes), train) == pytest.approx(0.5, abs=0.2)


def test_probe_cli_on_a_built_dataset_prints_each_layer(built_dataset, tmp_path):
    """The layer-wise probe of an untrained network: the dataset check (every layer scored on
    held-out pairs)."""
    import json
    import subprocess
    import sys

    out = tmp_path / "probe.json"
    r = subprocess.run([sys.executable, "-m", "salsa_workers.train.probe", str(built_dataset), "--json", str(out)], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    result = json.loads(out.read_text())
    layers = ["input", "block1", "block2", "block3", "block4"]
    assert all(0.0 <= result[k] <= 1.0 for k in layers) and result["held_out_pairs"] > 0 and result["pairs"] >= 4
    assert all(k in r.stdout for k in layers)


@pytest.mark.parametrize("ewc_on", ["safe", "counterfactual"])
def test_stage2_consolidates_stage1_and_logs_its_ewc_term(tmp_path, ewc_on):
    """On a small in-memory dataset: after stage 1 the trainer keeps theta* and a Fisher of
    the chosen samples (NORMAL frames, or object pairs), stage 2 logs L_EWC, and the
    checkpoint carries both for a resumed run."""
    import json

    from salsa_workers.train.trainer import Data, TensorImages, TrainConfig, Trainer

    torch.manual_seed(0)
    images = {("frame", i): torch.rand(3, 96, 160) for i in range(8)} | {("pair", i): torch.rand(2, 3, 96, 160) for i in range(6)}
    frames = {("a.bag", i): {"image": ("frame", i), "waypoints": straight(0.1 * i), "target": straight(0.0), "weight": 1.0,
                             "tier_id": 0 if i % 2 else 1} for i in range(8)}
    pairs = [{"pair_id": f"p{i}", "key": ("a.bag", i), "images": ("pair", i), "people": torch.tensor([[3.0, 0.5]])} for i in range(6)]
    data = Data(frames, pairs, [], set(), TensorImages(images))
    config = TrainConfig(stage1_epochs=1, stage2_epochs=1, batch_size=4, ewc_on=ewc_on, ewc_frames=3)
    trainer = Trainer(data, config, tmp_path)
    trainer.fit()
    assert trainer.ewc is not None and len(trainer.ewc["fisher"]) == len(list(trainer.policy.parameters()))
    assert torch.cat([f.flatten() for f in trainer.ewc["fisher"]]).mean().item() == pytest.approx(1.0, rel=1e-4)
    log = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert log[-1]["stage"] == 2 and "ewc" in log[-1]
    again = Trainer(data, config, tmp_path)
    assert again.resume() and again.ewc is not None
    assert all(torch.equal(a, b) for a, b in zip(again.ewc["anchor"], trainer.ewc["anchor"]))
    with pytest.raises(ValueError, match="ewc_on"):
        Trainer(data, TrainConfig(ewc_on="both"), tmp_path)


def test_kept_images_hold_no_file_descriptor(built_dataset):
    """Tensors from DataLoader workers arrive in shared memory, one file descriptor each for
    as long as they live: the feed keeps copies, so a cache of more images than the process may
    open files (64 here) trains."""
    import subprocess
    import sys

    script = f"""
import os, resource
resource.setrlimit(resource.RLIMIT_NOFILE, (64, resource.getrlimit(resource.RLIMIT_NOFILE)[1]))
from salsa_workers.train.trainer import ImageFeed, load
data = load({str(built_dataset)!r})
refs = [p["images"] for p in data.object_pairs] + [f["image"] for f in data.frames.values()]
feed = ImageFeed(data.images, workers=1, cache_mb=1e6)
for images in feed.steps([refs[i:i + 4] for i in range(0, len(refs), 4)]):
    pass
print(len(feed.kept), len(refs), len(os.listdir("/proc/self/fd")))
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    kept, total, fds = map(int, r.stdout.split())
    assert kept == total > 64 and fds < 32
