"""`salsa export --format gnm` read by the loaders people train with, in their own code:
visualnav-transformer's `ViNT_Dataset` (GNM, ViNT, NoMaD) and OmniVLA's `GNM_Dataset`, each
built as its training script builds it, on each split file the export wrote. Checked: no bag
on both sides of the split, every sample finite, every pair's edited frame the current image
of at least one sample, and how many of those images differ, as the loader returns them, from
the recorded frame (a control pair, `contrast/original`, is the recorded frame). It also
times one sample's loading from full-size JPEGs and from upstream's 160 x 120 copies.

    git clone https://github.com/robodhruv/visualnav-transformer VNT
    git clone https://github.com/NHirose/OmniVLA OMNI
    python bench/gnm_loaders.py DATASET --visualnav VNT --omnivla OMNI [--work DIR]

Needs lmdb and transformers besides salsa_workers' own packages. Neither repository is part of
salsa: they are read from the checkouts given. OmniVLA's dataset module is loaded by its path,
with the four prismatic modules it imports; of those, the vision backbones package (timm and
weights) is replaced by the one name the module takes from it, `ImageTransform`, a type. The
language model's tokenizers are the model's, not the layout's: the check passes plain ones.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np
import torch

# Each training script's values (visualnav-transformer config/vint.yaml, nomad.yaml; OmniVLA
# config_nav/mbra_and_dataset_config.yaml), waypoint spacing 1 and end slack 0 for SCAND.
LOADER_CONFIGS = {
    "vint": {"image_size": (85, 64), "context_size": 5, "len_traj_pred": 5, "distance": (0, 20), "action": (0, 10)},
    "nomad": {"image_size": (96, 96), "context_size": 3, "len_traj_pred": 8, "distance": (0, 20), "action": (0, 20)},
    "omnivla": {"image_size": (96, 96), "context_size": 5, "len_traj_pred": 8, "distance": (0, 20), "action": (3, 20)},
}


def _module(name: str, path: Path) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec and spec.loader, path
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def vint_dataset_class(visualnav: Path):
    sys.path.insert(0, str(visualnav / "train"))
    from vint_train.data.vint_dataset import ViNT_Dataset  # type: ignore[import-not-found]

    return ViNT_Dataset


def omnivla_dataset_class(omnivla: Path):
    root = omnivla / "prismatic"
    for package in ("prismatic", "prismatic.vla", "prismatic.models", "prismatic.models.backbones", "prismatic.vla.datasets"):
        module = types.ModuleType(package)
        module.__path__ = [str(root.parent / package.replace(".", "/"))]
        sys.modules[package] = module
    _module("prismatic.vla.constants", root / "vla" / "constants.py")
    _module("prismatic.vla.action_tokenizer", root / "vla" / "action_tokenizer.py")
    prompting = root / "models" / "backbones" / "llm" / "prompting"
    for package in ("prismatic.models.backbones.llm", "prismatic.models.backbones.llm.prompting"):
        module = types.ModuleType(package)
        module.__path__ = [str(root.parent / package.replace(".", "/"))]
        sys.modules[package] = module
    base = _module("prismatic.models.backbones.llm.prompting.base_prompter", prompting / "base_prompter.py")
    sys.modules["prismatic.models.backbones.llm.prompting"].PromptBuilder = base.PromptBuilder  # type: ignore[attr-defined]
    vision = types.ModuleType("prismatic.models.backbones.vision")
    vision.ImageTransform = object  # type: ignore[attr-defined]
    sys.modules["prismatic.models.backbones.vision"] = vision
    gnm = _module("prismatic.vla.datasets.gnm_dataset", root / "vla" / "datasets" / "gnm_dataset.py")
    return gnm.GNM_Dataset, base.PurePromptBuilder


class _Tokens:
    def __init__(self, text: str):
        self.input_ids = [1] + [ord(c) % 3000 for c in text]


def build(kind: str, cls, export: Path, split: Path, prompt_builder=None):
    c = LOADER_CONFIGS[kind]
    common = dict(data_folder=str(export), data_split_folder=str(split), dataset_name="scand", image_size=c["image_size"], waypoint_spacing=1,
                  min_dist_cat=c["distance"][0], max_dist_cat=c["distance"][1], min_action_distance=c["action"][0],
                  max_action_distance=c["action"][1], negative_mining=True, len_traj_pred=c["len_traj_pred"], learn_angle=True,
                  context_size=c["context_size"], context_type="temporal", end_slack=0, goals_per_obs=1, normalize=True)
    if kind == "omnivla":
        return cls(action_tokenizer=lambda a: "".join(chr(65 + int(v) % 26) for v in np.asarray(a).ravel() * 10),
                   base_tokenizer=lambda text, add_special_tokens=True: _Tokens(text),
                   image_transform=lambda img: torch.as_tensor(np.asarray(img), dtype=torch.float32), prompt_builder_fn=prompt_builder, **common)
    return cls(goal_type="image", **common)


def finite(sample) -> bool:
    values = sample.values() if isinstance(sample, dict) else sample
    return all(torch.isfinite(v).all() for v in values if isinstance(v, torch.Tensor) and v.is_floating_point())


def check(kind: str, cls, export: Path, work: Path, index: dict, prompt_builder=None) -> dict:
    """One loader on each side of the split: its samples, and where the pairs' edited frames fall."""
    pairs = {t["name"]: t for t in index["trajectories"] if t["kind"] == "pair"}
    bag_of = {t["name"]: t["bag"] for t in index["trajectories"]}
    seen: dict[str, set[str]] = {}
    row = {"samples": 0, "finite": 0, "pairs": 0, "pairs_current": 0, "edited_loaded": 0, "controls": 0}
    for side in ("train", "test"):
        names = (export / "data_splits" / "scand" / side / "traj_names.txt").read_text().split()
        seen[side] = {bag_of[n] for n in names}
        if not names:
            continue
        # A folder per loader and side: upstream caches its index under a name that leaves out
        # len_traj_pred, so two loaders sharing one would read each other's.
        split = work / f"{kind}-{side}"
        shutil.copytree(export / "data_splits" / "scand" / side, split)
        np.random.seed(0)
        ds = build(kind, cls, export, split, prompt_builder)
        row["samples"] += len(ds)
        row["finite"] += sum(finite(ds[i]) for i in range(len(ds)))
        current = {(name, t) for name, t, _ in ds.index_to_data}
        for name in names:
            if name in pairs:
                row["pairs"] += 1
                edited = pairs[name]["edited_frame"]
                if (name, edited) in current:
                    row["pairs_current"] += 1
                    if pairs[name]["variant"] == "contrast/original":
                        row["controls"] += 1
                        continue
                    recorded = pairs[name]["frame_indices"][edited]
                    loaded = ds._load_image(name, edited)
                    # The same dataset frame from its recorded trajectory, as the loader reads it.
                    source = next((t for t in index["trajectories"] if t["kind"] == "recorded" and t["bag"] == pairs[name]["bag"]
                                   and recorded in t["frame_indices"]), None)
                    if source is None or (loaded - ds._load_image(source["name"], source["frame_indices"].index(recorded))).abs().max() > 0.05:
                        row["edited_loaded"] += 1
    row["bags_on_both_sides"] = len(seen["train"] & seen.get("test", set()))
    return row


