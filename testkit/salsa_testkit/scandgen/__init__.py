"""Generator of SCAND-format ROS1 bags of a small world with known geometry.

The world is a sidewalk: a path the robot drives, walls, static obstacles and walking
pedestrians. The bag holds what a SCAND robot records of it: odometry, tf, LiDAR returns
(PointCloud2 or raw VLP-16 packets, with ground, self and no-return points) and camera
images in which real pedestrians cut from ``../shared/data/vtest.avi`` stand where the
world's pedestrians stand, at the scale the robot profile's camera model gives.

``python -m salsa_workers.scandgen --help`` for the command line; ``generate()`` from code.
"""

from .bag import generate  # noqa: F401
from .profiles import PROFILES  # noqa: F401
from .world import Cylinder, Pedestrian, Wall, World, scenario  # noqa: F401
