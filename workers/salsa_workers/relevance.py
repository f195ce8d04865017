"""Which detected pedestrians bear on the robot's next moves.

A person is kept if its box is neither too small nor too large a share of the image nor cut
by the image's left, right or bottom edge, their feet are in the image (a head cut off at the
top is normal for a person close to a low robot), their ground contact is measured rather
than guessed (from the LiDAR where it sees them, else the lowest visible foot point
back-projected through a calibrated camera model), and it lies within `max_path_distance_m`
of the polyline from the robot's origin through the frame's 8 recorded waypoints and on
along the last one's heading for `path_extension_m`. Every
rejected detection keeps its reason (`_codec.RELEVANCE_REASONS`); every kept one its distance
to the path (SPEC.md, "Relevance and ground contact").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ._codec import mount_rotation

if TYPE_CHECKING:
    from ._codec import Person, PlacedObject, Verdict


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera: intrinsics in pixels; mount of the camera body (x forward along the
    optical axis, y left, z up) in base_link as translation (m) and roll, pitch, yaw (rad);
    base_link's height above the ground plane (m). The same model as salsa's robot profiles
    (`salsa config`)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    mount_xyz: tuple[float, float, float]
    mount_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_height_m: float = 0.0
    # Where the intrinsics and the mount came from (`_codec.INTRINSICS_SOURCES`,
    # `MOUNT_SOURCES`): a model given by its caller is the caller's ("config").
    intrinsics_source: str = "config"
    mount_source: str = "config"

    @classmethod
    def from_profile(cls, profile: dict) -> CameraModel:
        c = profile["camera"]
        return cls(c["width"], c["height"], c["fx"], c["fy"], c["cx"], c["cy"], tuple(c["mount"]["xyz"]),
                   tuple(c["mount"].get("rpy", (0.0, 0.0, 0.0))), profile["base_height_m"], "profile", "profile")

    @classmethod
    def from_work_item(cls, c: Mapping[str, Any]) -> CameraModel:
        """The model a work item carries (`_codec.decode_work_item(...)["camera"]`), field by
        field under the declaration's names: a field the declaration gains and this class lacks
        is a TypeError here, not a camera quietly missing it."""
        fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in c.items()}
        return cls(**fields)

    @property
    def calibrated(self) -> bool:
        """Whether its back-projection measures rather than guesses: the build's calibration
        fitted it to the LiDAR, or neither its intrinsics nor its mount are the robot
        profile's assumption (SPEC.md, "Relevance and ground contact")."""
        return self.mount_source == "fitted" or (self.intrinsics_source != "profile" and self.mount_source != "profile")

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same camera at another resolution (the image was resized)."""
        sx, sy = width / self.width, height / self.height
        return replace(self, width=width, height=height, fx=self.fx * sx, fy=self.fy * sy, cx=self.cx * sx, cy=self.cy * sy)

    def rotation(self) -> np.ndarray:
        """Camera body -> base_link rotation (ZYX: yaw, then pitch, then roll), salsa's own
        (`_codec.mount_rotation`)."""
        return np.array(mount_rotation(self.mount_rpy))

    def project(self, p_base: np.ndarray) -> tuple[float, float] | None:
        """Pixel (u, v) of a point in base_link (z from base_link), None behind the camera."""
        pc = self.rotation().T @ (np.asarray(p_base, float) - np.asarray(self.mount_xyz))
        if pc[0] <= 1e-6:
            return None
        return self.cx - self.fx * pc[1] / pc[0], self.cy - self.fy * pc[2] / pc[0]

    def ground_point(self, u: float, v: float) -> tuple[float, float] | None:
        """Where the ray through pixel (u, v) meets the ground plane, as (x, y) in base_link;
        None when the ray does not go down to the ground ahead."""
        d_cam = np.array([1.0, -(u - self.cx) / self.fx, -(v - self.cy) / self.fy])
        d = self.rotation() @ d_cam
        origin = np.asarray(self.mount_xyz, float)
        ground_z = -self.base_height_m  # the ground plane in base_link
        if d[2] >= -1e-9:
            return None
        t = (ground_z - origin[2]) / d[2]
        if t <= 0:
            return None
        p = origin + t * d
        return float(p[0]), float(p[1])


def distance_to_path(x: float, y: float, waypoints, extension_m: float = 0.0) -> float:
    """Distance from (x, y) to the polyline from the origin through the waypoints and on
    from the last one along its heading for `extension_m` (m)."""
    pts = [(0.0, 0.0)] + [(float(w[0]), float(w[1])) for w in waypoints]
    if extension_m > 0.0 and len(waypoints):
        x_last, y_last, yaw = (float(v) for v in waypoints[-1])
        pts.append((x_last + extension_m * math.cos(yaw), y_last + extension_m * math.sin(yaw)))
    best = math.inf
    for (ax, ay), (bx, by) in zip(pts, pts[1:]):
        ex, ey = bx - ax, by - ay
        L2 = ex * ex + ey * ey
        s = 0.0 if L2 == 0 else max(0.0, min(1.0, ((x - ax) * ex + (y - ay) * ey) / L2))
        best = min(best, math.hypot(x - ax - s * ex, y - ay - s * ey))
    return best


# The placements that leave a person `unplaced`: never relevant, never given an object.
UNPLACED = ("disagreement", "assumed_camera")


@dataclass(frozen=True)
class RelevanceConfig:
    min_area_ratio: float = 0.0005
    max_area_ratio: float = 0.5
    # The box bottom must be at least this many pixels above the image's bottom edge, and
    # (unless `allow_cut_off_side`) its sides this far inside the left and right edges.
    bottom_margin_px: float = 2.0
    allow_cut_off_side: bool = False
    side_margin_px: float = 2.0
    # Feet in view: a foot landmark (ankle, heel, foot tip) of at least this visibility inside
    # the image; without landmarks, the mask's lowest row at least this share of the box's
    # height above the bottom edge (people cut off at the shins still have boxes that end
    # short of the edge).
    feet_visibility: float = 0.5
    feet_margin_share: float = 0.05
    # With a calibrated camera and the LiDAR's contact, the person's pixels must reach within
    # this share of the box's height of the ground row the LiDAR gives (a stride's feet lie
    # about 0.3 m either side of the body: 3% of a walker's height at 9 m, 10% at 3 m).
    feet_gap_share: float = 0.15
    max_path_distance_m: float = 1.0
    # The recorded path covers the next 8 frames (2.7 s at 3 Hz: 3 m at walking pace); the
    # people a policy must react to early stand 8-14 m ahead, on the way the robot is going:
    # the path goes on from its last waypoint along that waypoint's heading this far.
    path_extension_m: float = 10.0
    max_range_m: float = 30.0
    # Ground contact from the frame's LiDAR points where they see the person (SPEC.md,
    # "Relevance"): points whose bearing from the camera is inside the box, linked into
    # clusters at this spacing; the nearest cluster whose extents across and along the line
    # of sight and implied height (the box's pixel height at the cluster's distance) are a
    # person's. Across: one child partly hidden to two adults abreast with their arms and
    # bags; along: a stride with its feet and swinging arms (SPEC.md says where each comes from).
    lidar_grounding: bool = True
    lidar_link_m: float = 0.3
    lidar_min_points: int = 3
    lidar_person_width_m: tuple[float, float] = (0.1, 1.6)
    lidar_person_depth_m: float = 1.2
    lidar_person_height_m: tuple[float, float] = (0.9, 2.3)
    # The LiDAR sees the near side of a body: the contact is this much farther from the
    # camera than the cluster's mean (about half a torso's depth).
    lidar_body_offset_m: float = 0.12
    # With a calibrated camera, the LiDAR's and the camera's distances may differ by at most
    # the larger of these (m, and a share of the LiDAR's distance); beyond it one of them is
    # wrong and the person is `unplaced` (SPEC.md says where the bound comes from).
    max_disagreement_m: float = 0.5
    max_disagreement_share: float = 0.35


@dataclass
class Decision:
    box: tuple[float, float, float, float]
    score: float
    relevant: bool
    reason: str | None  # one of _codec.RELEVANCE_REASONS
    ground: tuple[float, float] | None = None  # ground contact in base_link (m)
    path_distance: float | None = None
    ground_source: str | None = None  # "lidar" or "camera"
    placement: str | None = None  # how sure the ground is: one of _codec.PLACEMENTS
    lidar_distance: float | None = None  # from the camera to the LiDAR-placed person (m)
    camera_distance: float | None = None  # from the camera to the back-projected contact pixel (m)
    feet_visible: bool | None = None  # None: not looked at (rejected before segmentation)
    contact_px: tuple[float, float] | None = None  # the ground contact in the image (u, v)
    contact_source: str | None = None  # "landmarks", "mask" or "box"
    # Per pair that edits this person, each judge's verdict (`_codec.Verdict`: the variant, the
    # judge's name, its role, whether it found a person and its score).
    judged: list[Verdict] = field(default_factory=list)
    # Per object pair that replaces this person, what was drawn there (`_codec.PlacedObject`).
    objects: list[PlacedObject] = field(default_factory=list)

    def to_json(self) -> Person:
        """The person as its `salsa_msgs/Person` record: a `_codec.Person` dict, JSON-ready."""
        r4 = lambda v: None if v is None else round(v, 4)  # noqa: E731
        both = self.lidar_distance is not None and self.camera_distance is not None
        return {"box": [round(v, 2) for v in self.box], "score": round(self.score, 4), "relevant": self.relevant, "reason": self.reason,
                "ground": None if self.ground is None else [round(self.ground[0], 4), round(self.ground[1], 4)],
                "path_distance": r4(self.path_distance), "ground_source": self.ground_source, "placement": self.placement, "lidar_distance": r4(self.lidar_distance),
                "camera_distance": r4(self.camera_distance),
                "disagreement": r4(abs(self.lidar_distance - self.camera_distance)) if both else None,  # type: ignore[operator]
                "feet_visible": self.feet_visible,
                "contact_px": None if self.contact_px is None else [round(self.contact_px[0], 2), round(self.contact_px[1], 2)],
                "contact_source": self.contact_source, "judged": list(self.judged), "objects": list(self.objects)}


def single_linkage(pts: np.ndarray, link_m: float) -> list[list[int]]:
    """Clusters of points (N x 2, in range order) by single linkage: a point joins the cluster
    of any earlier point within `link_m` (so a cluster grows outward), merging those it joins.
    Indices into `pts`; merged-away clusters are left empty."""
    label = np.full(len(pts), -1)
    clusters: list[list[int]] = []
    for i in range(len(pts)):
        near = np.nonzero((label[:i] >= 0) & (np.hypot(*(pts[:i] - pts[i]).T) <= link_m))[0]
        if len(near):
            k = int(label[near].min())
            for other in sorted(set(label[near].tolist()) - {k}):
                for j in clusters[other]:
                    label[j] = k
                clusters[k].extend(clusters[other])
                clusters[other] = []
        else:
            k = len(clusters)
            clusters.append([])
        label[i] = k
        clusters[k].append(i)
    return clusters


@dataclass
class RelevanceFilter:
    camera: CameraModel
    config: RelevanceConfig = field(default_factory=RelevanceConfig)
    # Each box's wedge of each scan: grounding and the see-through check ask for the same one.
    _wedges: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def wedge(self, box, points: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The LiDAR points (N x 2, from the camera's position) whose bearing lies between
        the box's left and right edges, more than 0.3 m away, and their ranges, nearest
        first; none with grounding off."""
        if not self.config.lidar_grounding or points is None or len(points) == 0:
            return np.zeros((0, 2)), np.zeros(0)
        key = (tuple(box), id(points))
        if key not in self._wedges:
            self._wedges[key] = (points, self._wedge(box, points))
        return self._wedges[key][1]

    def _wedge(self, box, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cam = self.camera
        left, right = math.atan2(cam.cx - box[0], cam.fx), math.atan2(cam.cx - box[2], cam.fx)
        d = points - np.asarray(cam.mount_xyz[:2])[None, :]
        bearing = (np.arctan2(d[:, 1], d[:, 0]) - cam.mount_rpy[2] + math.pi) % (2 * math.pi) - math.pi
        rng = np.hypot(d[:, 0], d[:, 1])
        inside = (bearing <= left) & (bearing >= right) & (rng > 0.3)
        order = np.argsort(rng[inside], kind="stable")
        return d[inside][order], rng[inside][order]

    def sees_through(self, box, points: np.ndarray | None, camera_d: float) -> bool:
        """Whether the LiDAR contradicts a camera placement at `camera_d`: in the box's
        bearings it has returns beyond that place and none at it or in front of it, so
        nobody stands there (a person there would return, and would hide what lies behind)."""
        c = self.config
        _, dist = self.wedge(box, points)
        reach = camera_d + max(c.max_disagreement_m, c.max_disagreement_share * camera_d)
        return int((dist <= reach).sum()) < c.lidar_min_points and int((dist > reach).sum()) >= c.lidar_min_points

    def lidar_ground(self, box, points: np.ndarray | None) -> tuple[float, float] | None:
        """The ground contact of the person in `box` from LiDAR points (N x 2, base_link), or
        None when no cluster of person-like size and height lies inside the box's bearings.
        Bearings need only the camera's position and yaw, not its pitch."""
        c, cam = self.config, self.camera
        pts, dist = self.wedge(box, points)
        if len(pts) < c.lidar_min_points:
            return None
        clusters = single_linkage(pts, c.lidar_link_m)
        box_h = max(0.0, box[3] - box[1])
        candidates = []
        for members in clusters:
            if len(members) < c.lidar_min_points:
                continue
            q = pts[members]
            # Extents across and along the line of sight to the cluster's centre: a walker's
            # stride lies along it as often as across, two people abreast across it.
            sight = q.mean(axis=0) / max(float(np.hypot(*q.mean(axis=0))), 1e-6)
            along, across = q @ sight, q @ np.array([-sight[1], sight[0]])
            width, depth = float(np.ptp(across)), float(np.ptp(along))
            near_d = float(dist[members].min())
            height = box_h * near_d / cam.fy
            if (c.lidar_person_width_m[0] <= width <= c.lidar_person_width_m[1] and depth <= c.lidar_person_depth_m
                    and c.lidar_person_height_m[0] <= height <= c.lidar_person_height_m[1]):
                candidates.append((near_d, q.mean(axis=0)))
        if not candidates:
            return None
        _, centre = min(candidates, key=lambda t: t[0])
        centre = centre * (1.0 + c.lidar_body_offset_m / max(float(np.hypot(*centre)), 1e-6))
        return float(centre[0] + cam.mount_xyz[0]), float(centre[1] + cam.mount_xyz[1])

    def screen(self, box, score: float) -> Decision | None:
        """The rejections a box alone decides (before any segmentation), or None."""
        x0, y0, x1, y1 = box
        c, cam = self.config, self.camera
        ratio = max(0.0, x1 - x0) * max(0.0, y1 - y0) / (cam.width * cam.height)
        reason = None
        if ratio < c.min_area_ratio:
            reason = "area_small"
        elif ratio > c.max_area_ratio:
            reason = "area_large"
        elif y1 > cam.height - c.bottom_margin_px:
            reason = "cut_off"
        elif not c.allow_cut_off_side and (x0 < c.side_margin_px or x1 > cam.width - c.side_margin_px):
            reason = "cut_off_side"
        return None if reason is None else Decision(tuple(box), score, False, reason)

    def contact(self, box, person) -> tuple[bool, tuple[float, float], str]:
        """(feet visible, ground contact pixel, where it came from) of the person in `box`
        with the segmenter's `person` (a PersonMask, or None: the box's bottom centre). The
        pixel means nothing when the feet are not visible."""
        c, cam = self.config, self.camera
        x0, y0, x1, y1 = box
        if person is None:
            return True, ((x0 + x1) / 2.0, y1), "box"
        feet = getattr(person, "feet", None)
        h = y1 - y0
        if feet is not None:
            seen = [(u, v) for u, v, vis in feet if vis >= c.feet_visibility and 0.0 <= u < cam.width and 0.0 <= v < cam.height]
            if not seen:
                return False, ((x0 + x1) / 2.0, y1), "landmarks"
            # The landmarks mark the foot's joints, a little above the sole: the contact row
            # is the mask's lowest row just below the lowest landmark (within 8% of the
            # person's height, 4% either side of it); its column is the feet's mean.
            lu, lv = max(seen, key=lambda p: (p[1], p[0]))
            u = float(np.mean([p[0] for p in seen]))
            band = person.mask[int(lv) : int(min(cam.height, lv + 0.08 * h + 1)),
                               int(max(0, lu - 0.04 * h - 1)) : int(min(cam.width, lu + 0.04 * h + 2))]
            rows = np.nonzero(band.any(axis=1))[0]
            v = float(int(lv) + rows.max() + 1) if len(rows) else float(lv)
            return True, (u, max(float(lv), v)), "landmarks"
        ys, xs = np.nonzero(person.mask)
        if len(ys) == 0:
            return False, ((x0 + x1) / 2.0, y1), "mask"
        bottom = int(ys.max())
        # The contact's column: the mean of the mask's lowest rows (2% of the box's height).
        low = ys >= bottom - max(1.0, 0.02 * h)
        contact = (float(xs[low].mean()), float(bottom + 1))
        visible = bottom + 1 <= cam.height - c.feet_margin_share * h
        return visible, contact, "mask"

    def placement(self, lidar_d: float | None, camera_d: float | None) -> str | None:
        """How sure a ground contact at these distances from the camera is (one of
        `_codec.PLACEMENTS`; None where neither method placed the person)."""
        c, calibrated = self.config, self.camera.calibrated
        if lidar_d is not None:
            if not calibrated or camera_d is None:
                return "lidar"
            bound = max(c.max_disagreement_m, c.max_disagreement_share * lidar_d)
            return "lidar_confirmed" if abs(lidar_d - camera_d) <= bound else "disagreement"
        if camera_d is not None:
            return "camera" if calibrated else "assumed_camera"
        return None

    def feet_hidden(self, box, person, contact_px: tuple[float, float], ground: tuple[float, float]) -> bool:
        """Whether the person's pixels stop short of the ground where the LiDAR stands them:
        through a calibrated camera, the row of the LiDAR's contact lies more than
        `feet_gap_share` of the box's height below the lowest row of the mask (the contact
        pixel without one), so something in front hides the feet (plants, a bench, a car),
        whatever the pose model guesses for them. An uncalibrated camera cannot say where
        the ground's row is, and says nothing."""
        cam = self.camera
        if not cam.calibrated:
            return False
        at = cam.project(np.array([ground[0], ground[1], -cam.base_height_m]))
        if at is None:
            return False
        lowest = contact_px[1]
        mask = getattr(person, "mask", None)
        if mask is not None:
            x0, x1 = int(max(0, box[0])), int(min(mask.shape[1], box[2] + 1))
            rows = np.nonzero(mask[:, x0:x1].any(axis=1))[0]
            lowest = float(rows.max() + 1) if len(rows) else lowest
        return at[1] - lowest > self.config.feet_gap_share * max(1.0, box[3] - box[1])

    def decide(self, box, score: float, waypoints, points: np.ndarray | None = None, person=None) -> Decision:
        """Keeps or rejects one detection. `points` are the frame's LiDAR points (N x 2,
        base_link); where they see the person they give the ground contact, otherwise the
        contact pixel is back-projected through the camera model. `person` is the segmenter's
        PersonMask of the detection (its foot landmarks or its mask give the contact pixel and
        whether the feet are in view); without it, the box's bottom centre."""
        screened = self.screen(box, score)
        if screened is not None:
            return screened
        c = self.config
        feet_visible, contact_px, contact_source = self.contact(box, person)
        if not feet_visible:
            return Decision(tuple(box), score, False, "feet_not_visible", feet_visible=False, contact_source=contact_source)
        g_cam = self.camera.ground_point(*contact_px)
        g_lidar = self.lidar_ground(box, points)
        mx, my = self.camera.mount_xyz[0], self.camera.mount_xyz[1]
        source = "lidar" if g_lidar is not None else ("camera" if g_cam is not None else None)
        lidar_d = None if g_lidar is None else math.hypot(g_lidar[0] - mx, g_lidar[1] - my)
        camera_d = None if g_cam is None else math.hypot(g_cam[0] - mx, g_cam[1] - my)

        placement = self.placement(lidar_d, camera_d)
        if placement == "camera" and camera_d is not None and self.sees_through(box, points, camera_d):
            placement = "disagreement"
        feet_visible = g_lidar is None or not self.feet_hidden(box, person, contact_px, g_lidar)

        def decision(relevant: bool, reason: str | None, ground=None, path_distance=None) -> Decision:
            return Decision(tuple(box), score, relevant, reason, ground, path_distance, source, placement, lidar_d, camera_d,
                            feet_visible, contact_px, contact_source)

        g = g_lidar if g_lidar is not None else g_cam
        if not feet_visible:
            return decision(False, "feet_not_visible", g)
        if g is None:
            return decision(False, "above_horizon")
        if placement in UNPLACED:
            return decision(False, "unplaced", g)
        if math.hypot(*g) > c.max_range_m:
            return decision(False, "out_of_range", g)
        dist = distance_to_path(g[0], g[1], waypoints, c.path_extension_m)
        if dist > c.max_path_distance_m:
            return decision(False, "off_path", g, dist)
        return decision(True, None, g, dist)
