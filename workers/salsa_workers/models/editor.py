"""The embedded CPU editors: PatchMatch hole filling (PyPatchMatch) to take a person out, and
an object at the person's ground contact, sized by its real-world height through the camera
model: drawn by a renderer, or cut from a real photo of one (the exemplar editor). Either is
lit, shadowed, blurred, noised and compressed as the frame is at that place (`composite`)."""

from __future__ import annotations

import hashlib
import importlib.metadata
import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .. import _codec
from ..cutouts import read_cutouts
from . import scene
from .scene import Light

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

    def render(self, category: str, px_per_m: float, rng: np.random.Generator, light: Light | None = None):
        """The object as (BGR float image, alpha 0..1), bottom centre at the bottom middle, lit
        from `light`'s side with its strength and level. No noise, blur or compression yet:
        `composite` matches those to the frame."""
        light = light or Light()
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
        # A round body's cosine falloff across its width, brightest on the light's side, with
        # less ambient light the harder the light; a little darker low down.
        side = float(np.clip(light.direction[0], -1, 1))
        ambient = 1.0 - 0.6 * light.strength
        rel = np.clip(xn / np.maximum(r, 1e-3), -1, 1)
        shade = ambient + (1 - ambient) * np.cos(np.clip(rel - 0.6 * side, -1.5, 1.5) * math.pi / 2)
        shade *= 0.85 + 0.15 * t
        if shape == "box":
            lit = rel * side > -0.15
            shade = np.where(lit, 0.95, ambient + 0.1).astype(np.float32)
        colour *= shade[..., None] * light.level
        # Soft edges.
        alpha = cv2.GaussianBlur(alpha, (3, 3), 0) * inside.astype(np.float32) + cv2.GaussianBlur(alpha, (3, 3), 0) * (~inside) * 0.5
        return np.clip(colour, 0, 255), np.clip(alpha, 0, 1)


# The Gaussian blurs an object may get to match the blur around it (sigma, pixels).
BLUR_SIGMAS = (0.0, 0.5, 0.8, 1.2, 1.7, 2.4, 3.2)


