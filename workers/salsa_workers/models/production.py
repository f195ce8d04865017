"""Production backends: YOLOv8 (ultralytics), SAM2 (sam2), FLUX.1 Fill (diffusers), each
loaded from local files named in the worker config. Nothing is downloaded: a missing file is
an error that names the file and the config key.

Each adapter does the pre- and post-processing around its model (class filtering, box and
mask conversion, the crop the generative model sees and the compositing back) and keeps the
interface of the embedded backends (`detect`, `segment`, `remove` / `place_object`).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
from pathlib import Path

import cv2
import numpy as np

from .segment import GrabCutSegmenter, PersonMask, _largest_component
from .ssdlite import Detection


def _file_hash(path: Path) -> str:
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _require(path, key: str, what: str) -> Path:
    if not path:
        raise FileNotFoundError(f"config key {key} is not set: {what} loads from a local file, nothing is downloaded")
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file (config key {key}; {what})")
    return p


class YOLOv8Detector:
    """Person boxes from an ultralytics YOLOv8 model (COCO class 0)."""

    name = "yolov8"

    def __init__(self, weights: str | None = None, score_threshold: float = 0.3, imgsz: int = 640, device: str = "cpu",
                 random_init_cfg: str | None = None):
        from ultralytics import YOLO

        if random_init_cfg:
            # Tests: the architecture from its YAML with random weights (no file needed).
            self.model, self.weights_hash = YOLO(random_init_cfg), None
        else:
            p = _require(weights, "detector.weights", "YOLOv8 weights (e.g. yolov8n.pt)")
            self.model, self.weights_hash = YOLO(str(p)), _file_hash(p)
        self.score_threshold, self.imgsz, self.device = score_threshold, imgsz, device
        self.version = importlib.metadata.version("ultralytics")

    def detect_around(self, bgr: np.ndarray, box, min_score: float | None = None) -> list[Detection]:
        """YOLOv8 sees the whole frame at `imgsz` anyway: the same as `detect`."""
        return self.detect(bgr, min_score)

    def detect_quick(self, bgr: np.ndarray) -> list[Detection]:
        return self.detect(bgr)

    def detect(self, bgr: np.ndarray, min_score: float | None = None) -> list[Detection]:
        thr = self.score_threshold if min_score is None else min_score
        # ultralytics letterboxes to imgsz and runs NMS; it takes BGR numpy arrays as OpenCV gives them.
        res = self.model.predict(bgr, imgsz=self.imgsz, conf=thr, classes=[0], device=self.device, verbose=False)[0]
        h, w = bgr.shape[:2]
        xyxy = res.boxes.xyxy.cpu().numpy().astype(np.float64)
        conf = res.boxes.conf.cpu().numpy().astype(np.float64)
        cls = res.boxes.cls.cpu().numpy().astype(int)
        out = []
        for b, s, c in zip(xyxy, conf, cls):
            if c != 0 or s < thr:
                continue
            box = (float(np.clip(b[0], 0, w)), float(np.clip(b[1], 0, h)), float(np.clip(b[2], 0, w)), float(np.clip(b[3], 0, h)))
            if box[2] - box[0] >= 2 and box[3] - box[1] >= 2:
                out.append(Detection(box, float(s)))
        out.sort(key=lambda d: (-d.score, d.box))
        return out


class SAM2Segmenter:
    """Person masks from SAM2 prompted with the person's box; GrabCut when SAM2 gives nothing
    inside the box.

    `crop_context` > 0: the encoder sees a square around each person, that many times the
    box's longer side (clipped to the frame), so a pedestrian 100 px tall in a 1280x720 frame
    fills a fifth of SAM2's 1024 px input instead of a twelfth; one encoder run per person.
    0: the whole frame once, every person's mask from the same embedding."""

    name = "sam2"

    def __init__(self, checkpoint: str | None = None, model_cfg: str = "configs/sam2.1/sam2.1_hiera_t.yaml", device: str = "cpu",
                 random_init: bool = False, crop_context: float = 1.5):
        from sam2.build_sam import build_sam2
        from sam2.sam2_image_predictor import SAM2ImagePredictor

        if random_init:
            model, self.weights_hash = build_sam2(model_cfg, ckpt_path=None, device=device), None
        else:
            p = _require(checkpoint, "segmenter.checkpoint", "SAM2 checkpoint (e.g. sam2.1_hiera_tiny.pt)")
            model, self.weights_hash = build_sam2(model_cfg, ckpt_path=str(p), device=device), _file_hash(p)
        self.predictor = SAM2ImagePredictor(model)
        self.fallback = GrabCutSegmenter()
        self.crop_context = crop_context
        self.version = importlib.metadata.version("sam2") + (f"+crop{crop_context:g}" if crop_context > 0 else "")
        self._image_key: tuple | None = None

    def _set_image(self, bgr: np.ndarray):
        # The image encoder runs once per image, not once per person.
        key = (bgr.shape, hashlib.blake2b(bgr.tobytes(), digest_size=8).digest())
        if key != self._image_key:
            self.predictor.set_image(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            self._image_key = key

    def segment(self, bgr: np.ndarray, box) -> PersonMask:
        H, W = bgr.shape[:2]
        left, top, side_w, side_h = 0, 0, W, H
        if self.crop_context > 0:
            side_w = side_h = min(H, W, max(16, int(round(max(box[2] - box[0], box[3] - box[1]) * self.crop_context))))
            left = int(np.clip(round((box[0] + box[2]) / 2 - side_w / 2), 0, W - side_w))
            top = int(np.clip(round((box[1] + box[3]) / 2 - side_h / 2), 0, H - side_h))
        self._set_image(np.ascontiguousarray(bgr[top:top + side_h, left:left + side_w]))
        shifted = np.asarray([box[0] - left, box[1] - top, box[2] - left, box[3] - top], np.float32)
        masks, scores, _ = self.predictor.predict(box=shifted, multimask_output=False)
        m = np.zeros((H, W), np.uint8)
        m[top:top + side_h, left:left + side_w] = (masks[0] > 0).astype(np.uint8) * 255
        x0, y0, x1, y1 = [int(round(v)) for v in box]
        keep = np.zeros_like(m)
        keep[max(0, y0):y1, max(0, x0):x1] = 255
        m = _largest_component(m & keep)
        if (m > 0).sum() < 0.2 * max(1, (x1 - x0) * (y1 - y0)):
            return self.fallback.segment(bgr, box)
        return PersonMask(m, "sam2")


class FluxFillEditor:
    """Generative editing with FLUX.1 Fill: the region around the edit is cropped, resized to
    the model's working size (a multiple of 16), filled under the prompt, resized back and
    composited into the mask only, so pixels outside the mask stay the original's."""

    name = "flux-fill"

    def __init__(self, prompts, model_dir: str | None = None, steps: int = 28, guidance_scale: float = 30.0, size: int = 512,
                 device: str = "cpu", pipeline=None, max_sequence_length: int = 512):
        self.prompts = prompts
        if pipeline is None:
            root = _require(model_dir, "editor.model_dir", "FLUX.1 Fill (a local copy of black-forest-labs/FLUX.1-Fill-dev)")
            index = root / "model_index.json"
            if not index.exists():
                raise FileNotFoundError(f"{index}: not a diffusers model folder (config key editor.model_dir)")
            import torch
            from diffusers import FluxFillPipeline

            pipeline = FluxFillPipeline.from_pretrained(str(root), torch_dtype=torch.bfloat16 if device != "cpu" else torch.float32,
                                                        local_files_only=True).to(device)
            self.weights_hash: str | None = _file_hash(index)
        else:
            self.weights_hash = None
        # Inference only: dropout off, whatever state the components came in.
        for part in ("transformer", "vae", "text_encoder", "text_encoder_2"):
            module = getattr(pipeline, part, None)
            if module is not None:
                module.eval()
        pipeline.set_progress_bar_config(disable=True)
        self.pipe, self.steps, self.guidance_scale, self.size = pipeline, steps, guidance_scale, size
        self.max_sequence_length = max_sequence_length
        self.device = device
        self.version = importlib.metadata.version("diffusers")

    def _fill(self, bgr: np.ndarray, mask: np.ndarray, prompt: str, seed: int) -> np.ndarray:
        import torch
        from PIL import Image

        ys, xs = np.nonzero(mask)
        if len(xs) == 0:
            return bgr.copy()
        x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
        side = int(max(x1 - x0, y1 - y0) * 2.0) + 16
        cx, cy = (x0 + x1) // 2, (y0 + y1) // 2
        H, W = bgr.shape[:2]
        side = min(side, H, W)
        left = int(np.clip(cx - side // 2, 0, W - side))
        top = int(np.clip(cy - side // 2, 0, H - side))
        crop = bgr[top:top + side, left:left + side]
        cmask = mask[top:top + side, left:left + side]
        size = max(16, self.size // 16 * 16)
        image = Image.fromarray(cv2.cvtColor(cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB))
        mimage = Image.fromarray(cv2.resize(cmask, (size, size), interpolation=cv2.INTER_NEAREST))
        out = self.pipe(prompt=prompt, image=image, mask_image=mimage, height=size, width=size, num_inference_steps=self.steps,
                        guidance_scale=self.guidance_scale, max_sequence_length=self.max_sequence_length,
                        generator=torch.Generator(device="cpu").manual_seed(int(seed) & 0x7FFFFFFF)).images[0]
        filled = cv2.resize(cv2.cvtColor(np.asarray(out), cv2.COLOR_RGB2BGR), (side, side), interpolation=cv2.INTER_CUBIC)
        result = bgr.copy()
        region = result[top:top + side, left:left + side]
        sel = cmask > 0
        region[sel] = filled[sel]
        return result

    def remove(self, bgr: np.ndarray, mask: np.ndarray, seed: int, exclude: np.ndarray | None = None) -> np.ndarray:
        """`exclude` does not apply: the model draws the fill, it copies nothing."""
        return self._fill(bgr, mask, "empty pavement, nothing standing there, photorealistic", seed)

    def edit_person(self, bgr: np.ndarray, mask: np.ndarray, prompt: str, seed: int) -> np.ndarray:
        """The person under `mask` redrawn as `prompt` says (appearance variants)."""
        return self._fill(bgr, mask, prompt, seed)

    def place_object(self, bgr: np.ndarray, category: str, foot_uv, px_per_m: float, rng: np.random.Generator, jpeg_quality: int | None = None,
                     light_side: float | None = None):
        """The model draws the object into a box of its real size; it matches light, noise and
        compression itself, so `jpeg_quality` and `light_side` are not used."""
        spec = self.prompts.objects[category]
        h = max(8, int(round(spec["height_m"] * px_per_m * 1.1)))
        w = max(8, int(round(spec["width_m"] * px_per_m * 1.4)))
        u, v = foot_uv
        mask = np.zeros(bgr.shape[:2], np.uint8)
        cv2.rectangle(mask, (int(u - w / 2), int(v - h)), (int(u + w / 2), int(v + 0.05 * h)), 255, -1)
        return self._fill(bgr, mask, spec["prompt"], int(rng.integers(1 << 31))), mask, {"source": "flux-fill"}
