"""Local mode: the worker's pipeline on one image or video frame, outputs to a folder:
`frame.json` (people, decisions, reason, timings) and, per pair, `<pair_id>/original.png`,
`edited.png`, `mask.png` and `pair.json` (the layout `salsa export` writes)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2

from .models import scene
from .profiles import PROFILES
from .relevance import CameraModel


def read_input(path: str, frame: int):
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is not None:
        return img
    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        raise FileNotFoundError(f"{path}: neither an image nor a video OpenCV can read")
    cap.set(cv2.CAP_PROP_POS_FRAMES, frame)
    ok, img = cap.read()
    if not ok:
        raise ValueError(f"{path}: no frame {frame}")
    return img


def run_local(path, *, frame=0, out: Path, robot="jackal", camera_json=None, waypoints_json=None, seed=0, config=None) -> dict:
    from .pipeline import build

    img = read_input(str(path), frame)
    if camera_json:
        c = json.loads(Path(camera_json).read_text()) if Path(camera_json).exists() else json.loads(camera_json)
        camera = CameraModel(c["width"], c["height"], c["fx"], c["fy"], c["cx"], c["cy"], tuple(c["mount_xyz"]), tuple(c.get("mount_rpy", (0, 0, 0))), c["base_height_m"])
    else:
        camera = CameraModel.from_profile(PROFILES[robot])
    if (img.shape[1], img.shape[0]) != (camera.width, camera.height):
        camera = camera.scaled(img.shape[1], img.shape[0])
    waypoints = json.loads(waypoints_json) if waypoints_json else [[0.4 * i, 0.0, 0.0] for i in range(1, 9)]
    gen = build(config)
    # A JPEG photo's quality, for the objects drawn into it; video frames have none.
    quality = scene.jpeg_quality(Path(path).read_bytes()) if Path(path).suffix.lower() in (".jpg", ".jpeg") else None
    r = gen.run(img, waypoints, camera, Path(path).name, frame, 0, seed, jpeg_quality=quality)
    out.mkdir(parents=True, exist_ok=True)
    for p in r.pairs:
        d = out / p.pair_id
        d.mkdir(exist_ok=True)
        cv2.imwrite(str(d / "original.png"), img)
        cv2.imwrite(str(d / "edited.png"), p.edited)
        cv2.imwrite(str(d / "mask.png"), p.mask)
        (d / "pair.json").write_text(json.dumps({**p.meta(), "backends": gen.backends(), "source": str(path), "frame": frame}, indent=1))
    summary = {"input": str(path), "frame": frame, "reason": r.reason, "people": [d.to_json() for d in r.people],
               "pairs": [p.meta() for p in r.pairs], "dropped": [{"variant": p.variant, "reason": p.drop_reason} for p in r.dropped],
               "timings": {k: round(v, 4) for k, v in r.timings.items()}}
    (out / "frame.json").write_text(json.dumps(summary, indent=1))
    return {"out": str(out), "reason": r.reason, "pairs": len(r.pairs), "dropped": len(r.dropped)}
