"""Writes a generated world into a SCAND-format ROS1 bag with ``rosbags``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import lz4.frame
import numpy as np
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ..people import person_bank
from .camera import Camera
from .profiles import PROFILES
from .world import World, vlp16_directions
from .world import scenario as make_scenario

START_NS = 1_634_000_000_000_000_000  # an autumn 2021 afternoon, as SCAND's bags



def typestore():
    ts = get_typestore(Stores.ROS1_NOETIC)
    extra = {}
    extra.update(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    # tf's own message before tf2 (ROS Fuerte to Hydro bags): the same fields, another name.
    extra.update(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf/msg/tfMessage"))
    extra.update(get_types_from_msg("time stamp\nuint8[1206] data", "velodyne_msgs/msg/VelodynePacket"))
    extra.update(get_types_from_msg("std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets", "velodyne_msgs/msg/VelodyneScan"))
    ts.register(extra)
    return ts


class Msgs:
    """Message constructors over one typestore."""

    def __init__(self, ts):
        self.ts = ts
        T = ts.types
        self.T = T

    def time(self, ns: int):
        return self.T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def header(self, ns: int, frame: str, seq: int = 0):
        return self.T["std_msgs/msg/Header"](seq=seq, stamp=self.time(ns), frame_id=frame)

    def ser(self, msg, typ: str) -> bytes:
        return bytes(self.ts.serialize_ros1(msg, typ))

    def quat(self, yaw: float):
        return self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))

    def odometry(self, ns, seq, x, y, yaw, vx, wz, frame="odom", child="base_link"):
        T = self.T
        pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=self.quat(yaw))
        twist = T["geometry_msgs/msg/Twist"](
            linear=T["geometry_msgs/msg/Vector3"](x=vx, y=0.0, z=0.0), angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=wz)
        )
        m = T["nav_msgs/msg/Odometry"](
            header=self.header(ns, frame, seq),
            child_frame_id=child,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
        )
        return self.ser(m, "nav_msgs/msg/Odometry")

    def tf(self, ns, parent, child, xyz, yaw=0.0):
        T = self.T
        tr = T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]), rotation=self.quat(yaw))
        ts = T["geometry_msgs/msg/TransformStamped"](header=self.header(ns, parent), child_frame_id=child, transform=tr)
        return ts

    def tf_message(self, transforms):
        return self.ser(self.T["tf2_msgs/msg/TFMessage"](transforms=transforms), "tf2_msgs/msg/TFMessage")

    def image(self, ns, seq, jpeg: bytes, frame="camera", format="jpeg"):
        m = self.T["sensor_msgs/msg/CompressedImage"](header=self.header(ns, frame, seq), format=format, data=np.frombuffer(jpeg, np.uint8))
        return self.ser(m, "sensor_msgs/msg/CompressedImage")

    def camera_info(self, ns, info: dict, frame="camera"):
        """A `sensor_msgs/CameraInfo` of a pinhole camera (K from fx, fy, cx, cy; P = [K | 0])."""
        fx, fy, cx, cy = info["fx"], info["fy"], info["cx"], info["cy"]
        k = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], np.float64)
        p = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], np.float64)
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        m = self.T["sensor_msgs/msg/CameraInfo"](header=self.header(ns, frame), height=info["height"], width=info["width"],
                                                 distortion_model="plumb_bob", D=np.asarray(info.get("d", [0.0] * 5), np.float64), K=k,
                                                 R=np.eye(3).ravel(), P=p, binning_x=0, binning_y=0, roi=roi)
        return self.ser(m, "sensor_msgs/msg/CameraInfo")

    def cloud(self, ns, seq, pts: np.ndarray, ring: np.ndarray, frame="velodyne"):
        """PointCloud2 as the velodyne driver writes it: x y z intensity (float32), ring
        (uint16), time (float32): 22-byte points."""
        T = self.T
        n = pts.shape[0]
        rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2"), ("time", "<f4")])
        rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
        rec["intensity"] = 50.0
        rec["ring"] = ring
        PF = T["sensor_msgs/msg/PointField"]
        fields = [PF(name="x", offset=0, datatype=7, count=1), PF(name="y", offset=4, datatype=7, count=1), PF(name="z", offset=8, datatype=7, count=1),
                  PF(name="intensity", offset=12, datatype=7, count=1), PF(name="ring", offset=16, datatype=4, count=1), PF(name="time", offset=18, datatype=7, count=1)]
        m = T["sensor_msgs/msg/PointCloud2"](
            header=self.header(ns, frame, seq), height=1, width=n, fields=fields, is_bigendian=False,
            point_step=22, row_step=22 * n, data=np.frombuffer(rec.tobytes(), np.uint8), is_dense=False,
        )
        return self.ser(m, "sensor_msgs/msg/PointCloud2")

    def velodyne_scan(self, ns, seq, ranges: np.ndarray, az_deg: np.ndarray, frame="velodyne", mode="strongest", second=None):
        """Raw VLP-16 packets of one turn: ``ranges`` (firing sequences x 16 lasers, NaN = no
        return) at the azimuths ``az_deg`` of each sequence's first laser. ``mode`` is the
        sensor's return mode: ``strongest`` or ``last`` (12 blocks of two sequences a packet)
        or ``dual`` (6 pairs of blocks a packet, each pair two sequences at one azimuth: the
        last return, then the strongest). ``second`` (like ``ranges``, NaN = the same) gives
        the strongest returns that differ from the last."""
        per_block = 2
        blocks_per_turn = ranges.shape[0] // per_block
        dist = np.where(np.isfinite(ranges), np.round(np.nan_to_num(ranges) / 0.002), 0).clip(0, 65535).astype("<u2")
        if second is None:
            dist2 = dist
        else:
            dist2 = np.where(np.isfinite(second), np.round(np.nan_to_num(second) / 0.002).clip(0, 65535), dist).astype("<u2")
        # Block contents in the sensor's order: one per two firing sequences, or two (last,
        # strongest) per two sequences in dual mode.
        f0 = np.arange(blocks_per_turn) * per_block
        az = np.round(az_deg[f0] * 100).astype("<u2")
        last = np.concatenate([dist[f0], dist[f0 + 1]], axis=1)
        if mode == "dual":
            strongest = np.concatenate([dist2[f0], dist2[f0 + 1]], axis=1)
            chans = np.stack([last, strongest], axis=1).reshape(-1, 32)
            az = np.repeat(az, 2)
        else:
            chans = last
        npk = chans.shape[0] // 12
        blk = np.zeros((npk * 12, 100), np.uint8)
        blk[:, 0], blk[:, 1] = 0xFF, 0xEE
        blk[:, 2:4] = az[: npk * 12].view(np.uint8).reshape(-1, 2)
        body = np.zeros((npk * 12, 32, 3), np.uint8)
        body[:, :, 0:2] = np.ascontiguousarray(chans[: npk * 12]).view(np.uint8).reshape(-1, 32, 2)
        body[:, :, 2] = 100
        blk[:, 4:] = body.reshape(-1, 96)
        pkts = np.zeros((npk, 1206), np.uint8)
        pkts[:, :1200] = blk.reshape(npk, 1200)
        pkts[:, 1204], pkts[:, 1205] = {"strongest": 0x37, "last": 0x38, "dual": 0x39}[mode], 0x22
        T = self.T
        packets = [T["velodyne_msgs/msg/VelodynePacket"](stamp=self.time(ns), data=pkts[i]) for i in range(npk)]
        m = T["velodyne_msgs/msg/VelodyneScan"](header=self.header(ns, frame, seq), packets=packets)
        return self.ser(m, "velodyne_msgs/msg/VelodyneScan")


def generate(
    out: str | Path,
    *,
    robot: str = "jackal",
    scenario: str | World = "sidewalk",
    seconds: float = 12.0,
    compression: str = "none",
    lidar: str = "points",
    camera_rate: float = 30.0,
    odom_rate: float = 50.0,
    lidar_rate: float = 10.0,
    tf: bool = True,
    noise: float = 0.0,
    jpeg_quality: int = 85,
    seed: int = 0,
    chunk_threshold: int | None = None,
    video: str | None = None,
    odom_stamp_jump_at: float | None = None,
    tf_type: str = "tf2_msgs/TFMessage",
    camera_format: str = "jpeg",
    camera_connections: int = 1,
    late_odometry_s: float = 0.0,
    camera_mount: dict | None = None,
    camera_info: dict | None = None,
) -> dict:
    """Writes the bag at ``out`` and its ground truth at ``out + '.world.json'``; returns the
    ground truth (profile, topics, start time, world). ``odom_stamp_jump_at`` (seconds) makes
    the odometry's header stamps jump back one second from then on (a fault for tests).

    The quirks of recorded bags: ``tf_type`` ``tf/tfMessage`` records ``/tf`` and
    ``/tf_static`` in tf's old type; ``camera_format`` is the camera messages' format string
    (``image_transport`` writes e.g. ``rgb8; jpeg compressed bgr8``); ``camera_connections``
    records the camera topic over that many connections in turn (several publishers, a
    restarted driver); ``late_odometry_s`` writes each odometry message that much after the
    messages of its record time, so chunks' time ranges overlap and are out of order.

    ``camera_mount`` (``{"xyz": [x, y, z], "rpy": [roll, pitch, yaw]}``, base_link, m and rad)
    is where the camera really is, when it is not where the profile assumes: the images are
    rendered from it and the ground truth records it (``camera_mount``), so a test can measure
    what the profile's guess costs.

    ``camera_info`` (``{"width", "height", "fx", "fy", "cx", "cy"}``, optionally ``"d"``) is the
    camera's own model where it is not the profile's: the images are rendered with it, and the
    bag records it on ``<camera namespace>/camera_info`` (``sensor_msgs/CameraInfo``), once at
    the start as a latched topic is recorded."""
    out = Path(out)
    profile = PROFILES[robot]
    if camera_info is not None:
        profile = {**profile, "camera": {**profile["camera"], **{k: camera_info[k] for k in ("width", "height", "fx", "fy", "cx", "cy")}}}
    world = make_scenario(scenario, seconds) if isinstance(scenario, str) else scenario
    rng = np.random.default_rng(seed)
    ts = typestore()
    M = Msgs(ts)
    cam_topic = profile["camera_topics"][0]
    odom_topic = profile["odometry_topics"][0]
    lidar_topic = {"points": "/velodyne_points", "packets": "/velodyne_packets", "packets-dual": "/velodyne_packets"}.get(lidar)
    mount = profile["lidar_mount"]["xyz"]
    base_h = profile["base_height_m"]
    fp = profile["footprint"]

    dirs, az_deg, laser = vlp16_directions()
    firings = dirs.shape[0] // 16
    # Self returns: rays aimed back and down hit the robot's rear deck, 0.3 m above ground.
    back = (np.abs(az_deg - 180.0) <= 8.0) & (laser % 2 == 0)
    self_base = np.array([fp["x_min"] * 0.5, 0.0, 0.3 - base_h])

    events = []  # (ns, priority, kind, seq)
    dur_ns = int(seconds * 1e9)
    for kind, rate, offset_ns in (("odom", odom_rate, 50_000_000), ("camera", camera_rate, 0), ("lidar", lidar_rate, 37_000_000)):
        if kind == "lidar" and lidar_topic is None:
            continue
        n = int((dur_ns - offset_ns) * rate / 1e9) + 1
        for i in range(n):
            events.append((START_NS + offset_ns + int(round(i * 1e9 / rate)), kind, i))
    events.sort()

    bank = person_bank(video)
    camera = Camera(profile, world, seconds, bank, seed, mount=camera_mount)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists():
        out.unlink()
    writer = Writer(out)
    if compression != "none":
        formats = {"bz2": Writer.CompressionFormat.BZ2, "lz4": Writer.CompressionFormat.LZ4, "lz4-rosbags": Writer.CompressionFormat.LZ4}
        writer.set_compression(formats[compression])
    if compression == "lz4":
        # lz4 chunks as `rosbag record` (roslz4) writes them, seen in recorded bags: independent
        # 1 MiB blocks with a content checksum (rosbags' default links 64 KiB blocks).
        writer.compressor = lambda data: lz4.frame.compress(data, 0, block_size=lz4.frame.BLOCKSIZE_MAX1MB, block_linked=False,
                                                            content_checksum=True)
    if chunk_threshold:
        writer.chunk_threshold = chunk_threshold
    writer.open()
    try:
        conns = {
            "odom": writer.add_connection(odom_topic, "nav_msgs/msg/Odometry", typestore=ts),
        }
        cameras = [writer.add_connection(cam_topic, "sensor_msgs/msg/CompressedImage", typestore=ts, callerid=f"/camera_driver_{i}")
                   for i in range(camera_connections)]
        if lidar_topic:
            typ = "sensor_msgs/msg/PointCloud2" if lidar == "points" else "velodyne_msgs/msg/VelodyneScan"
            conns["lidar"] = writer.add_connection(lidar_topic, typ, typestore=ts)
        if camera_info is not None:
            info_topic = cam_topic.rsplit("/", 2)[0] + "/camera_info"  # /camera/rgb/image_raw/compressed -> /camera/rgb/camera_info
            conns["camera_info"] = writer.add_connection(info_topic, "sensor_msgs/msg/CameraInfo", typestore=ts, latching=1)
            writer.write(conns["camera_info"], START_NS, M.camera_info(START_NS, camera_info))
        if tf:
            tf_msgtype = {"tf2_msgs/TFMessage": "tf2_msgs/msg/TFMessage", "tf/tfMessage": "tf/msg/tfMessage"}[tf_type]
            conns["tf_static"] = writer.add_connection("/tf_static", tf_msgtype, typestore=ts, latching=1)
            conns["tf"] = writer.add_connection("/tf", tf_msgtype, typestore=ts)
            writer.write(conns["tf_static"], START_NS, M.tf_message([M.tf(START_NS, "base_link", "velodyne", mount)]))
        late: list[tuple[int, int, bytes]] = []  # odometry held back: (write after ns, record ns, message)
        for ns, kind, seq in events:
            t = (ns - START_NS) / 1e9
            while late and late[0][0] <= ns:
                _, rec_ns, msg = late.pop(0)
                writer.write(conns["odom"], rec_ns, msg)
            if kind == "odom":
                x, y, yaw = world.pose(t)
                x2, y2, yaw2 = world.pose(t + 0.01)
                stamp = ns - (1_000_000_000 if odom_stamp_jump_at is not None and t >= odom_stamp_jump_at else 0)
                msg = M.odometry(stamp, seq, x, y, yaw, math.hypot(x2 - x, y2 - y) / 0.01, (yaw2 - yaw) / 0.01)
                if late_odometry_s > 0:
                    late.append((ns + int(late_odometry_s * 1e9), ns, msg))
                else:
                    writer.write(conns["odom"], ns, msg)
                if tf and seq % 5 == 0:
                    writer.write(conns["tf"], ns, M.tf_message([M.tf(ns, "odom", "base_link", [x, y, 0.0], yaw)]))
            elif kind == "camera":
                img = camera.render(t)
                ok, jpeg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
                assert ok
                writer.write(cameras[seq % camera_connections], ns, M.image(ns, seq, jpeg.tobytes(), format=camera_format))
            else:
                x, y, yaw = world.pose(t)
                c, s = math.cos(yaw), math.sin(yaw)
                origin = np.array([x + c * mount[0] - s * mount[1], y + s * mount[0] + c * mount[1], base_h + mount[2]])
                wd = np.stack([c * dirs[:, 0] - s * dirs[:, 1], s * dirs[:, 0] + c * dirs[:, 1], dirs[:, 2]], axis=1)
                r = world.cast(origin, wd, t)
                if noise > 0:
                    r = r + rng.normal(0, noise, r.shape)
                pts = dirs * r[:, None]
                pts[back] = self_base - np.array(mount)
                r_self = np.linalg.norm(pts[back], axis=1)
                if lidar == "points":
                    writer.write(conns["lidar"], ns, M.cloud(ns, seq, pts.astype(np.float32), laser.astype(np.uint16)))
                else:
                    rr = r.copy()
                    # Raw packets carry ranges along the fixed ray directions: the self
                    # returns stay where the ray meets the deck's height.
                    rr[back] = r_self
                    # The world has one surface along each ray: in dual mode the strongest
                    # return is the last one, as a real sensor reports a single echo.
                    mode = "dual" if lidar == "packets-dual" else "strongest"
                    writer.write(conns["lidar"], ns, M.velodyne_scan(ns, seq, rr.reshape(firings, 16), az_deg.reshape(firings, 16)[:, 0], mode=mode))
        for _, rec_ns, msg in late:
            writer.write(conns["odom"], rec_ns, msg)
    except BaseException:
        writer.close()
        out.unlink(missing_ok=True)
        raise
    writer.close()
    truth = {
        "bag": out.name,
        "robot": robot,
        "profile": profile,
        "scenario": scenario if isinstance(scenario, str) else "custom",
        "seconds": seconds,
        "start_ns": START_NS,
        "topics": {"camera": cam_topic, "odometry": odom_topic, "lidar": lidar_topic, "tf": tf},
        "rates": {"camera": camera_rate, "odometry": odom_rate, "lidar": lidar_rate},
        "compression": compression,
        "camera_mount": {"xyz": list(camera.mount), "rpy": list(camera.rpy)},
        "world": world.to_json(),
    }
    Path(str(out) + ".world.json").write_text(json.dumps(truth, indent=1))
    return truth
