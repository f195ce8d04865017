"""A KITTI object sample (tests/fixtures/kitti/) as a Jackal-profile ROS1 bag: the real image,
the real LiDAR returns, the real calibration, and the label's pedestrian as ground truth in
base_link. The robot stands still (KITTI's object frames are single instants), so each
camera and scan message repeats the same recording.

The scan is the sample's background points and the pedestrian's own returns (mmdetection3d's
ground-truth database keeps them relative to the box's bottom centre) put back at the
labelled place, written as a `sensor_msgs/PointCloud2` of x, y, z, intensity float32, the
bytes of the `.bin` files. base_link lies on the ground (the label's box bottom) straight
below the Velodyne, with the Velodyne's axes (x forward, y left, z up). The camera's
intrinsics go on `/camera/rgb/camera_info`; its mount (P2's camera centre and the rectified
camera's axes, in base_link) is returned for a config, since a bag has no place for it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag1 import Writer

from .scandgen.bag import START_NS, Msgs, typestore
from .scandgen.profiles import PROFILES


def load(folder: Path) -> dict:
    meta = json.loads((folder / "000000.json").read_text())
    lidar2cam = np.asarray(meta["lidar2cam"], np.float64)
    cam2img = np.asarray(meta["cam2img"], np.float64)
    x, y, z = meta["label"]["bbox_3d"][:3]
    bottom = np.linalg.inv(lidar2cam) @ np.array([x, y, z, 1.0])
    background = np.fromfile(folder / meta["cloud"], np.float32).reshape(-1, 4)
    person = np.fromfile(folder / meta["person_points"], np.float32).reshape(-1, 4).copy()
    person[:, :3] += bottom[:3].astype(np.float32)
    return {"meta": meta, "lidar2cam": lidar2cam, "cam2img": cam2img, "bottom": bottom[:3], "background": background, "person": person}


def camera(sample: dict, base_height_m: float) -> dict:
    """The camera (P2) in base_link: intrinsics, and the mount as the profiles give it (xyz in
    m; roll, pitch, yaw of the camera body, x forward, ZYX)."""
    k, p = sample["cam2img"][:3, :3], sample["cam2img"][:3, 3]
    centre_rect = -np.linalg.solve(k, p)  # P2 = K [I | t]: the centre is -t in rect coordinates
    to_lidar = np.linalg.inv(sample["lidar2cam"])
    centre = (to_lidar @ np.append(centre_rect, 1.0))[:3]
    optical = to_lidar[:3, :3]  # columns: optical x (right), y (down), z (forward) in LiDAR axes
    body = np.stack([optical[:, 2], -optical[:, 0], -optical[:, 1]], axis=1)
    roll, pitch, yaw = math.atan2(body[2, 1], body[2, 2]), -math.asin(body[2, 0]), math.atan2(body[1, 0], body[0, 0])
    ground_z = sample["bottom"][2]
    w, h = sample["meta"]["image_size"]
    return {"width": int(w), "height": int(h), "fx": float(k[0, 0]), "fy": float(k[1, 1]), "cx": float(k[0, 2]), "cy": float(k[1, 2]),
            "mount": {"xyz": [float(centre[0]), float(centre[1]), float(centre[2] - ground_z - base_height_m)], "rpy": [roll, pitch, yaw]}}


def write_bag(folder: Path, out: Path, seconds: float = 4.0, camera_info: bool = True) -> dict:
    """Writes the bag (without the CameraInfo topic if not `camera_info`); returns the truth:
    the pedestrian's ground point in base_link, its image box, the camera (intrinsics and
    mount) and the points on the pedestrian."""
    sample = load(folder)
    profile = PROFILES["jackal"]
    base_h = profile["base_height_m"]
    cam = camera(sample, base_h)
    lidar_z = -sample["bottom"][2] - base_h  # the Velodyne above base_link
    cloud = np.concatenate([sample["background"], sample["person"]]).astype("<f4")
    ok, jpeg = cv2.imencode(".jpg", cv2.imread(str(folder / sample["meta"]["image"])), [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    ts = typestore()
    M = Msgs(ts)
    T = M.T
    fields = [T["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(("x", "y", "z", "intensity"))]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.unlink(missing_ok=True)
    with Writer(out) as w:
        odom = w.add_connection(profile["odometry_topics"][0], "nav_msgs/msg/Odometry", typestore=ts)
        image = w.add_connection(profile["camera_topics"][0], "sensor_msgs/msg/CompressedImage", typestore=ts)
        scan = w.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        tf_static = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts, latching=1)
        w.write(tf_static, START_NS, M.tf_message([M.tf(START_NS, "base_link", "velodyne", [0.0, 0.0, lidar_z])]))
        if camera_info:
            info = w.add_connection("/camera/rgb/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts, latching=1)
            w.write(info, START_NS, M.camera_info(START_NS, cam))
        events = sorted([(START_NS + int(i * 1e8), "odom", i) for i in range(int(seconds * 10) + 1)]
                        + [(START_NS + 30_000_000 + int(i * 1e8), "scan", i) for i in range(int(seconds * 10))]
                        + [(START_NS + 10_000_000 + int(i * 1e9 / 15), "image", i) for i in range(int(seconds * 15))])
        for ns, kind, seq in events:
            if kind == "odom":
                w.write(odom, ns, M.odometry(ns, seq, 0.0, 0.0, 0.0, 0.0, 0.0))
            elif kind == "image":
                w.write(image, ns, M.image(ns, seq, jpeg.tobytes()))
            else:
                msg = T["sensor_msgs/msg/PointCloud2"](header=M.header(ns, "velodyne", seq), height=1, width=len(cloud), fields=fields,
                                                       is_bigendian=False, point_step=16, row_step=16 * len(cloud),
                                                       data=np.frombuffer(cloud.tobytes(), np.uint8), is_dense=True)
                w.write(scan, ns, M.ser(msg, "sensor_msgs/msg/PointCloud2"))
    return {"ground_z": float(sample["bottom"][2]), "ground": [float(sample["bottom"][0]), float(sample["bottom"][1])], "box": sample["meta"]["label"]["bbox"], "camera": cam,
            "person_points": int(len(sample["person"])), "lidar_z": float(lidar_z)}