def load_seconds(export: Path, vint_cls, samples: int = 200) -> float:
    """Seconds per sample through ViNT_Dataset, its LMDB cache built first."""
    with tempfile.TemporaryDirectory() as tmp:
        split = Path(tmp) / "split"
        shutil.copytree(export / "data_splits" / "scand" / "train", split)
        ds = build("vint", vint_cls, export, split)
        n = min(samples, len(ds))
        t0 = time.perf_counter()
        for i in range(n):
            ds[i % len(ds)]
        return (time.perf_counter() - t0) / n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--visualnav", type=Path, required=True, help="a visualnav-transformer checkout")
    ap.add_argument("--omnivla", type=Path, required=True, help="an OmniVLA checkout")
    ap.add_argument("--work", type=Path, help="where the exports go [a temporary folder]")
    ap.add_argument("--train-share", default="0.5")
    a = ap.parse_args()
    vint_cls = vint_dataset_class(a.visualnav)
    omni_cls, prompt_builder = omnivla_dataset_class(a.omnivla)
    work = a.work or Path(tempfile.mkdtemp(prefix="gnm-loaders-"))
    from salsa_workers import gnm_export

    rows = []
    for loader in ("vint", "nomad", "omnivla"):
        export = work / f"export-{loader}"
        args = [a.dataset, "--out", str(export), "--loader", loader, "--train-share", a.train_share]
        if gnm_export.main(args) not in (0,):
            return 1
        index = json.loads((export / "index.json").read_text())
        kind_cls = omni_cls if loader == "omnivla" else vint_cls
        row = check(loader, kind_cls, export, work / f"caches-{loader}", index, prompt_builder)
        row["left_out"] = len(index["left_out"])
        rows.append((loader, row))
    print(f"\n{'export --loader / loader':26} {'samples':>8} {'finite':>7} {'pairs':>6} {'edited current':>15} {'controls':>9} "
          f"{'edit seen':>10} {'left out':>9} {'bags both sides':>16}")
    for loader, r in rows:
        name = {"vint": "vint / ViNT_Dataset", "nomad": "nomad / ViNT_Dataset", "omnivla": "omnivla / GNM_Dataset"}[loader]
        print(f"{name:26} {r['samples']:>8} {r['finite']:>7} {r['pairs']:>6} {r['pairs_current']:>15} {r['controls']:>9} "
              f"{r['edited_loaded']:>10} {r['left_out']:>9} {r['bags_on_both_sides']:>16}")
    print("edit seen: the current image as the loader returns it differs from the recorded frame's by more than 0.05 somewhere")
    full, small = work / "export-full", work / "export-160x120"
    gnm_export.main([a.dataset, "--out", str(full), "--loader", "vint", "--image-size", "full", "--train-share", "1"])
    gnm_export.main([a.dataset, "--out", str(small), "--loader", "vint", "--image-size", "160x120", "--train-share", "1"])
    t_full, t_small = load_seconds(full, vint_cls), load_seconds(small, vint_cls)
    print(f"\nViNT_Dataset, one sample (6 context images and a goal): full-size JPEGs {t_full * 1e3:.1f} ms, "
          f"160x120 copies {t_small * 1e3:.1f} ms ({t_full / t_small:.1f}x)")
    ok = all(r["finite"] == r["samples"] and r["pairs_current"] == r["pairs"] and r["bags_on_both_sides"] == 0
             for _, r in rows)
    print("every check holds" if ok else "A CHECK FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