def composite(bgr: np.ndarray, colour: np.ndarray, alpha: np.ndarray, foot_uv: tuple[float, float], light: Light, rng: np.random.Generator,
              jpeg_quality: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Puts an object (BGR float `colour`, `alpha` 0..1, its bottom centre at `foot_uv`) into
    the frame so that it belongs there: a soft contact shadow cast away from the light, the
    blur of its surroundings (the Gaussian whose result has their blur measure), their noise
    (white noise making up the difference in Immerkaer's estimate), and the frame's JPEG
    quality (the object's blocks compressed on the frame's 8x8 grid). Returns the image and
    the mask of every pixel it changed (0/255)."""
    h_img, w_img = bgr.shape[:2]
    oh, ow = alpha.shape
    u, v = foot_uv
    x0, y0 = int(round(u - ow / 2)), int(round(v - oh))
    # Everything happens in a window around the object and its shadow (frame coordinates
    # minus wx0, wy0); the rest of the frame is not touched.
    pad = max(8, ow // 2)
    wx0, wy0 = max(0, min(x0, int(u - ow)) - pad), max(0, y0 - pad)
    wx1, wy1 = min(w_img, max(x0 + ow, int(u + ow) + 1) + pad), min(h_img, int(v + 0.3 * ow) + 1 + pad)
    if wx1 <= wx0 or wy1 <= wy0:
        return bgr.copy(), np.zeros((h_img, w_img), np.uint8)
    # float64 throughout: OpenCV's float32 filters may round by the buffer's alignment, and
    # the same pair must get the same bytes in every worker.
    window: np.ndarray = bgr[wy0:wy1, wx0:wx1].astype(np.float64)
    # The contact shadow: darker and crisper the harder the light, offset away from it.
    side = float(np.clip(light.direction[0], -1, 1))
    shadow: np.ndarray = np.zeros(window.shape[:2], np.float64)
    centre = (int(round(u - side * 0.3 * ow)) - wx0, int(round(v)) - wy0)
    axes = (max(2, int(ow * (0.55 + 0.25 * light.strength))), max(1, int(ow * 0.14)))
    cv2.ellipse(shadow, centre, axes, 0, 0, 360, 0.15 + 0.45 * light.strength, -1)
    shadow = cv2.GaussianBlur(shadow, (0, 0), max(1.0, ow * 0.06 * (1.6 - light.strength)))
    np.multiply(window, (1 - shadow)[..., None], out=window)
    changed = shadow > 0.02
    ix0, iy0, ix1, iy1 = max(wx0, x0), max(wy0, y0), min(wx1, x0 + ow), min(wy1, y0 + oh)
    a_full = np.zeros(window.shape[:2], np.float64)
    c_full = np.zeros(window.shape, np.float64)
    if ix1 > ix0 and iy1 > iy0:
        a_full[iy0 - wy0:iy1 - wy0, ix0 - wx0:ix1 - wx0] = alpha[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0]
        c_full[iy0 - wy0:iy1 - wy0, ix0 - wx0:ix1 - wx0] = colour[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0]
    footprint = cv2.dilate((a_full > 0.02).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    around = ~footprint
    if footprint.any() and around.sum() > 64:
        scene_grey = scene.grey(np.clip(window, 0, 255).astype(np.uint8))
        target_blur, target_noise = scene.blur_effect(scene_grey, around), scene.noise_sigma(scene_grey, around)
    else:
        target_blur, target_noise = None, 0.0
    coverage = (a_full > 0).astype(np.float64)

    def put(sigma: float) -> tuple[np.ndarray, np.ndarray]:
        c: np.ndarray
        a: np.ndarray
        if sigma == 0:
            c, a = c_full, a_full
        else:
            # Blurring the colour with zeros outside the object would darken its rim: the
            # blurred colour is normalised by the blurred coverage.
            a = cv2.GaussianBlur(a_full, (0, 0), sigma)
            c = cv2.GaussianBlur(c_full, (0, 0), sigma) / np.maximum(cv2.GaussianBlur(coverage, (0, 0), sigma), 1e-3)[..., None]
        return a[..., None] * c + (1 - a[..., None]) * window, a

    def blur_at(sigma: float) -> float:
        return scene.blur_effect(scene.grey(np.clip(put(sigma)[0], 0, 255).astype(np.uint8)), footprint)

    sigma = 0.0
    if target_blur is not None:
        # The blur measure grows with sigma: a bisection over the candidates, then the nearer
        # of the two it ends between.
        lo, hi = 0, len(BLUR_SIGMAS) - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            lo, hi = (mid, hi) if blur_at(BLUR_SIGMAS[mid]) < target_blur else (lo, mid)
        sigma = min((BLUR_SIGMAS[lo], BLUR_SIGMAS[hi]), key=lambda s: (round(abs(blur_at(s) - target_blur), 6), s))
    placed, a = put(sigma)
    inside = a > 0.5
    own = scene.noise_sigma(scene.grey(np.clip(placed, 0, 255).astype(np.uint8)), inside) if inside.sum() > 16 else target_noise
    extra = math.sqrt(max(0.0, target_noise ** 2 - own ** 2))
    placed = placed + (a * rng.normal(0.0, 1.0, a.shape) * extra)[..., None]
    changed |= a > 0.02
    result = bgr.copy()
    region = result[wy0:wy1, wx0:wx1]
    region[changed] = np.clip(np.round(placed[changed]), 0, 255).astype(np.uint8)
    if jpeg_quality is not None and changed.any():
        # The frame's own blocks: a region on its 16-pixel grid (8x8 blocks, 2x2 chroma).
        ys, xs = np.nonzero(changed)
        bx0, by0 = ((xs.min() + wx0) // 16) * 16, ((ys.min() + wy0) // 16) * 16
        bx1, by1 = min(w_img, -(-(xs.max() + 1 + wx0) // 16) * 16), min(h_img, -(-(ys.max() + 1 + wy0) // 16) * 16)
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(result[by0:by1, bx0:bx1]), [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
        if decoded is not None:
            sel = np.zeros((by1 - by0, bx1 - bx0), bool)
            cy0, cx0 = max(by0, wy0), max(bx0, wx0)
            cy1, cx1 = min(by1, wy1), min(bx1, wx1)
            sel[cy0 - by0:cy1 - by0, cx0 - bx0:cx1 - bx0] = changed[cy0 - wy0:cy1 - wy0, cx0 - wx0:cx1 - wx0]
            block = result[by0:by1, bx0:bx1]
            block[sel] = decoded[sel]
    mask = np.zeros((h_img, w_img), np.uint8)
    mask[wy0:wy1, wx0:wx1][changed] = 255
    return result, mask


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

        if not mask.any():
            return bgr.copy()
        crops = [fill_source(bgr.shape, mask)]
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

    def place_object(self, bgr: np.ndarray, category: str, foot_uv: tuple[float, float], px_per_m: float, rng: np.random.Generator,
                     jpeg_quality: int | None = None, light_side: float | None = None):
        """Draws `category` standing at pixel `foot_uv`, lit (from `light_side`, see
        scene.person_side_light, when given), shadowed, blurred, noised and compressed as the
        frame is there. Returns (image, object mask 0/255, what was drawn)."""
        spec = self.prompts.objects[category]
        light = scene.estimate_light(bgr, foot_uv, spec["height_m"] * px_per_m, light_side)
        colour, alpha = self.renderer.render(category, px_per_m, rng, light)
        image, mask = composite(bgr, colour, alpha, foot_uv, light, rng, jpeg_quality)
        return image, mask, {"source": "renderer"}


def fill_source(shape: tuple[int, ...], mask: np.ndarray) -> tuple[int, int, int, int]:
    """Where the embedded PatchMatch fills `mask` (uint8) from, as (x0, y0, x1, y1): the mask's
    box grown by 1.2 times its width each side and 0.6 times its height above and below, by
    32 px at least."""
    x, y, w, h = cv2.boundingRect(mask)
    pad_x, pad_y = max(32, int(1.2 * w)), max(32, int(0.6 * h))
    return max(0, x - pad_x), max(0, y - pad_y), min(shape[1], x + w + pad_x), min(shape[0], y + h + pad_y)


@dataclass(frozen=True)
class Exemplar:
    file: str  # relative to the exemplars folder: <category>/<name>.png
    category: str
    source: str
    licence: str
    height_m: float | None  # the object's real height, when it is not its category's


# A cutout enlarged more than this many times is visibly softer than the frame around it (a
# 20 px cone drawn 75 px tall is a blur; blur matching can soften an object, never sharpen it):
# only cutouts that need at most this are drawn, and the renderer draws where none does.
MAX_EXEMPLAR_UPSCALE = 2.0

# The embedded default's object bank: real objects cut from photos whose licence allows it
# (`manifest.toml` says which, and scripts/make_object_bank.py how), shipped in the package.
SHIPPED_OBJECT_BANK = Path(__file__).resolve().parents[1] / "object_bank"


def load_exemplars(root: Path) -> dict[str, list[tuple[Exemplar, np.ndarray]]]:
    """The cutouts of `root` (`<category>/<name>.png`, RGBA) that its `manifest.toml` lists with
    their source and licence, per category, in the manifest's order. A cutout the manifest does
    not list, a listed file that is missing or has no alpha, an unknown category or an entry
    without its source or licence is an error that names the file."""
    def check(e: dict, where: str) -> None:
        if e["category"] not in CATEGORIES:
            raise ValueError(f"{where}: unknown category {e['category']!r} (known: {', '.join(CATEGORIES)})")
        if Path(e["file"]).parts[0] != e["category"] or ".." in Path(e["file"]).parts:
            raise ValueError(f"{where}: {e['file']!r} is not inside the folder of its category {e['category']!r}")

    out: dict[str, list[tuple[Exemplar, np.ndarray]]] = {}
    for e, path, where, rgba in read_cutouts(root, "exemplar", ("file", "category", "source", "licence"), "*/*.png", "editor.exemplars",
                                             "an exemplar", check):
        ys, xs = np.nonzero(rgba[..., 3] > 8)
        if len(xs) == 0:
            raise ValueError(f"{path}: the alpha channel is empty ({where})")
        rgba = rgba[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
        height = e.get("height_m")
        out.setdefault(e["category"], []).append((Exemplar(e["file"], e["category"], e["source"], e["licence"], None if height is None else float(height)), rgba))
    return out


def exemplars_digest(root: Path) -> str:
    """A digest of the manifest and every cutout it lists: pairs made from other exemplars
    get other ids."""
    h = hashlib.blake2b(digest_size=8)
    h.update((root / "manifest.toml").read_bytes())
    for png in sorted(root.glob("*/*.png")):
        h.update(png.relative_to(root).as_posix().encode() + b"\0" + png.read_bytes())
    return h.hexdigest()


class ExemplarEditor(PatchMatchEditor):
    """Removes people as PatchMatchEditor does; draws each object from a real photo of one
    (an RGBA cutout of its category, chosen at random among those that need at most
    MAX_EXEMPLAR_UPSCALE times their own height) where the category has any, else with the
    renderer. A cutout is scaled to its real height through the camera model, mirrored so
    that its lit side faces the frame's light, brought to the frame's light level, and then
    shadowed, blurred, noised and compressed as a rendered object is (`composite`)."""

    name = "exemplar"

    def __init__(self, root: str | Path, prompts: Prompts | None = None, patch_size: int = 3):
        super().__init__(prompts, patch_size)
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: no such folder (config key editor.exemplars)")
        self.exemplars = load_exemplars(self.root)
        self.version = f"{self.version}+{exemplars_digest(self.root)}"

    def place_object(self, bgr: np.ndarray, category: str, foot_uv: tuple[float, float], px_per_m: float, rng: np.random.Generator,
                     jpeg_quality: int | None = None, light_side: float | None = None):
        choices = self.exemplars.get(category)
        if not choices:
            return super().place_object(bgr, category, foot_uv, px_per_m, rng, jpeg_quality, light_side)
        def real_height(e: Exemplar) -> float:
            return e.height_m or float(self.prompts.objects[category]["height_m"])

        def drawn_height(e: Exemplar) -> int:
            return max(4, int(round(real_height(e) * px_per_m)))

        sharp = [(e, rgba) for e, rgba in choices if rgba.shape[0] * MAX_EXEMPLAR_UPSCALE >= drawn_height(e)]
        if not sharp:
            return super().place_object(bgr, category, foot_uv, px_per_m, rng, jpeg_quality, light_side)
        exemplar, rgba = sharp[int(rng.integers(len(sharp)))]
        height_m, h = real_height(exemplar), drawn_height(exemplar)
        w = max(2, int(round(rgba.shape[1] * h / rgba.shape[0])))
        scaled = cv2.resize(rgba, (w, h), interpolation=cv2.INTER_AREA if h < rgba.shape[0] else cv2.INTER_LINEAR)
        colour, alpha = scaled[..., :3].astype(np.float32), scaled[..., 3].astype(np.float32) / 255.0
        light = scene.estimate_light(bgr, foot_uv, h, light_side)
        g = scene.grey(scaled[..., :3]).astype(np.float64)
        solid = alpha > 0.5
        if solid.any():
            # Its own light: the mean brightness gradient over the cutout, like the frame's.
            lit = float(np.gradient(g, axis=1)[solid].sum())
            if lit * light.direction[0] < 0:
                colour, alpha = colour[:, ::-1].copy(), alpha[:, ::-1].copy()
            own = float(np.clip((g[solid].mean() / 128.0) ** 0.5, 0.6, 1.3))
            colour *= light.level / own
        image, mask = composite(bgr, np.clip(colour, 0, 255), alpha, foot_uv, light, rng, jpeg_quality)
        return image, mask, {"source": f"exemplar:{exemplar.file}", "height_m": height_m}
