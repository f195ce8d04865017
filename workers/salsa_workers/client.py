"""A Python client of `salsa serve`: pairs by id or by filter and frames by key, over zenoh,
decoded by the same codec as the server (salsa_workers._codec).

    from salsa_workers.client import Client
    with Client(["tcp/127.0.0.1:7448"]) as c:
        p = c.pair("dataset", "8c5898d9808ddaba281a")      # dict: meta, frame, images as numpy
        for p in c.pairs("dataset", kind="object", limit=10):
            ...
"""

from __future__ import annotations

import json
from typing import Any

import cv2
import numpy as np

from . import _codec


class ServeError(RuntimeError):
    """An error reply of the server: what was wrong with the query."""


def _rgb(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ServeError("a reply's image does not decode")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _pair(payload: bytes, decode_images: bool) -> dict:
    b: dict[str, Any] = dict(_codec.decode_pair_bundle(payload))
    if decode_images:
        b["original_rgb"], b["edited_rgb"], b["mask"] = rebuild_pair(b["original"], b["patch_png"], b["mask_png"], b["meta"]["patch"])
    return b


def rebuild_pair(original: bytes, patch_png: bytes, mask_png: bytes, patch: dict | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A pair's scenes as SPEC.md defines them, from a bundle's bytes: the original decoded
    (RGB), the edited scene (the original with the patch pasted) and the mask on the whole
    frame. `patch` is the record's rectangle; None (a 1.x pair): the patch is the frame."""
    rgb = _rgb(original)
    patch_rgb = _rgb(patch_png)
    mask = cv2.imdecode(np.frombuffer(mask_png, np.uint8), cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise ServeError("a reply's mask does not decode")
    height, width = rgb.shape[:2]
    x, y, w, h = (patch["x"], patch["y"], patch["width"], patch["height"]) if patch else (0, 0, width, height)
    if w < 1 or h < 1 or x + w > width or y + h > height or patch_rgb.shape[:2] != (h, w) or mask.shape[:2] != (h, w):
        raise ServeError(f"a reply's patch ({w}x{h} at {x}, {y}; image {patch_rgb.shape[1]}x{patch_rgb.shape[0]}) does not fit its "
                         f"{width}x{height} frame")
    edited = rgb.copy()
    edited[y:y + h, x:x + w] = patch_rgb
    whole = np.zeros((height, width), np.uint8)
    whole[y:y + h, x:x + w] = mask
    return rgb, edited, whole


class Client:
    def __init__(self, connect: list[str], zenoh_config: str | None = None, timeout_s: float = 30.0):
        import zenoh

        conf = zenoh.Config.from_file(zenoh_config) if zenoh_config else zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        for key, value in _codec.ZENOH_SESSION_SETTINGS:
            conf.insert_json5(key, value)
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        self.session = zenoh.open(conf)
        self.timeout_s = timeout_s

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        self.session.close()

    def raw(self, selector: str):
        """(key, payload) of every reply; ServeError on an error reply."""
        import zenoh

        for r in self.session.get(selector, timeout=self.timeout_s, consolidation=zenoh.ConsolidationMode.NONE):
            if r.ok is None:
                raise ServeError(r.err.payload.to_bytes().decode(errors="replace") if r.err is not None else "an empty reply")
            yield str(r.ok.key_expr), r.ok.payload.to_bytes()

    def pair(self, dataset: str, pair_id: str, decode_images: bool = True) -> dict:
        replies = list(self.raw(f"salsa/{dataset}/pair/{pair_id}"))
        if not replies:
            raise ServeError(f"no reply for salsa/{dataset}/pair/{pair_id} (is the server reachable?)")
        return _pair(replies[0][1], decode_images)

    def pairs(self, dataset: str, decode_images: bool = True, **filters):
        """Pairs matching kind, category, attribute, tier, bag, limit, offset, as they stream in."""
        params = ";".join(f"{k}={v}" for k, v in filters.items() if v is not None)
        for _, payload in self.raw(f"salsa/{dataset}/pairs" + (f"?{params}" if params else "")):
            yield _pair(payload, decode_images)

    def frame(self, dataset: str, bag: str, index: int, decode_images: bool = True) -> dict:
        replies = list(self.raw(f"salsa/{dataset}/frame/{bag}/{index}"))
        if not replies:
            raise ServeError(f"no reply for salsa/{dataset}/frame/{bag}/{index}")
        b: dict[str, Any] = dict(_codec.decode_frame_bundle(replies[0][1]))
        if decode_images:
            b["image_rgb"] = _rgb(b["image"])
        return b
