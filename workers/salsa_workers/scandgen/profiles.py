"""Robot profiles as the ``salsa`` orchestrator defines them (``salsa config --json`` prints
the same values; a test checks that they agree)."""

PROFILES = {
    "jackal": {
        "name": "jackal",
        "camera_topics": ["/camera/rgb/image_raw/compressed", "/left/image_color/compressed"],
        "odometry_topics": ["/jackal_velocity_controller/odom"],
        "lidar_topics": ["/velodyne_points", "/velodyne_packets"],
        "base_frame": "base_link",
        "lidar_mount": {"xyz": [0.22, 0.0, 0.38], "rpy": [0.0, 0.0, 0.0]},
        "base_height_m": 0.0635,
        "footprint": {"x_min": -0.21, "x_max": 0.21, "y_min": -0.155, "y_max": 0.155},
        "camera": {
            "width": 1280, "height": 720, "fx": 640.0, "fy": 640.0, "cx": 640.0, "cy": 360.0,
            "mount": {"xyz": [0.25, 0.0, 0.45], "rpy": [0.0, 0.0, 0.0]},
        },
    },
    "spot": {
        "name": "spot",
        "camera_topics": ["/image_raw/compressed"],
        "odometry_topics": ["/odom"],
        "lidar_topics": ["/velodyne_points", "/velodyne_packets"],
        "base_frame": "base_link",
        "lidar_mount": {"xyz": [0.0, 0.0, 0.86], "rpy": [0.0, 0.0, 0.0]},
        "base_height_m": 0.48,
        "footprint": {"x_min": -0.55, "x_max": 0.55, "y_min": -0.25, "y_max": 0.25},
        "camera": {
            "width": 1280, "height": 720, "fx": 640.0, "fy": 640.0, "cx": 640.0, "cy": 360.0,
            "mount": {"xyz": [0.35, 0.0, 0.30], "rpy": [0.0, 0.0, 0.0]},
        },
    },
}
