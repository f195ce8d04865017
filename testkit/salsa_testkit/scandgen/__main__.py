"""python -m salsa_workers.scandgen OUT.bag [options]: write a SCAND-format test bag."""

import argparse
import json
import time

from .bag import generate


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m salsa_workers.scandgen", description=__doc__)
    ap.add_argument("out", help="bag to write (its ground truth goes to OUT.world.json)")
    ap.add_argument("--robot", choices=["jackal", "spot"], default="jackal")
    ap.add_argument("--scenario", choices=["sidewalk", "scand", "crossing", "corridor", "panel"], default="sidewalk",
                    help="scand: people where SCAND's that matter are, most 6-15 m ahead")
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--compression", choices=["none", "bz2", "lz4", "lz4-rosbags"], default="none",
                    help="lz4: as `rosbag record` writes it (independent 1 MiB blocks); lz4-rosbags: rosbags' own writer (linked 64 KiB blocks)")
    ap.add_argument("--lidar", choices=["points", "packets", "packets-dual", "none"], default="points")
    ap.add_argument("--camera-rate", type=float, default=30.0)
    ap.add_argument("--no-tf", action="store_true", help="record no /tf or /tf_static (the profile's mount applies)")
    ap.add_argument("--noise", type=float, default=0.0, help="LiDAR range noise, standard deviation in metres")
    ap.add_argument("--jpeg-quality", type=int, default=85)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    t0 = time.time()
    truth = generate(a.out, robot=a.robot, scenario=a.scenario, seconds=a.seconds, compression=a.compression, lidar=a.lidar,
                     camera_rate=a.camera_rate, tf=not a.no_tf, noise=a.noise, jpeg_quality=a.jpeg_quality, seed=a.seed)
    print(json.dumps({"bag": a.out, "robot": truth["robot"], "seconds": a.seconds, "generated_in_s": round(time.time() - t0, 2)}))


if __name__ == "__main__":
    main()
