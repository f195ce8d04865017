"""Removal from real background pixels (SPEC.md, "Pairs": removal from nearby frames).

SCAND is video: the robot drives and the pedestrians walk, so what a person hides in one frame
a frame a second or two away often shows. For each removal hole, each nearby frame is aligned
to the frame around the hole (ORB features outside everyone, a RANSAC homography; the ground
and a facade near the hole are close to one plane), its people are kept out (one quick look of
the detector), and a hole pixel is taken from the nearby frames only where at least two of
them agree on it: a walker that the detector missed stands somewhere else in each frame, so
the frames do not agree on them. Each aligned frame, and then the plate, is moved to meet the
frame along the hole's border (meet_the_frame). What no pair of frames sees is left to the image fill. A
walker who keeps pace with the robot, or stands still, is where they were in every frame, and
the frames agree on them: a plate pixel where the person is now that matches the frame's pixel
there shows the person, and is not used; and the pair generator does not use a plate where its
detector still finds the person (pairs.py).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from .bystanders import people_boxes

# A nearby frame's people boxes are kept out grown by this share of their size each side.
PEOPLE_GROW = 0.25
# The neighbourhood of a hole that the alignment fits: the hole's box grown by its larger
# side, at least this many pixels each way.
MIN_CONTEXT_PX = 64
# An alignment is used when RANSAC keeps at least this many feature matches...
MIN_INLIERS = 8
# ...and, warped, the nearby frame differs from the frame around the hole (4 to 24 px
# outside it, away from everyone), less its typical difference there (light that changed, which
# meet_the_frame moves; not an alignment's error), by at most this median of grey levels, and this 90th
# percentile (an edge put somewhere else: the alignment fits one plane, and a wall's edge
# against the sky is on another), over at least MIN_RING_PX pixels.
MAX_RING_ERROR = 8.0
MAX_RING_ERROR_P90 = 40.0
MIN_RING_PX = 400
# Each nearby frame is moved to meet the frame along the hole's border (meet_the_frame); one
# that sees less than this share of the border is corrected from one side only, a guess on the
# other, so a hole pixel comes from it only where no frame that sees the border all round agrees.
MIN_BORDER_SHARE = 0.75
# Two aligned frames agree on a pixel when no channel differs by more than this.
AGREE_LEVELS = 16
# A nearby frame whose grey levels over the removed person's pixels correlate with the frame's
# by more than this sees the person again (they stand still, or keep pace with the robot: the
# alignment puts them where they are now): it is not used...
MAX_PERSON_CORRELATION = 0.5
# ...at the best of the shifts up to this share of the person's height (at least 4 px) each way:
# the alignment fits the ground, and a body standing on it lands a few pixels off (measured on
# the demo bag: a walker keeping pace correlated 0.25 in place, 0.64 shifted; vtest's walkers'
# nearby frames, which see past them, at most 0.46 at any shift).
PERSON_SHIFT_SHARE = 0.08
# A removal uses a plate (Plate.serves) when it covers this share of the hole, and this share of
# the removed people's own pixels in it: a plate of the hole's margin alone (the frames see the
# background around the person, which the frame shows already, and nothing the person hides)
# leaves the image fill the person's silhouette, and the seam between the two draws their
# outline (measured: 6% of the person on the demo's walker keeping pace, whose outline it drew;
# 43% and 50% on vtest's walkers).
MIN_PLATE_SHARE = 0.2


@dataclass
class NearbyFrame:
    stamp_ns: int
    image: np.ndarray  # BGR, the frame's size
    people: np.ndarray  # uint8, 255 where the detector found a person (boxes grown)


@dataclass
class Plate:
    pixels: np.ndarray  # BGR over the frame: the nearby frames' agreed background where `covered`
    covered: np.ndarray  # uint8 0/255: the hole's pixels that two aligned nearby frames agree on
    frames_used: int  # nearby frames aligned well enough to be used

    def serves(self, hole: np.ndarray, person: np.ndarray) -> bool:
        """Whether a removal uses this plate for `hole`, whose removed people's pixels are
        `person` (uint8 masks): it covers MIN_PLATE_SHARE of the hole and of the person's pixels
        in it. A plate of a few strips adds seams and saves little: the image fill does it all."""
        mine = cv2.bitwise_and(person, hole)
        return (cv2.countNonZero(self.covered) >= MIN_PLATE_SHARE * cv2.countNonZero(hole)
                and cv2.countNonZero(cv2.bitwise_and(self.covered, mine)) >= MIN_PLATE_SHARE * cv2.countNonZero(mine))


class CleanPlates:
    """The nearby frames of one work item, decoded and looked at once, for every removal hole
    of the frame."""

    def __init__(self, image: np.ndarray, nearby: Iterable[tuple[int, np.ndarray | None]], detector, stamp_ns: int = 0):
        """`nearby`: (stamp, BGR image) of the frame's nearby frames (other sizes are skipped),
        nearest to `stamp_ns`, the frame's, first."""
        self.image = image
        self.gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        self.frames = []
        for stamp, bgr in sorted(nearby, key=lambda n: (abs(n[0] - stamp_ns), n[0])):
            if bgr is None or bgr.shape != image.shape:
                continue
            found = people_boxes(image.shape[:2], [d.box for d in detector.detect_quick(bgr)], PEOPLE_GROW)
            self.frames.append(NearbyFrame(stamp, bgr, np.zeros(image.shape[:2], np.uint8) if found is None else found))
        self._orb = cv2.ORB.create(nfeatures=3000, fastThreshold=10)
        self._features: dict[int, tuple] = {}

    def _nearby_features(self, k: int):
        if k not in self._features:
            f = self.frames[k]
            self._features[k] = self._orb.detectAndCompute(cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY), cv2.bitwise_not(f.people))
        return self._features[k]

    def plate(self, hole: np.ndarray, person: np.ndarray, others: np.ndarray | None) -> Plate:
        """The background the nearby frames agree on inside `hole`; `person`: the removed
        people's own pixels (uint8 mask); `others`: the frame's other people (uint8 mask, or
        None), kept out of the alignment."""
        H, W = hole.shape
        covered = np.zeros((H, W), np.uint8)
        pixels = self.image.copy()
        bx, by, bw, bh = cv2.boundingRect(hole)
        if bw == 0 or len(self.frames) < 2:
            return Plate(pixels, covered, 0)
        pad = max(MIN_CONTEXT_PX, bw, bh)
        x0, y0, x1, y1 = max(0, bx - pad), max(0, by - pad), min(W, bx + bw + pad), min(H, by + bh + pad)
        roi = (slice(y0, y1), slice(x0, x1))
        hole_r = hole[roi]
        others_r = np.zeros_like(hole[roi]) if others is None else others[roi]
        keep_out = cv2.bitwise_or(others_r, cv2.dilate(hole_r, np.ones((9, 9), np.uint8)))
        kp, des = self._orb.detectAndCompute(np.ascontiguousarray(self.gray[roi]), cv2.bitwise_not(keep_out))
        if des is None or len(kp) < MIN_INLIERS:
            return Plate(pixels, covered, 0)
        near_ring = cv2.dilate(hole_r, np.ones((49, 49), np.uint8))
        ring = (near_ring > 0) & (keep_out == 0)
        gray_r = self.gray[roi].astype(np.int16)
        person_r = person[roi] > 0
        border = border_ring(hole_r) & (others_r == 0)
        matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        warped, valid, all_round = [], [], []
        for k in range(len(self.frames)):
            nkp, ndes = self._nearby_features(k)
            if ndes is None or len(nkp) < MIN_INLIERS:
                continue
            pairs = matcher.knnMatch(des, ndes, k=2)
            good = [m for m, *rest in pairs if rest and m.distance < 0.8 * rest[0].distance]
            if len(good) < MIN_INLIERS:
                continue
            src = np.array([nkp[m.trainIdx].pt for m in good], np.float32)
            dst = np.array([kp[m.queryIdx].pt for m in good], np.float32)
            cv2.setRNGSeed(0)
            Hm, inl = cv2.findHomography(src, dst, cv2.RANSAC, 3.0)
            if Hm is None or int(inl.sum()) < MIN_INLIERS:
                continue
            # Nearby pixels into the frame's region: the homography already maps into the
            # region's coordinates (the frame's features were found there).
            size = (x1 - x0, y1 - y0)
            # Cubic: a bilinear warp blurs what it moves by a fraction of a pixel.
            img_w = cv2.warpPerspective(self.frames[k].image, Hm, size, flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_CONSTANT)
            inside = cv2.warpPerspective(np.full((H, W), 255, np.uint8), Hm, size, flags=cv2.INTER_NEAREST, borderValue=0)
            people_w = cv2.warpPerspective(self.frames[k].people, Hm, size, flags=cv2.INTER_NEAREST, borderValue=0)
            ok = (cv2.erode(inside, np.ones((3, 3), np.uint8)) > 0) & (people_w == 0)
            check = ring & ok
            if int(check.sum()) < MIN_RING_PX:
                continue
            gray_w = cv2.cvtColor(img_w, cv2.COLOR_BGR2GRAY)
            signed = (gray_w.astype(np.int16) - gray_r)[check]
            err = np.abs(signed - np.median(signed))
            if float(np.median(err)) > MAX_RING_ERROR or float(np.percentile(err, 90)) > MAX_RING_ERROR_P90:
                continue
            if sees_person(gray_w, gray_r, person_r & ok):
                continue
            # Each frame is moved to meet the frame on its own: frames aligned on the ground see
            # the sky, and light that changed, each a little differently, and a plate that
            # switches between them inside the hole would meet the frame with only one.
            warped.append(meet_the_frame(img_w, self.image[roi], hole_r, ok & (others_r == 0), border))
            # Around the hole too: meet_the_frame compares the plate with the frame there.
            valid.append(ok)
            all_round.append(int((border & ok).sum()) >= MIN_BORDER_SHARE * max(1, int(border.sum())))
        if len(warped) < 2:
            return Plate(pixels, covered, len(warped))
        # Frames that see the border all round first, each group nearest in time first.
        order = sorted(range(len(warped)), key=lambda k: not all_round[k])
        stack = np.stack([warped[k] for k in order]).astype(np.int16)  # K x h x w x 3
        ok = np.stack([valid[k] for k in order])
        # Per pixel, the (lower) median of the valid frames, and how many frames agree with it.
        ranked = np.sort(np.where(ok[..., None], stack, np.int16(32767)), axis=0)
        middle = np.maximum((ok.sum(axis=0) - 1) // 2, 0)
        median = np.take_along_axis(ranked, np.broadcast_to(middle[None, ..., None], (1, *middle.shape, 3)), axis=0)[0]
        close = ok & (np.abs(stack - median[None]).max(axis=3) <= AGREE_LEVELS)
        agree = close.sum(axis=0) >= 2
        # The pixel of the first frame that agrees, not a mean: a mean of frames is smoother
        # than any one of them, and a classifier tells smooth patches from the recording.
        # Where no two agree (around the hole only: such hole pixels are not used), the first
        # frame that sees the place, so that meet_the_frame finds the border all round: above
        # a walker the frames, aligned on the ground, often see the sky a little differently.
        first = np.where(agree, np.argmax(close, axis=0), np.argmax(ok, axis=0))
        value = np.take_along_axis(stack, first[None, ..., None].repeat(3, axis=-1), axis=0)[0].astype(np.uint8)
        value = meet_the_frame(value, self.image[roi], hole_r, ok.any(axis=0) & (others_r == 0), border)
        # Where the removed person is now, a nearby pixel that matches the frame's shows the
        # person again, not what they hide: a walker keeping pace stands there in every frame,
        # and the frames agree on their coat. Such pixels are left to the image fill.
        shows_person = person_r & (np.abs(value.astype(np.int16) - self.image[roi].astype(np.int16)).max(axis=2) <= AGREE_LEVELS)
        got = agree & (hole_r > 0) & ~shows_person
        got_u8 = cv2.morphologyEx(got.astype(np.uint8) * 255, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) & hole_r
        covered[roi] = got_u8
        region = pixels[roi]
        region[got_u8 > 0] = value[got_u8 > 0]
        return Plate(pixels, covered, len(warped))


def meet_the_frame(plate: np.ndarray, image: np.ndarray, hole: np.ndarray, usable: np.ndarray, border: np.ndarray | None = None) -> np.ndarray:
    """The plate moved to meet the frame along the hole's border, its own gradients kept (the
    gradient domain's answer, Poisson's with the membrane approximated): the difference
    frame - plate on the hole's border ring (border_ring), where the plate is `usable` (an
    aligned frame sees it, no other person), spread into the hole by normalised Gaussian
    convolution and added. A hole of several parts (a group's, each person apart) is met part
    by part, as Poisson's equation solves them: each part from its own ring, at a sigma of its
    own size, the correction added within BORDER_OUT_PX of it; one correction of the whole, at
    the group's size, averaged every part's ring together and left each part a step at its
    edge (vtest frame 300: 4-13 grey levels). A part, or a hole, with fewer than 8 usable
    ring pixels is left as it is. `border`: border_ring(hole), when the caller has it already."""
    ring = (border_ring(hole) if border is None else border) & usable
    count, labels, stats, _ = cv2.connectedComponentsWithStats((hole > 0).astype(np.uint8))
    if count <= 2:
        if int(ring.sum()) < 8:
            return plate
        return np.clip(plate.astype(np.float32) + _correction(plate, image, ring, hole), 0, 255).round().astype(np.uint8)
    out = plate.astype(np.float32)
    H, W = hole.shape[:2]
    reach = np.ones((2 * BORDER_OUT_PX + 1,) * 2, np.uint8)
    for k in range(1, count):
        x, y, bw, bh = (int(v) for v in stats[k, :4])
        pad = BORDER_OUT_PX + 2 * int(np.ceil(_sigma(bw, bh)))
        x0, y0, x1, y1 = max(0, x - pad), max(0, y - pad), min(W, x + bw + pad), min(H, y + bh + pad)
        part = (labels[y0:y1, x0:x1] == k).astype(np.uint8)
        near = cv2.dilate(part, reach) > 0
        part_ring = ring[y0:y1, x0:x1] & near
        if int(part_ring.sum()) < 8:
            continue
        corr = _correction(plate[y0:y1, x0:x1], image[y0:y1, x0:x1], part_ring, part)
        out[y0:y1, x0:x1][near] = plate[y0:y1, x0:x1][near].astype(np.float32) + corr[near]
    return np.clip(out, 0, 255).round().astype(np.uint8)


# A ring pixel whose difference frame - plate (grey) lies more than this many robust standard
# deviations (1.4826 median absolute deviations) from the ring's median, and RING_OUTLIER_MIN
# levels at least, is not the light that changed but something on the ring in one image only
# (a walker the quick look missed, the edge of another person's box): a mean with it pulls the
# whole correction, and frames that each pull their own way agree on less of the hole (vtest
# 300, its group met part by part: 0.45 of the hole agreed on with them, 0.54 without).
RING_OUTLIER_SIGMAS, RING_OUTLIER_MIN = 3.0, 8.0


def _sigma(width: int, height: int) -> float:
    return max(3.0, 0.15 * max(width, height))


def _correction(plate: np.ndarray, image: np.ndarray, ring: np.ndarray, hole: np.ndarray) -> np.ndarray:
    """frame - plate on `ring` (its outliers left out: RING_OUTLIER_SIGMAS), spread by
    normalised Gaussian convolution at the sigma of `hole`'s size (float32, the plate's
    shape)."""
    raw = image.astype(np.float32) - plate.astype(np.float32)
    d = raw[ring].mean(axis=1)  # the grey difference, on the ring only
    med = float(np.median(d))
    mad = float(np.median(np.abs(d - med)))
    ring = ring.copy()
    ring[ring] = np.abs(d - med) <= max(RING_OUTLIER_MIN, RING_OUTLIER_SIGMAS * 1.4826 * mad)
    diff = np.where(ring[..., None], raw, 0.0).astype(np.float32)
    _, _, bw, bh = cv2.boundingRect(hole)
    sigma = _sigma(bw, bh)
    num, den = smooth(diff, sigma), smooth(ring.astype(np.float32), sigma)
    # Far from every ring pixel the correction tends to the ring's mean difference.
    eps = 1e-3
    mean = diff[ring].mean(axis=0)
    return (num + eps * mean) / (den + eps)[..., None]


# The correction is as smooth as its Gaussian: wide ones are taken on an image this many times
# smaller than sigma, a blur of SMOOTH_LOW_SIGMA_PX there, and brought back bilinearly. The box
# of the reduction and the bilinear return widen it by under 2% (their variances add f^2/4 to
# sigma^2, f = sigma / SMOOTH_LOW_SIGMA_PX), and a wide blur at full size cost the most of a
# removal from nearby frames (a 300 px hole: sigma 45, some 0.3 s a blur on one core).
SMOOTH_LOW_SIGMA_PX = 4.0


def smooth(a: np.ndarray, sigma: float) -> np.ndarray:
    """`a` (float32, h x w or h x w x c) blurred by a Gaussian of `sigma` px, a wide one at
    reduced size (SMOOTH_LOW_SIGMA_PX)."""
    f = int(sigma // SMOOTH_LOW_SIGMA_PX)
    h, w = a.shape[:2]
    if f < 2 or min(h, w) < 4 * f:
        return cv2.GaussianBlur(a, (0, 0), sigma)
    small = cv2.resize(a, (-(-w // f), -(-h // f)), interpolation=cv2.INTER_AREA)
    return cv2.resize(cv2.GaussianBlur(small, (0, 0), sigma / f), (w, h), interpolation=cv2.INTER_LINEAR)


# The border ring: from BORDER_IN_PX + 1 to BORDER_OUT_PX px outside the hole.
BORDER_IN_PX, BORDER_OUT_PX = 4, 8


def border_ring(hole: np.ndarray) -> np.ndarray:
    """The pixels 5 to 8 px outside the hole (bool): beyond the removed person's blurred edge,
    which no nearby frame shows."""
    outer, inner = (np.ones((2 * r + 1,) * 2, np.uint8) for r in (BORDER_OUT_PX, BORDER_IN_PX))
    return (cv2.dilate(hole, outer) > 0) & (cv2.dilate(hole, inner) == 0)


def sees_person(warped_gray: np.ndarray, gray: np.ndarray, person: np.ndarray) -> bool:
    """Whether an aligned nearby frame shows the removed person again: its grey levels over the
    person's pixels, shifted by up to PERSON_SHIFT_SHARE of their height (in quarters of that),
    correlate with the frame's (Pearson) above MAX_PERSON_CORRELATION at some shift."""
    if int(person.sum()) < 100:
        return False
    ys, xs = np.nonzero(person)
    b = gray[ys, xs].astype(np.float64)
    H, W = gray.shape
    reach = max(4, int(round(PERSON_SHIFT_SHARE * (ys.max() - ys.min() + 1))))
    step = max(1, reach // 4)
    for dy in range(-reach, reach + 1, step):
        for dx in range(-reach, reach + 1, step):
            yy, xx = ys + dy, xs + dx
            inside = (yy >= 0) & (yy < H) & (xx >= 0) & (xx < W)
            if inside.sum() < 100:
                continue
            a, c = warped_gray[yy[inside], xx[inside]].astype(np.float64), b[inside]
            a, c = a - a.mean(), c - c.mean()
            denom = float(np.sqrt((a * a).sum() * (c * c).sum()))
            if denom > 0 and float((a * c).sum()) / denom > MAX_PERSON_CORRELATION:
                return True
    return False
