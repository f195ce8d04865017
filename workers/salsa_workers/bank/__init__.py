"""The person bank of identity variants, as (BGR crop, mask) pairs of real people. Three
sources, configured in `[bank]`: `folder`, RGBA cutouts with a manifest of their sources and
licences (`python -m salsa_workers.bank DATASET --out DIR` writes one from the dataset's own
people, by the bank rule, before a build); `video`, people cut from a fixed camera's video (a
median background over the video, foreground masks by difference from it, person-shaped
blobs, their shadows on the floor left out; `path`, or $SALSA_PERSON_BANK; the tests'
vtest.avi); `none`. Nothing here knows where a test's video lies.

Which of a dataset's people may join a bank is the bank rule (`rule.py`); `python -m
salsa_workers.bank` is the command line (`__main__.py`)."""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path

import cv2
import numpy as np

from ..cutouts import read_cutouts
from .rule import MIN_LOOK_DISTANCE, BankRule, candidates, look_of

ENV = "SALSA_PERSON_BANK"


def configured_video(path: str | None) -> Path | None:
    """The bank's video: the configured path, else $SALSA_PERSON_BANK, else none."""
    p = path or os.environ.get(ENV)
    return Path(p) if p else None


def _read_frames(path: Path, step: int) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise FileNotFoundError(f"cannot open the pedestrian video {path} (the [bank] path of the worker config, or $SALSA_PERSON_BANK)")
    frames, i = [], 0
    while True:
        ok, f = cap.read()
        if not ok:
            break
        if i % step == 0:
            frames.append(f)
        i += 1
    cap.release()
    if not frames:
        raise ValueError(f"{path}: no frames could be decoded")
    return frames


# A person's shadow on the ground differs from the background as much as the person does, so a
# difference mask holds a patch of floor around the feet, which a cutout pasted elsewhere
# carries with it. In the lowest SHADOW_BAND of a blob, a pixel is shadow, not person, when it is
# the background darkened (its brightness SHADOW_RATIO of the background's) with the
# background's colour (each channel's share of the brightness within SHADOW_MAX_CHROMA of it),
# and the pose segmenter does not count it as the person: grey shoes on a grey floor are the
# floor darkened too, and the pose mask keeps them.
SHADOW_BAND = 0.25
SHADOW_RATIO = (0.5, 0.95)
SHADOW_MAX_CHROMA = 0.03


def shadow_of(frame: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Where `frame` (BGR uint8) is `background` in shadow (bool)."""
    f, b = frame.astype(np.float32) + 1.0, background.astype(np.float32) + 1.0
    ratio = f.sum(axis=2) / b.sum(axis=2)
    chroma = np.abs(f / f.sum(axis=2, keepdims=True) - b / b.sum(axis=2, keepdims=True)).max(axis=2)
    return (ratio > SHADOW_RATIO[0]) & (ratio < SHADOW_RATIO[1]) & (chroma < SHADOW_MAX_CHROMA)


def without_shadow(mask: np.ndarray, crop: np.ndarray, background: np.ndarray, person: np.ndarray) -> np.ndarray:
    """`mask` (uint8 0/255, of `crop`) less its shadow on the floor (see SHADOW_BAND); `person`:
    the pose segmenter's mask of the crop (bool)."""
    h = mask.shape[0]
    shadow = shadow_of(crop, background)
    shadow[: int(round((1.0 - SHADOW_BAND) * h))] = False
    keep = cv2.dilate(person.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    out = mask.copy()
    out[shadow & ~keep] = 0
    return cv2.morphologyEx(out, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))


@functools.lru_cache(maxsize=4)
def person_bank(video: Path, count: int = 12) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """``count`` distinct people as (crop BGR uint8, mask uint8 0/255), tallest first within
    each frame, spread over the video, their shadows left out. Deterministic for a given video."""
    from ..models.segment import PoseSegmenter

    frames = _read_frames(video, step=3)
    bg = np.median(np.stack(frames[::4]), axis=0).astype(np.uint8)
    segmenter = PoseSegmenter()
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    found: list[tuple[np.ndarray, np.ndarray]] = []
    used_frames = set()
    # Walk the video in a fixed stride so people come from different moments.
    order = list(range(0, len(frames), 7)) + list(range(3, len(frames), 7))
    for fi in order:
        if len(found) >= count:
            break
        f = frames[fi]
        diff = cv2.absdiff(f, bg).astype(np.int16).sum(axis=2)
        fg = (diff > 60).astype(np.uint8) * 255
        fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, kernel)
        fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, kernel, iterations=2)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(fg)
        cands = []
        for lab in range(1, n):
            x, y, w, h, area = stats[lab]
            # A single upright person in vtest: 70-160 px tall, taller than wide, not cut
            # by the frame's edge, and filling a fair part of its box.
            if not (70 <= h <= 170 and 0.25 <= w / h <= 0.6 and area >= 0.45 * w * h):
                continue
            if x <= 1 or y <= 1 or x + w >= f.shape[1] - 1 or y + h >= f.shape[0] - 1:
                continue
            cands.append((h, x, y, w, lab))
        for h, x, y, w, lab in sorted(cands, reverse=True)[:1]:
            if fi in used_frames:
                continue
            used_frames.add(fi)
            crop = f[y : y + h, x : x + w].copy()
            mask = (labels[y : y + h, x : x + w] == lab).astype(np.uint8) * 255
            person = segmenter.segment(f, (x, y, x + w, y + h)).mask[y : y + h, x : x + w] > 0
            mask = without_shadow(mask, crop, bg[y : y + h, x : x + w], person)
            mask = cv2.erode(mask, np.ones((2, 2), np.uint8))
            found.append((crop, mask))
    if len(found) < count:
        raise ValueError(f"{video}: found only {len(found)} pedestrians, wanted {count}")
    return tuple(found)


