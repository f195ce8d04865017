"""The embedded CPU editor: PatchMatch hole filling (PyPatchMatch) to take a person out, and
a renderer that draws one of the seven static objects at the person's ground contact, sized
by its real-world dimensions through the camera model and shaded to the region's light."""

from __future__ import annotations

import importlib.metadata
import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .. import _codec

# The seven categories, as dataset_schema/src/definitions.rs defines them.
CATEGORIES: tuple[str, ...] = tuple(_codec.OBJECT_CATEGORIES)


def prompts_dir() -> Path | None:
    """A prompts folder that replaces the shipped prompts: $SALSA_PROMPTS, else none."""
    env = os.environ.get("SALSA_PROMPTS")
    if not env:
        return None
    p = Path(env)
    if not (p / "objects.toml").exists():
        raise FileNotFoundError(f"{p / 'objects.toml'}: prompts not found (SALSA_PROMPTS names the prompts folder)")
    return p


@dataclass(frozen=True)
class Prompts:
    objects: dict
    objects_version: str
    appearance: dict
    appearance_version: str

    @classmethod
    def load(cls, root: Path | None = None) -> Prompts:
        """The prompts of `root` (or $SALSA_PROMPTS), else the project's prompts/ as shipped
        inside the extension module."""
        root = root or prompts_dir()
        if root is None:
            where, o_text, a_text = "prompts/objects.toml (shipped)", _codec.PROMPTS_OBJECTS_TOML, _codec.PROMPTS_APPEARANCE_TOML
        else:
            where, o_text, a_text = str(root / "objects.toml"), (root / "objects.toml").read_text(), (root / "appearance.toml").read_text()
        o = tomllib.loads(o_text)
        a = tomllib.loads(a_text)
        missing = set(CATEGORIES) - set(o["objects"])
        if missing:
            raise ValueError(f"{where}: categories missing: {sorted(missing)}")
        return cls(o["objects"], str(o["version"]), a["attributes"], str(a["version"]))


def _profile(shape: str, t: np.ndarray) -> np.ndarray:
    """Half-width (fraction of the object's half width) at height fraction t (0 bottom, 1 top)."""
    one = np.ones_like(t)
    if shape == "cone":
        return np.where(t < 0.07, 1.15, 0.12 + 0.78 * (1 - t))
    if shape == "hydrant":
        body = np.where(t < 0.08, 0.85, 0.55)
        body = np.where((t > 0.5) & (t < 0.62), 1.0, body)  # side outlets
        cap = np.where(t >= 0.78, 0.62 * np.sqrt(np.clip(1 - ((t - 0.78) / 0.22) ** 2, 0, 1)), 0)
        return np.where(t >= 0.78, cap, body)
    if shape == "plant":
        pot = 0.42 + 0.18 * t / 0.38
        leaves = np.sqrt(np.clip(1 - ((t - 0.68) / 0.33) ** 2, 0, 1))
        return np.where(t < 0.38, pot, np.maximum(leaves, np.where(t < 0.42, 0.6, 0)))
    if shape in ("bollard", "banded_bollard"):
        top = 0.86 if shape == "bollard" else 0.92
        dome = np.sqrt(np.clip(1 - ((t - top) / (1 - top)) ** 2, 0, 1))
        return np.where(t < top, one, dome)
    if shape == "box":
        return np.where(t > 0.93, 1.06, 0.96)
    return np.where(t > 0.94, 1.05, one)  # cylinder with a rim


class ObjectRenderer:
    def __init__(self, prompts: Prompts):
        self.prompts = prompts

    def render(self, category: str, px_per_m: float, rng: np.random.Generator, light: float = 1.0):
        """The object as (BGR float image, alpha 0..1), bottom centre at the bottom middle."""
        spec = self.prompts.objects[category]
        h = max(4, int(round(spec["height_m"] * px_per_m)))
        w = max(3, int(round(spec["width_m"] * px_per_m * 1.25)))  # room for outlets and rims
        half = spec["width_m"] * px_per_m / 2
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        t = 1.0 - (ys + 0.5) / h
        xn = (xs + 0.5 - w / 2) / max(half, 1e-3)
        r = _profile(spec["shape"], t)
        inside = np.abs(xn) <= r
        alpha = inside.astype(np.float32)
        base = np.array(spec["rgb"][::-1], np.float32)
        band = np.array(spec["band_rgb"][::-1], np.float32)
        colour = np.broadcast_to(base, (h, w, 3)).copy()
        shape = spec["shape"]
        if shape == "cone":
            colour[(t > 0.45) & (t < 0.6)] = band
            colour[t < 0.07] = band * 0.25
        elif shape == "banded_bollard":
            colour[((t > 0.62) & (t < 0.7)) | ((t > 0.78) & (t < 0.85))] = band
        elif shape == "plant":
            colour[t < 0.38] = band
            leaf = rng.normal(0, 22, (h, w, 1)).astype(np.float32)
            colour[t >= 0.38] = np.clip(colour[t >= 0.38] + leaf[t >= 0.38], 0, 255)
        elif shape == "box":
            colour[t > 0.93] = band
        elif shape == "cylinder":
            colour[(t > 0.94) | (t < 0.04)] = band
        elif shape == "hydrant":
            colour[(t > 0.76) & (t < 0.8)] = band
        # Light from the upper left: a cylinder's cosine falloff across the width, darker low.
        rel = np.clip(xn / np.maximum(r, 1e-3), -1, 1)
        shade = 0.62 + 0.38 * np.cos(np.clip(rel + 0.35, -1.5, 1.5) * math.pi / 2)
        shade *= 0.85 + 0.15 * t
        if shape == "box":
            shade = np.where(rel < 0.15, 0.95, 0.72)
        colour *= shade[..., None] * light
        colour += rng.normal(0, 3.0, colour.shape).astype(np.float32)
        # Soft edges.
        alpha = cv2.GaussianBlur(alpha, (3, 3), 0) * inside.astype(np.float32) + cv2.GaussianBlur(alpha, (3, 3), 0) * (~inside) * 0.5
        return np.clip(colour, 0, 255), np.clip(alpha, 0, 1)


