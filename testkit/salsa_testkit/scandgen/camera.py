"""Camera images of the world through the profile's pinhole model: a textured ground plane,
sky, walls and obstacles, and real pedestrians from the person bank drawn at their place and
scale. Painter's order, far to near."""

from __future__ import annotations

import math

import cv2
import numpy as np

from .world import World

TEXTURE_RES = 0.04  # m per texture pixel


def mount_rotation(rpy) -> np.ndarray:
    """Camera body -> base_link rotation of a mount's roll, pitch, yaw (ZYX), as the robot
    profiles define it (a positive pitch turns the optical axis down)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


class Camera:
    """``mount`` (``{"xyz", "rpy"}``), when given, is where the camera really is on the robot,
    which may differ from the profile's assumed mount (the images are rendered from it)."""

    def __init__(self, profile: dict, world: World, seconds: float, bank, seed: int = 0, mount: dict | None = None):
        cam = profile["camera"]
        self.w, self.h = cam["width"], cam["height"]
        self.fx, self.fy, self.cx, self.cy = cam["fx"], cam["fy"], cam["cx"], cam["cy"]
        mount = mount or cam["mount"]
        self.mount = mount["xyz"]
        self.rpy = tuple(mount.get("rpy", (0.0, 0.0, 0.0)))
        self.tilted = any(abs(a) > 0 for a in self.rpy[:2])
        self.r_base_cam = mount_rotation(self.rpy)
        self.base_height = profile["base_height_m"]
        self.world = world
        self.bank = bank
        rng = np.random.default_rng(seed)
        # Ground texture over the world's extent: paving tiles with noise.
        self.x_min, self.y_min = -25.0, -8.0
        tw = int((seconds * world.speed + 70) / TEXTURE_RES)
        th = int(16.0 / TEXTURE_RES)
        base = rng.normal(128, 10, size=(th // 4 + 1, tw // 4 + 1)).astype(np.float32)
        tex = cv2.resize(base, (tw, th), interpolation=cv2.INTER_LINEAR)
        ys = self.y_min + (np.arange(th) + 0.5) * TEXTURE_RES
        xs = self.x_min + (np.arange(tw) + 0.5) * TEXTURE_RES
        grid = (np.abs(((xs[None, :] / 1.5) % 1.0) - 0.5) > 0.47) | (np.abs(((ys[:, None] / 1.5) % 1.0) - 0.5) > 0.47)
        tex = np.where(grid, tex - 35, tex)
        g = np.clip(tex, 0, 255).astype(np.uint8)
        self.texture = np.stack([g, g, np.clip(g.astype(np.int16) + 6, 0, 255).astype(np.uint8)], axis=-1)
        sky = np.linspace(235, 175, int(self.cy) + 1)[:, None]
        self.sky = np.stack([np.broadcast_to(sky, (sky.shape[0], self.w))] * 3, axis=-1).astype(np.uint8)
        self.sky[..., 1] = np.clip(self.sky[..., 1] - 15, 0, 255)
        self.sky[..., 2] = np.clip(self.sky[..., 2] - 45, 0, 255)

    def camera_pose(self, t: float) -> tuple[float, float, float, float]:
        x, y, yaw = self.world.pose(t)
        mx, my, mz = self.mount
        c, s = math.cos(yaw), math.sin(yaw)
        return x + c * mx - s * my, y + s * mx + c * my, self.base_height + mz, yaw

    def world_from_camera(self, yaw: float) -> np.ndarray:
        """Camera body -> world rotation at a robot yaw."""
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ self.r_base_cam

    def to_camera(self, pose, pts: np.ndarray) -> np.ndarray:
        """World points (N x 3) in the camera body frame (x forward, y left, z up)."""
        cx, cy, cz, yaw = pose
        d = pts - np.array([cx, cy, cz])
        if self.tilted or self.rpy[2] != 0:
            return d @ self.world_from_camera(yaw)
        c, s = math.cos(yaw), math.sin(yaw)
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)

    def project(self, pc: np.ndarray) -> np.ndarray:
        return np.stack([self.cx - self.fx * pc[:, 1] / pc[:, 0], self.cy - self.fy * pc[:, 2] / pc[:, 0]], axis=1)

    def render(self, t: float) -> np.ndarray:
        pose = self.camera_pose(t)
        img = np.empty((self.h, self.w, 3), np.uint8)
        # Ground: the homography from texture pixels to image pixels, below the horizon only.
        cx, cy, cz, yaw = pose
        K = np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])
        # camera body -> optical: (x, y, z)_opt = (-y, -z, x)_body
        R_wc = self.world_from_camera(yaw).T  # world -> body rotation
        B2O = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]])
        R = B2O @ R_wc
        tvec = -R @ np.array([cx, cy, cz])
        T = np.array([[TEXTURE_RES, 0, self.x_min + TEXTURE_RES / 2], [0, TEXTURE_RES, self.y_min + TEXTURE_RES / 2], [0, 0, 1.0]])
        H = K @ np.column_stack([R[:, 0], R[:, 1], tvec]) @ T
        ground = cv2.warpPerspective(self.texture, H, (self.w, self.h), flags=cv2.INTER_LINEAR, borderValue=(70, 110, 80))
        if self.tilted:
            # Sky where a pixel's ray points up in the world: the horizon moves and tilts.
            up = self.world_from_camera(yaw)[2]
            us, vs = np.meshgrid(np.arange(self.w, dtype=np.float64), np.arange(self.h, dtype=np.float64))
            rises = up[0] - up[1] * (us - self.cx) / self.fx - up[2] * (vs - self.cy) / self.fy >= 0
            sky_rows = self.sky[np.minimum(np.arange(self.h), self.sky.shape[0] - 1)]
            img[:] = np.where(rises[..., None], sky_rows, ground)
        else:
            horizon = int(math.floor(self.cy)) + 1
            img[horizon:] = ground[horizon:]
            img[:horizon] = self.sky[:horizon]

        items = []  # (depth, draw)
        for wall in self.world.walls:
            items += self._wall_items(pose, wall)
        for cyl in self.world.cylinders:
            items.append(self._cylinder_item(pose, cyl.x, cyl.y, cyl.radius, cyl.height, cyl.color))
        for p in self.world.pedestrians:
            px, py = p.position(t)
            items.append(self._person_item(pose, px, py, p.height, p.person))
        for _depth, draw in sorted((i for i in items if i is not None), key=lambda i: -i[0]):
            draw(img)
        return img

    def _wall_items(self, pose, wall):
        # Clip the wall to the part in front of the camera, in 2 m pieces for painter's order.
        n = max(2, int(math.hypot(wall.x1 - wall.x0, wall.y1 - wall.y0) / 2.0) + 1)
        xs = np.linspace(wall.x0, wall.x1, n)
        ys = np.linspace(wall.y0, wall.y1, n)
        out = []
        for i in range(n - 1):
            seg = np.array([[xs[i], ys[i], 0.0], [xs[i + 1], ys[i + 1], 0.0]])
            pc = self.to_camera(pose, seg)
            up = self.to_camera(pose, np.array([[0, 0, wall.height]]) + np.array(pose[:3])[None, :])[0]  # the wall's height, in the camera frame
            if pc[0, 0] < 0.3 and pc[1, 0] < 0.3:
                continue
            if pc[0, 0] < 0.3 or pc[1, 0] < 0.3:
                a, b = (pc[0], pc[1]) if pc[0, 0] < 0.3 else (pc[1], pc[0])
                u = (0.3 - a[0]) / (b[0] - a[0])
                a = a + u * (b - a)
                pc = np.array([a, b])
            quad = np.array([pc[0], pc[1], pc[1] + up, pc[0] + up])
            uv = self.project(quad)
            if np.all(uv[:, 0] < -self.w) or np.all(uv[:, 0] > 2 * self.w):
                continue
            depth = float(pc[:, 0].mean())
            shade = max(0.55, min(1.0, 3.0 / depth))
            color = tuple(int(c * shade) for c in wall.color)
            pts = np.clip(uv, -4 * self.w, 4 * self.w).astype(np.int32)
            out.append((depth, lambda img, pts=pts, color=color: cv2.fillConvexPoly(img, pts, color, lineType=cv2.LINE_AA)))
        return out

    def _cylinder_item(self, pose, x, y, r, h, color):
        pc = self.to_camera(pose, np.array([[x, y, 0.0]]))[0]
        if pc[0] < 0.5:
            return None
        u = self.cx - self.fx * pc[1] / pc[0]
        half = self.fx * r / pc[0]
        top = self.to_camera(pose, np.array([[x, y, h]]))[0]
        v0 = self.cy - self.fy * top[2] / top[0]
        v1 = self.cy - self.fy * pc[2] / pc[0]
        if u + half < 0 or u - half > self.w:
            return None

        def draw(img):
            cv2.rectangle(img, (int(u - half), int(v0)), (int(u + half), int(v1)), color, -1)
            cv2.ellipse(img, (int(u), int(v0)), (max(1, int(half)), max(1, int(half * 0.3))), 0, 0, 360, tuple(min(255, c + 40) for c in color), -1)

        return (float(pc[0]), draw)

    def person_box(self, pose, x, y, height):
        """Image box (u0, v0, u1, v1) of a person standing at (x, y), None when not in front."""
        pc = self.to_camera(pose, np.array([[x, y, 0.0]]))[0]
        if pc[0] < 0.5:
            return None
        u = self.cx - self.fx * pc[1] / pc[0]
        v_feet = self.cy - self.fy * pc[2] / pc[0]
        head = self.to_camera(pose, np.array([[x, y, height]]))[0]
        v_head = self.cy - self.fy * head[2] / head[0]
        return pc[0], u, v_head, v_feet

    def _person_placement(self, pose, x, y, height, person):
        """(depth, x0, y0, width, height, crop, mask): where `render` pastes a person's cutout
        (its top-left pixel and size), or None when it draws none."""
        box = self.person_box(pose, x, y, height)
        if box is None:
            return None
        depth, u, v_head, v_feet = box
        crop, mask = self.bank[person % len(self.bank)]
        ph = v_feet - v_head
        scale = ph / crop.shape[0]
        pw = max(2, int(round(crop.shape[1] * scale)))
        ph_i = max(2, int(round(ph)))
        if ph_i > 4 * self.h or u + pw < 0 or u - pw > self.w:
            return None
        return depth, int(round(u - pw / 2)), int(round(v_feet - ph_i)), pw, ph_i, crop, mask

    def person_boxes(self, t: float) -> list[tuple[float, tuple[float, float, float, float]]]:
        """(depth, box) of each person `render` draws at time t: the extent of their cutout's
        mask (x0, y0, x1, y1, pixels, not clipped to the image), the truth a detector is
        measured against."""
        pose = self.camera_pose(t)
        out = []
        for p in self.world.pedestrians:
            px, py = p.position(t)
            placed = self._person_placement(pose, px, py, p.height, p.person)
            if placed is None:
                continue
            depth, x0, y0, pw, ph_i, _, mask = placed
            ys, xs = np.nonzero(mask)
            sx, sy = pw / mask.shape[1], ph_i / mask.shape[0]
            out.append((float(depth), (x0 + xs.min() * sx, y0 + ys.min() * sy, x0 + (xs.max() + 1) * sx, y0 + (ys.max() + 1) * sy)))
        return out

    def _person_item(self, pose, x, y, height, person):
        placed = self._person_placement(pose, x, y, height, person)
        if placed is None:
            return None
        depth, x0, y0, pw, ph_i, crop, mask = placed

        def draw(img):
            c = cv2.resize(crop, (pw, ph_i), interpolation=cv2.INTER_LINEAR)
            m = cv2.resize(mask, (pw, ph_i), interpolation=cv2.INTER_LINEAR).astype(np.float32)[..., None] / 255.0
            ix0, iy0 = max(0, x0), max(0, y0)
            ix1, iy1 = min(self.w, x0 + pw), min(self.h, y0 + ph_i)
            if ix1 <= ix0 or iy1 <= iy0:
                return
            cs = c[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0].astype(np.float32)
            ms = m[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0]
            roi = img[iy0:iy1, ix0:ix1].astype(np.float32)
            img[iy0:iy1, ix0:ix1] = (ms * cs + (1 - ms) * roi).astype(np.uint8)

        return (float(depth), draw)