def folder_bank(root: Path) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """The people of a bank folder: RGBA cutouts (`<name>.png`) that its `manifest.toml` lists
    as `[[person]]` entries with `file`, `source` and `licence`, in the manifest's order, as
    (crop BGR, mask 0/255). An unlisted cutout, a missing file, one without alpha or an entry
    without its source or licence is an error that names it."""
    def check(e: dict, where: str) -> None:
        if (root / e["file"]).parent.resolve() != root.resolve():
            raise ValueError(f"{where}: {e['file']!r} is not a file of the bank folder itself")

    out = []
    for _, path, where, rgba in read_cutouts(root, "person", ("file", "source", "licence"), "*.png", "bank.path", "a bank person", check):
        mask = np.where(rgba[..., 3] > 127, 255, 0).astype(np.uint8)
        if not mask.any():
            raise ValueError(f"{path}: the alpha channel is empty ({where})")
        out.append((np.ascontiguousarray(rgba[..., :3]), mask))
    if not out:
        raise ValueError(f"{root / 'manifest.toml'}: lists no person")
    return tuple(out)


def build_from_dataset(dataset: Path, out: Path, generator, count: int = 16, frames: int = 60, rule: BankRule | None = None) -> list[dict]:
    """Writes a bank folder of the dataset's own people: `frames` frames evenly spread over
    the dataset in its frame order (time), the rule's people of each, and of those, tallest
    first (ties by bag, frame, box), each that does not look like one already taken (the
    same walker in another frame), up to `count`; cut out as RGBA with their manifest. The
    same dataset and models give the same folder, so a build's pairs do not depend on when
    or where the bank was made."""
    from ..reader import open_dataset

    rule = rule or BankRule()
    view = open_dataset(dataset).frames()
    step = max(1, len(view) // max(1, frames))
    found = []
    for pos in range(0, len(view), step):
        f = view[pos]
        image = f["image"]
        image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
        for box, mask, score in candidates(generator, image, rule):
            # Only the cutout is kept, not the frame.
            ys, xs = np.nonzero(mask)
            x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
            found.append((-(box[3] - box[1]), f["bag"], f["index"], box, image[y0:y1, x0:x1].copy(), mask[y0:y1, x0:x1].copy(), score))
    found.sort(key=lambda c: c[:4])
    taken: list = []
    looks: list = []
    for c in found:
        look = look_of(c[4], c[5])
        if all(cv2.compareHist(look, other, cv2.HISTCMP_BHATTACHARYYA) >= MIN_LOOK_DISTANCE for other in looks):
            taken.append(c)
            looks.append(look)
        if len(taken) == count:
            break
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.png"):
        old.unlink()
    entries = []
    for k, (_, bag, index, box, crop, mask, score) in enumerate(taken):
        rgba = np.dstack([crop, mask])
        name = f"person-{k:03d}.png"
        cv2.imwrite(str(out / name), rgba)
        entries.append({"file": name, "source": f"{bag} frame {index}, box [{', '.join(f'{v:.1f}' for v in box)}], score {score:.3f}",
                        "licence": "that of the recording it was cut from"})
    lines = ["# The person bank of identity variants, cut from the dataset's own people by", "# python -m salsa_workers.bank (the bank rule of SPEC.md, \"Pairs\").", ""]
    for e in entries:
        lines += ["[[person]]", *(f"{k} = {json.dumps(v)}" for k, v in e.items()), ""]
    (out / "manifest.toml").write_text("\n".join(lines))
    return entries