class PatchMatchEditor:
    """Removes people with PatchMatch; places rendered objects."""

    name = "patchmatch+renderer"

    def __init__(self, prompts: Prompts | None = None, patch_size: int = 3):
        from patchmatch import patch_match  # noqa: F401  (fails early when missing)

        self.prompts = prompts or Prompts.load()
        self.renderer = ObjectRenderer(self.prompts)
        self.patch_size = patch_size
        self.version = importlib.metadata.version("PyPatchMatch")
        self.weights_hash = None

    def remove(self, bgr: np.ndarray, mask: np.ndarray, seed: int, exclude: np.ndarray | None = None) -> np.ndarray:
        """The image with the masked pixels filled from the rest of the image (a crop around
        the hole, for speed). `exclude`: pixels the fill may not copy from (other people, so
        that none of them is cloned into the hole). Pixels outside the mask are returned
        unchanged."""
        from patchmatch import patch_match

        ys, xs = np.nonzero(mask)
        if len(xs) == 0:
            return bgr.copy()
        x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
        mw, mh = x1 - x0, y1 - y0
        pad_x, pad_y = max(32, int(1.2 * mw)), max(32, int(0.6 * mh))
        crops = [(max(0, x0 - pad_x), max(0, y0 - pad_y), min(bgr.shape[1], x1 + pad_x), min(bgr.shape[0], y1 + pad_y))]
        if exclude is not None:
            crops.append((0, 0, bgr.shape[1], bgr.shape[0]))  # when the crop is mostly other people
        for cx0, cy0, cx1, cy1 in crops:
            hole = np.ascontiguousarray((mask[cy0:cy1, cx0:cx1] > 0).astype(np.uint8) * 255)
            banned = None
            if exclude is not None:
                # PatchMatch neither fills nor copies from its global mask: the hole stays out of it.
                banned = np.ascontiguousarray(((exclude[cy0:cy1, cx0:cx1] > 0) & (hole == 0)).astype(np.uint8) * 255)
                # Enough of the crop must stay a source, or PatchMatch has little to copy.
                if cv2.countNonZero(banned) > 0.6 * (banned.size - cv2.countNonZero(hole)):
                    banned = None
                    continue
            break
        crop = np.ascontiguousarray(bgr[cy0:cy1, cx0:cx1, ::-1])
        patch_match.set_random_seed(int(seed) & 0x7FFFFFFF)
        if banned is not None and banned.any():
            filled = patch_match.inpaint(crop, hole, global_mask=banned, patch_size=self.patch_size)
        else:
            filled = patch_match.inpaint(crop, hole, patch_size=self.patch_size)
        out = bgr.copy()
        region = out[cy0:cy1, cx0:cx1]
        sel = hole > 0
        region[sel] = filled[..., ::-1][sel]
        return out

    def place_object(self, bgr: np.ndarray, category: str, foot_uv: tuple[float, float], px_per_m: float, rng: np.random.Generator):
        """Draws `category` standing at pixel `foot_uv`. Returns (image, object mask 0/255)."""
        h_img, w_img = bgr.shape[:2]
        u, v = foot_uv
        # Shade to the region: the light of the pavement around the foot point.
        ry0, ry1 = int(max(0, v - 40)), int(min(h_img, v + 10))
        rx0, rx1 = int(max(0, u - 60)), int(min(w_img, u + 60))
        region = bgr[ry0:ry1, rx0:rx1]
        lum = float(cv2.cvtColor(region, cv2.COLOR_BGR2GRAY).mean()) if region.size else 128.0
        light = float(np.clip((lum / 128.0) ** 0.5, 0.6, 1.3))
        colour, alpha = self.renderer.render(category, px_per_m, rng, light)
        oh, ow = alpha.shape
        x0, y0 = int(round(u - ow / 2)), int(round(v - oh))
        out = bgr.astype(np.float32)
        # A contact shadow under the object.
        shadow = np.zeros((h_img, w_img), np.float32)
        cv2.ellipse(shadow, (int(round(u)), int(round(v))), (max(2, int(ow * 0.6)), max(1, int(ow * 0.14))), 0, 0, 360, 0.35, -1)
        shadow = cv2.GaussianBlur(shadow, (0, 0), max(1.0, ow * 0.06))
        np.multiply(out, (1 - shadow)[..., None], out=out)
        ix0, iy0, ix1, iy1 = max(0, x0), max(0, y0), min(w_img, x0 + ow), min(h_img, y0 + oh)
        mask = (shadow > 0.02).astype(np.uint8) * 255
        if ix1 > ix0 and iy1 > iy0:
            a = alpha[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0, None]
            c = colour[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0]
            out[iy0:iy1, ix0:ix1] = a * c + (1 - a) * out[iy0:iy1, ix0:ix1]
            mask[iy0:iy1, ix0:ix1] |= ((a[..., 0] > 0.02) * 255).astype(np.uint8)
        return np.clip(np.round(out), 0, 255).astype(np.uint8), mask
