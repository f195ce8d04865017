"""Seconds per frame, by stage, of the production pipeline (YOLOv8, SAM2, FLUX.1 Fill) on a
1280x720 frame with its 2 most prominent people: detection, segmentation of each person (on
a square crop around them, and, as the peer, the whole frame through the encoder once),
removal of each, the 7 object pairs and the 4 generative appearance variants (each a FLUX fill
of a square crop around the mask), and one FLUX fill of the whole frame as the crop's peer.

The weights are random (nothing can be downloaded): `--size full` builds each model at its
published architecture (YOLOv8x, SAM2.1 Hiera-L, FLUX.1 Fill's 12 B transformer with CLIP-L
and T5-XXL) and belongs on a GPU (`--device cuda`, bf16); `--size tiny` runs the same code
on a CPU with tiny models, which times the adapters and not the models. The timings do not
depend on the weights' values; the pixels do, and are not looked at.

    python bench/production_bench.py --size tiny --device cpu --steps 2 --fill-size 64
    python bench/production_bench.py --size full --device cuda --steps 28 --fill-size 512
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "testkit"))


def frame_and_people() -> tuple[np.ndarray, list]:
    """A vtest frame at 1280x720 and its 2 largest people, found by the embedded detector (a
    random YOLOv8 finds no real ones)."""
    from salsa_workers.models.ssdlite import SSDLiteDetector

    cap = cv2.VideoCapture(str(ROOT.parent / "shared" / "data" / "vtest.avi"))
    ok, f = cap.read()
    assert ok, "../shared/data/vtest.avi"
    f = cv2.resize(f, (1280, 720))
    dets = sorted(SSDLiteDetector(0.3).detect(f), key=lambda d: -(d.box[3] - d.box[1]))[:2]
    return f, [d.box for d in dets]


def timed(fn, repeat: int = 1):
    t = time.perf_counter()
    out = None
    for _ in range(repeat):
        out = fn()
    sync()
    return (time.perf_counter() - t) / repeat, out


def sync():
    import torch

    if torch.cuda.is_available():
        torch.cuda.synchronize()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", choices=("tiny", "full"), default="tiny")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--steps", type=int, default=2, help="FLUX denoising steps (28 in production)")
    ap.add_argument("--fill-size", type=int, default=64, help="the square FLUX works at (512 in production)")
    args = ap.parse_args()

    import torch

    from salsa_testkit.random_models import flux_fill, sam2_config, yolov8_config
    from salsa_workers.models.editor import Prompts
    from salsa_workers.models.production import FluxFillEditor, SAM2Segmenter, YOLOv8Detector

    dtype = torch.bfloat16 if args.device.startswith("cuda") else torch.float32
    img, people = frame_and_people()
    t_load = time.perf_counter()
    detector = YOLOv8Detector(random_init_cfg=yolov8_config(args.size), device=args.device)
    crop_seg = SAM2Segmenter(model_cfg=sam2_config(args.size), device=args.device, random_init=True, crop_context=1.5)
    whole_seg = SAM2Segmenter(model_cfg=sam2_config(args.size), device=args.device, random_init=True, crop_context=0)
    editor = FluxFillEditor(Prompts.load(), pipeline=flux_fill(args.size, args.device, dtype), steps=args.steps, size=args.fill_size,
                            device=args.device, max_sequence_length=32 if args.size == "tiny" else 512)
    load_s = time.perf_counter() - t_load
    print(f"{args.size} models with random weights on {args.device} ({torch.cuda.get_device_name() if args.device.startswith('cuda') else platform.processor() or 'cpu'}),"
          f" built in {load_s:.1f} s; FLUX {args.steps} steps at {args.fill_size} px; 1280x720 frame, {len(people)} people")

    rows: list[tuple[str, int, float]] = []
    detector.detect(img)  # warm-up
    s, _ = timed(lambda: detector.detect(img), 3)
    rows.append(("detect (YOLOv8, whole frame)", 1, s))
    crop_seg.segment(img, people[0])
    s, masks = timed(lambda: [crop_seg.segment(img, b).mask for b in people])
    rows.append(("segment, crop per person (SAM2)", len(people), s))
    whole_seg._image_key = None
    s, _ = timed(lambda: (setattr(whole_seg, "_image_key", None), [whole_seg.segment(img, b) for b in people]))
    rows.append(("  peer: segment, whole frame once", len(people), s))
    rng = np.random.default_rng(0)
    s, removed = timed(lambda: [editor.remove(img, cv2.dilate(m, np.ones((9, 9), np.uint8)), 1) for m in masks])
    rows.append(("remove, crop per person (FLUX)", len(people), s))
    feet = [((b[0] + b[2]) / 2, b[3]) for b in people]
    s, _ = timed(lambda: [editor.place_object(removed[k % len(people)], "traffic_cone", feet[k % len(people)], 60.0, rng) for k in range(7)])
    rows.append(("object pairs, crop (FLUX)", 7, s))
    s, _ = timed(lambda: [editor.edit_person(img, masks[0], "a pedestrian in a red jacket", k) for k in range(4)])
    rows.append(("appearance variants, crop (FLUX)", 4, s))
    whole = (720 // 16 * 16, 1280 // 16 * 16) if args.size == "full" else (args.fill_size * 9 // 16 // 16 * 16, args.fill_size)
    from PIL import Image

    pil, pmask = Image.fromarray(cv2.resize(img, whole[::-1])[..., ::-1]), Image.fromarray(cv2.resize(masks[0], whole[::-1]))
    s, _ = timed(lambda: editor.pipe(prompt="empty pavement", image=pil, mask_image=pmask, height=whole[0], width=whole[1],
                                     num_inference_steps=args.steps, guidance_scale=30.0, max_sequence_length=editor.max_sequence_length,
                                     generator=torch.Generator("cpu").manual_seed(0)))
    rows.append((f"  peer: one fill of the whole frame ({whole[1]}x{whole[0]})", 1, s))

    print(f"{'stage':48s} {'calls':>5s} {'s a frame':>10s} {'s a call':>9s}")
    total = 0.0
    for name, calls, secs in rows:
        if not name.startswith("  peer"):
            total += secs
        print(f"{name:48s} {calls:5d} {secs:10.3f} {secs / calls:9.3f}")
    print(f"{'total (crops; peers not counted)':48s} {'':5s} {total:10.3f}")
    if args.size == "tiny":
        print("tiny models on a CPU: these time the adapters' pre- and post-processing, not the production models")
    elif args.device.startswith("cuda"):
        # For bench/paper_scale.py: the production models' seconds for a frame with pairs.
        out = Path(__file__).resolve().parents[1] / "bench" / "out" / "production_bench.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        detect = next(secs for name, _, secs in rows if name.startswith("detect"))
        out.write_text(json.dumps({"frame_s": total, "detect_s": detect, "device": torch.cuda.get_device_name(), "steps": args.steps}, indent=1))


if __name__ == "__main__":
    main()
