"""Folders of RGBA cutouts with a manifest of where each comes from: the exemplar editor's
objects (models/editor.py) and the person bank (bank.py). A cutout the manifest does not
list, a listed file that is missing or has no alpha, or an entry without its source or
licence is an error that names the file."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np


def read_cutouts(root: Path, table: str, keys: tuple[str, ...], pattern: str, config_key: str, noun: str,
                 check: Callable[[dict, str], None]) -> list[tuple[dict, Path, str, np.ndarray]]:
    """The entries of `root/manifest.toml`'s `[[table]]`, in order, as (entry, path, where the
    manifest says it, RGBA pixels). Each entry needs `keys` (non-empty) and passes `check`
    (which raises for a file outside its place) before its file is read; every file under
    `root` matching `pattern` must be listed. `config_key` and `noun` name the folder and a
    cutout in the errors."""
    manifest = root / "manifest.toml"
    if not manifest.exists():
        raise FileNotFoundError(f"{manifest}: no manifest (config key {config_key} names a folder of cutouts and manifest.toml)")
    out, listed = [], set()
    for k, e in enumerate(tomllib.loads(manifest.read_text()).get(table, [])):
        where = f"{manifest} {table} {k + 1}"
        for key in keys:
            if not str(e.get(key, "")).strip():
                raise ValueError(f"{where}: `{key}` is missing (every cutout says where it comes from and under which licence)")
        check(e, where)
        path = root / e["file"]
        rgba = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if rgba is None:
            raise FileNotFoundError(f"{path}: missing or not an image ({where})")
        if rgba.ndim != 3 or rgba.shape[2] != 4:
            raise ValueError(f"{path}: no alpha channel; {noun} is an RGBA cutout ({where})")
        out.append((e, path, where, rgba))
        listed.add(path.resolve())
    for png in sorted(root.glob(pattern)):
        if png.resolve() not in listed:
            raise ValueError(f"{png}: not in {manifest} (each cutout needs its source and licence there)")
    return out
