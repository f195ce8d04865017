"""An independent implementation of salsa's labelling semantics (dataset_schema/SPEC.md,
"Semantics") the way a researcher would write it: rosbags to read, numpy to compute.

It is both the peer of the `salsa label` benchmark and the reference its tests compare with.
It shares no code with salsa. Prints one JSON object per frame, like
`salsa inspect frames --json`.

    python -m salsa_testkit.label_reference BAG [--rate 3] [--robot auto|jackal|spot] > frames.jsonl
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from salsa_workers.profiles import PROFILES  # robot constants only

P = dict(scan_tol_ns=100_000_000, min_h=0.05, max_h=2.0, max_range=30.0, near=0.6, future=3, stop=0.15, slow=0.3,
         oracle=24, slow_scale=0.3, danger_weight=5.0)
VLP16_EL = np.radians([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15])


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def yaw_of(q):
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def quat_matrix(x, y, z, w):
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def cloud_xyz(msg):
    dt = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
    end = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if f.name in ("x", "y", "z"):
            names.append(f.name)
            formats.append(end + dt[f.datatype])
            offsets.append(f.offset)
    rec = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step})
    rows = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.row_step)[:, : msg.width * msg.point_step]
    arr = np.frombuffer(np.ascontiguousarray(rows).tobytes(), dtype=rec)
    return np.stack([arr["x"].astype(np.float64), arr["y"].astype(np.float64), arr["z"].astype(np.float64)], axis=1)


VLP16_MODES = {0x37: "strongest", 0x38: "last", 0x39: "dual"}


def velodyne_xyz(msg):
    """Points of a VelodyneScan by the sensor manual's rules: the azimuth of each laser
    advances through the block's gap by its firing time (2.304 us a laser, 55.296 us a
    sequence, 110.592 us a block); in dual mode a block pair shares one azimuth, its gap runs
    to the next pair, and a strongest return equal to the last is the same point."""
    pk = np.stack([np.asarray(p.data, np.uint8) for p in msg.packets])
    bad = sorted(set(pk[:, 1205].tolist()) - {0x22}) or sorted(set(pk[:, 1204].tolist()) - set(VLP16_MODES))
    if bad:
        raise ValueError(f"not a VLP-16 packet in a known return mode: factory bytes {bad}")
    blocks = pk[:, :1200].reshape(-1, 12, 100)
    az = (blocks[:, :, 2].astype(np.float64) + 256.0 * blocks[:, :, 3]) / 100.0
    dual = (pk[:, 1204] == 0x39)[:, None]
    # Each block's gap: to the next block (to the next pair in dual mode), the one before for
    # the last.
    single_gap = np.empty_like(az)
    single_gap[:, :-1] = (az[:, 1:] - az[:, :-1]) % 360
    single_gap[:, -1] = single_gap[:, -2]
    pair_gap = np.repeat((np.diff(az[:, ::2], axis=1) % 360), 2, axis=1)
    pair_gap = np.concatenate([pair_gap, pair_gap[:, -2:]], axis=1)
    gap = np.where(dual, pair_gap, single_gap)
    body = blocks[:, :, 4:].reshape(pk.shape[0], 12, 32, 3)
    raw = body[..., 0].astype(np.int64) + 256 * body[..., 1].astype(np.int64)
    keep = raw > 0
    same_as_last = np.zeros_like(keep)
    same_as_last[:, 1::2] = raw[:, 1::2] == raw[:, 0::2]
    keep &= ~(dual[..., None] & same_as_last)
    d = raw * 0.002
    ch = np.arange(32)
    fire_us = (ch % 16) * 2.304 + (ch // 16) * 55.296
    a = np.radians((az[..., None] + gap[..., None] * fire_us / 110.592) % 360)
    el = VLP16_EL[ch % 16]
    xy = d * np.cos(el)
    pts = np.stack([xy * np.cos(a), -xy * np.sin(a), d * np.sin(el)], axis=-1).reshape(-1, 3)
    return pts[keep.reshape(-1)]


def ground_plane(b, base_h):
    """The scan's ground z = a x + b y + c (SPEC.md, "Semantics"): least squares over the
    points 1-20 m away within 0.3, 0.15 and 0.08 m of the plane so far, from the profile's;
    the profile's where fewer than 50 support it or it tilts over 10 degrees or sits more than
    0.3 m off."""
    profile = np.array([0.0, 0.0, -base_h])
    plane = profile
    r = np.hypot(b[:, 0], b[:, 1])
    for band in (0.3, 0.15, 0.08):
        near = (r >= 1.0) & (r <= 20.0) & (np.abs(b[:, 2] - (plane[0] * b[:, 0] + plane[1] * b[:, 1] + plane[2])) <= band)
        if near.sum() < 50:
            return profile
        A = np.stack([b[near, 0], b[near, 1], np.ones(int(near.sum()))], axis=1)
        plane = np.linalg.lstsq(A, b[near, 2], rcond=None)[0]
    if math.degrees(math.atan(math.hypot(plane[0], plane[1]))) > 10.0 or abs(plane[2] - profile[2]) > 0.3:
        return profile
    return plane


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("bag")
    ap.add_argument("--rate", type=float, default=3.0)
    ap.add_argument("--robot", default="auto")
    a = ap.parse_args(argv)
    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf/msg/tfMessage"))
    ts.register(get_types_from_msg("time stamp\nuint8[1206] data", "velodyne_msgs/msg/VelodynePacket"))
    ts.register(get_types_from_msg("std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets", "velodyne_msgs/msg/VelodyneScan"))

    with Reader(a.bag) as bag:
        topics = {c.topic for c in bag.connections}
        robot = a.robot
        if robot == "auto":
            robot = "jackal" if "/jackal_velocity_controller/odom" in topics else "spot"
        prof = PROFILES[robot]
        cam_t = next(t for t in prof["camera_topics"] if t in topics)
        odom_t = next(t for t in prof["odometry_topics"] if t in topics)
        lidar_t = next((t for t in prof["lidar_topics"] if t in topics), None)
        odom, cams, scans, tfs = [], [], [], []
        for conn, t, raw in bag.messages():
            if conn.topic == odom_t:
                m = ts.deserialize_ros1(raw, conn.msgtype)
                odom.append((t, m.pose.pose.position.x, m.pose.pose.position.y, yaw_of(m.pose.pose.orientation)))
            elif conn.topic == cam_t:
                cams.append(t)
            elif conn.topic == lidar_t:
                scans.append((t, conn.msgtype, raw))
            elif conn.topic in ("/tf", "/tf_static"):
                for tr in ts.deserialize_ros1(raw, conn.msgtype).transforms:
                    tfs.append((t, tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"), tr.transform))
    odom.sort(key=lambda o: o[0])
    ot = np.array([o[0] for o in odom], np.int64)
    ox, oy, oyaw = (np.array([o[i] for o in odom]) for i in (1, 2, 3))

    def pose(t):
        j = int(np.searchsorted(ot, t, side="left"))
        if ot[j] == t:
            return ox[j], oy[j], oyaw[j]
        s = (t - ot[j - 1]) / (ot[j] - ot[j - 1])
        dyaw = wrap(oyaw[j] - oyaw[j - 1])
        return ox[j - 1] + s * (ox[j] - ox[j - 1]), oy[j - 1] + s * (oy[j] - oy[j - 1]), float(wrap(oyaw[j - 1] + s * dyaw))

    def rel(p, q):
        c, s = math.cos(p[2]), math.sin(p[2])
        dx, dy = q[0] - p[0], q[1] - p[1]
        return [c * dx + s * dy, -s * dx + c * dy, float(wrap(q[2] - p[2]))]

    period = round(1e9 / a.rate)
    offs = [round(i * 1e9 / a.rate) for i in range(1, 9)]
    frames, prev = [], None
    for t in sorted(cams):
        if t < ot[0]:
            continue
        if prev is not None and t - prev < period:
            continue
        prev = t
        frames.append(t)
    frames = [t for t in frames if t + offs[-1] <= ot[-1]]
    scan_times = np.array([s[0] for s in scans], np.int64)

    def mount_for(frame_id, t):
        # Latest transform of each child at or before t, walked up to base_link.
        latest = {}
        for tt, parent, child, tr in tfs:
            if tt <= t:
                latest[child] = (parent, tr)
        M, v, cur = np.eye(3), np.zeros(3), frame_id
        for _ in range(32):
            if cur == prof["base_frame"]:
                return M, v
            if cur not in latest:
                break
            parent, tr = latest[cur]
            R = quat_matrix(tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w)
            v = R @ v + np.array([tr.translation.x, tr.translation.y, tr.translation.z])
            M = R @ M
            cur = parent
        mnt = prof["lidar_mount"]
        assert mnt["rpy"] == [0.0, 0.0, 0.0]
        return np.eye(3), np.array(mnt["xyz"])

    fp = prof["footprint"]
    out = []
    for idx, t in enumerate(frames):
        p0 = pose(t)
        wps = np.array([rel(p0, pose(t + o)) for o in offs])
        rec = {"bag": Path(a.bag).name, "index": idx, "stamp_ns": int(t), "waypoints": wps.tolist(), "clearance": None,
               "future_min_clearance": None, "tier": None, "near_collision": None, "oracle_index": None, "target": None, "weight": None}
        best = None
        if len(scan_times):
            d = np.abs(scan_times - t)
            k = int(np.argmin(d))  # first minimum: the earlier scan on a tie
            if d[k] <= P["scan_tol_ns"] and scan_times[k] >= ot[0]:
                best = k
        if best is not None:
            st, typ, raw = scans[best]
            msg = ts.deserialize_ros1(raw, typ)
            xyz = velodyne_xyz(msg) if "Velodyne" in typ else cloud_xyz(msg)
            xyz = xyz[np.isfinite(xyz).all(axis=1)]
            R, v = mount_for(msg.header.frame_id.lstrip("/"), st)
            b = xyz @ R.T + v
            a_, b_, c_ = ground_plane(b, prof["base_height_m"])
            h = b[:, 2] - (a_ * b[:, 0] + b_ * b[:, 1] + c_)
            keep = (h >= P["min_h"]) & (h <= P["max_h"])
            inside = (b[:, 0] >= fp["x_min"]) & (b[:, 0] <= fp["x_max"]) & (b[:, 1] >= fp["y_min"]) & (b[:, 1] <= fp["y_max"])
            keep &= ~inside & (b[:, 0] ** 2 + b[:, 1] ** 2 <= P["max_range"] ** 2)
            b = b[keep, :2]
            # Ego-motion: robot frame at the scan's time -> robot frame at the frame's time.
            ps = pose(st)
            r = rel(p0, ps)
            c, s = math.cos(r[2]), math.sin(r[2])
            pts = np.stack([c * b[:, 0] - s * b[:, 1] + r[0], s * b[:, 0] + c * b[:, 1] + r[1]], axis=1)

            def clear(traj, pts=pts):
                if len(pts) == 0:
                    return P["max_range"]
                d2 = ((traj[:, None, :2] - pts[None, :, :]) ** 2).sum(-1)
                return float(np.sqrt(d2.min()))

            cands = [wps]
            for k in range(1, P["oracle"] + 1):
                th = math.radians(-90 + (k - 1) * 180 / (P["oracle"] - 1))
                c, s = math.cos(th), math.sin(th)
                cands.append(np.stack([c * wps[:, 0] - s * wps[:, 1], s * wps[:, 0] + c * wps[:, 1], wrap(wps[:, 2] + th)], axis=1))
            cl = [clear(c) for c in cands]
            oi = int(np.argmax(cl))  # first maximum: ties go to the lowest k
            rec.update(clearance=cl[0], near_collision=cl[0] < P["near"], oracle_index=oi, _oracle=cands[oi].tolist(), _cands=cl)
        out.append(rec)
    for i, rec in enumerate(out):
        nxt = out[i + 1 : i + 1 + P["future"]]
        if rec["clearance"] is not None and len(nxt) == P["future"] and all(n["clearance"] is not None for n in nxt):
            f = min(n["clearance"] for n in nxt)
            tier = "STOP" if f < P["stop"] else "SLOW_AVOID" if f < P["slow"] else "NORMAL"
            target = rec["waypoints"] if tier == "NORMAL" else [[x * P["slow_scale"], y * P["slow_scale"], w] for x, y, w in rec["_oracle"]] if tier == "SLOW_AVOID" else [[0.0, 0.0, 0.0]] * 8
            rec.update(future_min_clearance=f, tier=tier, target=target, weight=1.0 if tier == "NORMAL" else P["danger_weight"])
    w = sys.stdout
    for rec in out:
        rec.pop("_oracle", None)
        w.write(json.dumps(rec) + "\n")


if __name__ == "__main__":
    main()
