"""A worker that answers at once, for bench/scale_bench.py: the real zenoh worker loop, the real
worker identity and the real codec, with the models replaced by results made up from the item
alone, of the size real ones have. It measures the orchestrator, zenoh, the journal and the
assembly at a scale no model could feed on this machine.

    python -m salsa_testkit.instant_worker [--pairs-every K] [--pairs N] [--delay S] [worker options]

Results are deterministic in the item. As in the paper's dataset (3,809 frames with pairs
among some 90,000 labelled ones, about 7 object and 4 appearance pairs each), one frame in K
(default 24) gets N pairs (default 11); the others find no relevant people. Each pair's patch
is a 1280x720 frame's person at 8-14 m: a 64 x 128 px rectangle (its PNG is noise, which
compresses as badly as a real photo's pixels), and its mask; each frame names two people. A
frame with pairs asks the orchestrator for its nearby frames' bytes, as a removal does.
`--delay` waits that many seconds over each item (a test that stops a build halfway)."""

from __future__ import annotations

import json
import sys
import time
import zlib
from collections.abc import Callable

import numpy as np

PATCH_W, PATCH_H = 64, 128
KINDS = ("object",) * 7 + ("appearance",) * 4
CATEGORIES = ("trash_can", "traffic_cone", "fire_hydrant", "potted_plant", "stone_bollard", "yellow_parking_bollard", "recycling_bin")


def _pngs() -> tuple[bytes, bytes]:
    import cv2

    rng = np.random.default_rng(0)
    patch = rng.integers(0, 256, (PATCH_H, PATCH_W, 3), dtype=np.uint8)
    mask = np.zeros((PATCH_H, PATCH_W), np.uint8)
    mask[8:-8, 12:-12] = 255
    return cv2.imencode(".png", patch)[1].tobytes(), cv2.imencode(".png", mask)[1].tobytes()


def instant(worker, pairs_every: int = 24, pairs: int = 11, delay_s: float = 0.0) -> Callable[[bytes], list[bytes]]:
    """The answers of `worker` (a salsa_workers.worker.Worker), made up from each item."""
    from salsa_workers import _codec
    from salsa_workers.pairs import pair_id

    patch_png, mask_png = _pngs()
    backends = worker.generator.backends()
    backends_json = json.dumps(backends, sort_keys=True)

    def respond(payload: bytes) -> list[bytes]:
        item = _codec.decode_work_item(payload)
        if delay_s:
            time.sleep(delay_s)
        bag, index, stamp, seed = item["bag"], item["frame_index"], item["stamp_ns"], item["dataset_seed"]
        width, height = item["camera"]["width"], item["camera"]["height"]
        # Which frames have pairs: a hash of the item, not its index, so every bag gets some.
        lucky = zlib.crc32(item["item_id"].encode()) % pairs_every == 0
        x0, y0 = width // 2 - PATCH_W // 2, height // 2 - PATCH_H // 2
        box = [float(x0 + 12), float(y0 + 8), float(x0 + PATCH_W - 12), float(y0 + PATCH_H - 8)]
        people: list[_codec.Person] = [
            {"box": box, "score": 0.9, "relevant": lucky, "reason": None if lucky else "off_path", "ground": [9.5, 0.2],
             "path_distance": 0.2 if lucky else 3.1, "ground_source": "lidar", "placement": "lidar_confirmed", "lidar_distance": 9.5,
             "camera_distance": 9.6, "disagreement": 0.1, "feet_visible": True, "contact_px": [box[0] / 2 + box[2] / 2, box[3]],
             "contact_source": "mask", "judged": [], "objects": []},
            {"box": [10.0, 300.0, 40.0, 380.0], "score": 0.6, "relevant": False, "reason": "off_path", "ground": [12.0, 6.0],
             "path_distance": 5.8, "ground_source": "camera", "placement": "camera", "lidar_distance": None, "camera_distance": 12.0,
             "disagreement": None, "feet_visible": True, "contact_px": [25.0, 380.0], "contact_source": "box", "judged": [], "objects": []}]
        out: list[_codec.Pair] = []
        if lucky:
            # A real worker asks for the nearby frames of a frame it removes someone from.
            for k, n in enumerate(item["nearby"]):
                if not n["image"] and worker.fetch_nearby is not None:
                    worker.fetch_nearby(f"{item['item_id']}/{k}")
            for k in range(pairs):
                kind = KINDS[k % len(KINDS)]
                variant = f"{kind}-{k}"
                out.append({"pair_id": pair_id(bag, index, stamp, variant, backends, seed), "variant": variant, "kind": kind,
                            "category": CATEGORIES[k % len(CATEGORIES)] if kind == "object" else "",
                            "attributes": [] if kind == "object" else ["clothing"], "contrast": "", "boxes": [box], "path_distance": [0.2],
                            "saliency_person": 0.4, "saliency_edited": 0.3, "prompt_id": "", "prompt_version": "",
                            "seed": _codec.derive_seed(seed, bag, index, variant), "psnr_outside_mask": 48.0, "seam": 2.0, "real_fill_share": 0.0, "off_surface_share": 0.0, "cloned_share": 0.0, "verified": True,
                            "drop_reason": "", "patch": (x0, y0, PATCH_W, PATCH_H), "patch_png": patch_png, "mask_png": mask_png})
        status = "pairs" if lucky else "no_relevant_people"
        result: _codec.WorkResult = {"item_id": item["item_id"], "worker_id": worker.worker_id, "status": _codec.STATUS_NAMES.index(status),
                                     "reason": "" if lucky else status, "people": people, "backends_json": backends_json,
                                     "timings_json": "{}", "pairs": out}
        return [_codec.encode_work_result(result)]

    return respond


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--pairs-every", type=int, default=24)
    ap.add_argument("--pairs", type=int, default=11)
    ap.add_argument("--delay", type=float, default=0.0)
    known, rest = ap.parse_known_args(sys.argv[1:] if argv is None else argv)
    from salsa_workers.__main__ import main as worker_main

    return worker_main(["worker", *rest], respond_wrapper=lambda worker: instant(worker, known.pairs_every, known.pairs, known.delay))


if __name__ == "__main__":
    sys.exit(main())
