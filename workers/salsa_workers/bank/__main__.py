"""python -m salsa_workers.bank DATASET --out DIR: a person bank folder cut from a dataset's own
people by the bank rule, with the workers' detector and segmenter (`salsa build` runs it for
`[bank] source = "dataset"`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from . import build_from_dataset


def main(argv: list[str] | None = None) -> int:
    import argparse
    import tomllib

    from ..pipeline import build

    ap = argparse.ArgumentParser(prog="python -m salsa_workers.bank", description="Writes a person bank folder from a dataset's own people.")
    ap.add_argument("dataset", type=Path, help="a dataset folder with frames.mcap (salsa label)")
    ap.add_argument("--out", type=Path, required=True, help="the bank folder to write (cutouts and manifest.toml)")
    ap.add_argument("--config", type=Path, help="the worker config (TOML) whose detector and segmenter to use")
    ap.add_argument("--count", type=int, default=16)
    ap.add_argument("--frames", type=int, default=60, help="frames looked at, evenly spread")
    a = ap.parse_args(argv)
    config = tomllib.loads(a.config.read_text()) if a.config else {}
    config = {**config, "bank": {"source": "none"}, "judge": {"name": "none"}, "remains": {"name": "none"}}
    entries = build_from_dataset(a.dataset, a.out, build(config), a.count, a.frames)
    print(json.dumps({"out": str(a.out), "people": len(entries)}))
    if not entries:
        print(f"{a.dataset}: no person meets the bank rule in the frames looked at", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
