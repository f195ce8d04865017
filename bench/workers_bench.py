"""Benchmark of the embedded CPU backends: frames/s per core for a 1280x720 frame with two
relevant people and all its pairs (7 object, 4 appearance, 3 contrast, each verified), with
the time of each stage, for the detector on the whole frame only (as before issue 15) and
with its tiles (the default). The process is pinned to one core and OpenCV to one thread.

    python bench/workers_bench.py [--repeat 5] [--profile] [--batching] [--nearby]

`--profile` then prints where the default pipeline's time goes, per frame: the calls of each
model and library routine that take the most time (cProfile over the repeats). `--batching`
times the detector's views of the frame (the whole frame and its tiles) run one by one, as
the detector runs them, against one batched call of cv2.dnn, and checks both find the same.
`--nearby` times removal from nearby frames (issue 23) against the image fill alone, on vtest
frames 80, 300 and 640 with the frames 1 and 2 s before and after each: object pairs verified,
the share of their holes from real frames, how far each fill is from the scene's background
(the median of 40 frames spread over the video), and the object stage's time.

The frame is vtest.avi frame 0 (two people walking) resized to 1280x720, seen through an
assumed camera 7 m up looking 0.5 rad down, with a path that makes both relevant.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

# This checkout's workers, before any import of them (the test kit imports salsa_workers): run
# from another checkout, the bench measures that checkout's code, not the installed one's.
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "workers"))

from salsa_testkit.people import default_video, video_frames  # noqa: E402

# Identity variants take people from the test kit's vtest person bank, as in the tests.
os.environ.setdefault("SALSA_PERSON_BANK", str(default_video()))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--batching", action="store_true")
    ap.add_argument("--nearby", action="store_true")
    a = ap.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    import cv2

    cv2.setNumThreads(1)
    from salsa_workers.pipeline import build
    from salsa_workers.relevance import CameraModel

    cap = cv2.VideoCapture(str(default_video()))
    ok, frame = cap.read()
    assert ok
    frame = cv2.resize(frame, (1280, 720))
    camera = CameraModel(1280, 720, 1000.0, 1000.0, 640.0, 360.0, (0.0, 0.0, 7.0), (0.0, 0.5, 0.0), 0.0)
    wps = [[2.0 * i, 0.0, 0.0] for i in range(1, 9)]
    stages = ["detect", "segment", "object", "appearance", "contrast", "verify", "total"]
    print(f"frame: 1280x720, 2 relevant people; {a.repeat} runs on one core (median, ms):")
    print(f"  {'detector':<22}" + "".join(f"{s:>11}" for s in stages) + f"{'pairs':>8}{'frames/s':>10}")
    measured = {}
    for label, tile_px in (("whole frame only", 0), ("tiles 384 px (default)", 384)):
        gen = build({"relevance": {"max_path_distance_m": 5.0, "max_range_m": 1000.0}, "detector": {"tile_px": tile_px}})
        gen.run(frame, wps, camera, "vtest.avi", 0, 0, 1)  # warm-up (model initialisation)
        runs = []
        for i in range(a.repeat):
            r = gen.run(frame, wps, camera, "vtest.avi", 0, 0, 100 + i)
            relevant = sum(d.relevant for d in r.people)
            assert relevant == 2, [d.to_json() for d in r.people]
            runs.append((r.timings, len(r.pairs), len(r.dropped)))
        med = {s: statistics.median(t[s] for t, _, _ in runs) for s in stages}
        print(f"  {label:<22}" + "".join(f"{med[s] * 1000:11.0f}" for s in stages) + f"{runs[0][1]:>5}/14{1 / med['total']:10.2f}")
        measured[label] = med
    print("target: >= 1.0 frames/s per core (issue 26)")
    if a.profile:
        profile(gen, frame, wps, camera, a.repeat)
    if a.batching:
        batching(gen.detector, frame, a.repeat)
    if a.nearby:
        nearby()
    # For bench/paper_scale.py: a frame with pairs costs every stage, one without only detection.
    out = ROOT / "bench" / "out" / "workers_bench.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    default = measured["tiles 384 px (default)"]
    out.write_text(json.dumps({"frame_with_pairs_s": default["total"], "frame_without_s": default["detect"], "repeat": a.repeat}, indent=1))


def profile(gen, frame, wps, camera, repeat: int):
    """The routines whose own time is largest, per frame, with their calls per frame."""
    import cProfile
    import pstats

    prof = cProfile.Profile()
    prof.enable()
    for i in range(repeat):
        gen.run(frame, wps, camera, "vtest.avi", 0, 0, 100 + i)
    prof.disable()
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    rows = sorted(((tt, nc, f"{Path(fn).name}:{line}({name})") for (fn, line, name), (_, nc, tt, _, _) in stats.items()), reverse=True)
    total = sum(tt for tt, _, _ in rows)
    print(f"profile of the default pipeline, per frame ({total / repeat * 1000:.0f} ms under cProfile):")
    print(f"  {'own ms':>8}{'calls':>7}  routine")
    for tt, nc, where in rows[:12]:
        print(f"  {tt / repeat * 1000:8.0f}{nc / repeat:7.1f}  {where}")


def nearby():
    """Removal with and without the frames 1 and 2 s before and after, on real video."""
    import numpy as np

    from salsa_workers.pipeline import build
    from salsa_workers.relevance import CameraModel

    video = video_frames(default_video(), (1280, 720))
    background = np.median(np.stack(video[:: len(video) // 40][:40]), axis=0).astype(np.int16)
    camera = CameraModel(1280, 720, 1000.0, 1000.0, 640.0, 360.0, (0.0, 0.0, 7.0), (0.0, 0.5, 0.0), 0.0)
    wps = [[2.0 * i, 0.0, 0.0] for i in range(1, 9)]
    gen = build({"relevance": {"max_path_distance_m": 1e3, "max_range_m": 1e3}})
    print("removal on vtest.avi at 1280x720, one core: object pairs verified, share of the holes from nearby frames, "
          "mean distance of the fill from the background (grey levels), object stage (ms)")
    print(f"  {'frame':>5}  {'fill':<26}{'verified':>9}{'real share':>12}{'from background':>17}{'object ms':>11}")
    for k in (80, 300, 640):
        for label, near in (("image fill (before)", None), ("nearby frames, 4 (after)", [(o * 100_000_000, video[k + o]) for o in (-20, -10, 10, 20)])):
            r = gen.run(video[k], wps, camera, "vtest.avi", k, 0, 7, nearby=near)
            objects = [p for p in r.pairs + r.dropped if p.kind == "object"]
            holes = {p.hole.tobytes(): p for p in objects if p.removed is not None}
            share = np.mean([p.real_fill_share for p in holes.values()])
            dist = np.mean([np.abs(p.removed.astype(np.int16) - background)[p.hole > 0].mean() for p in holes.values()])
            print(f"  {k:>5}  {label:<26}{sum(p.verified for p in objects):>6}/{len(objects)}{share:12.2f}{dist:17.1f}{r.timings['object'] * 1000:11.0f}")


def batching(detector, frame, repeat: int):
    """The detector's 13 views of the frame one by one against one batch of 13."""
    import time

    import cv2
    import numpy as np

    from salsa_workers.models.ssdlite import INPUT_SIZE, tile_origins

    H, W = frame.shape[:2]
    t = detector.tile_px
    views = [frame] + [frame[y:y + t, x:x + t] for y in tile_origins(H, t, detector.tile_overlap) for x in tile_origins(W, t, detector.tile_overlap_x)]
    args = (1.0 / 127.5, (INPUT_SIZE, INPUT_SIZE), (127.5, 127.5, 127.5))

    def one_by_one():
        out = []
        for v in views:
            detector.net.setInput(cv2.dnn.blobFromImage(v, *args, swapRB=True, crop=False))
            out.append(detector.net.forward()[0, 0].copy())
        return out

    def batched():
        detector.net.setInput(cv2.dnn.blobFromImages(views, *args, swapRB=True, crop=False))
        rows = detector.net.forward()[0, 0]
        return [rows[rows[:, 0] == i].copy() for i in range(len(views))]

    timings: dict = {"one by one": [], "one batch": []}
    for _ in range(repeat):
        for name, f in (("one by one", one_by_one), ("one batch", batched)):
            t0 = time.perf_counter()
            found = f()
            timings[name].append(time.perf_counter() - t0)
            timings[name + " found"] = [np.sort(r[r[:, 2] >= 0.3][:, 2]) for r in found]
    same = all(len(a) == len(b) and np.allclose(a, b, atol=1e-4) for a, b in zip(timings["one by one found"], timings["one batch found"]))
    print(f"the detector's {len(views)} views of the frame, median of {repeat} (ms): "
          + ", ".join(f"{name} {statistics.median(timings[name]) * 1000:.0f}" for name in ("one by one", "one batch"))
          + f"; the same detections: {same}")


if __name__ == "__main__":
    main()
