"""python -m salsa_workers {worker,local} ...

worker: serve work items over zenoh (see salsa_workers/worker.py for the key expressions).
local:  run the same pipeline on one image or video frame and write what it makes to a
        folder, for tuning the backends.
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path


def _config(path):
    return tomllib.loads(Path(path).read_text()) if path else None


def set_threads(n: int) -> None:
    """At most n threads in OpenCV and in torch (which reads OMP_NUM_THREADS when it is first
    imported, later): several workers on one machine share its cores instead of each
    oversubscribing them."""
    import os

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(n)
    import cv2

    cv2.setNumThreads(n)


def main(argv=None, respond_wrapper=None):
    """`respond_wrapper` (tests only: salsa_testkit.faulty_worker) is given the worker and
    returns how it turns an item into its replies."""
    ap = argparse.ArgumentParser(prog="python -m salsa_workers", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("worker", help="serve work items over zenoh")
    w.add_argument("--connect", action="append", default=[], help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    w.add_argument("--listen", action="append", default=[], help="zenoh endpoint to listen on (repeatable)")
    w.add_argument("--mode", choices=["peer", "client"], default="peer", help="client when joining through a zenohd router")
    w.add_argument("--job", default="default", help="job name: the key space salsa/JOB/...")
    w.add_argument("--id", default=None, help="worker id (default HOST-PID)")
    w.add_argument("--config", help="TOML with [detector], [segmenter], [editor], [relevance], [bank]")
    w.add_argument("--max-items", type=int, default=None, help="exit after this many items (tests)")
    w.add_argument("--zenoh-config", help="zenoh JSON5 configuration file (TLS, authentication); mode and endpoints go on top")
    w.add_argument("--threads", type=int, default=None,
                   help="CPU threads for the models (OpenCV, torch); salsa build gives its N local workers cores/N each")
    w.add_argument("--exit-with-parent", action="store_true", help="exit when the process that started this one dies (salsa build sets it)")
    lo = sub.add_parser("local", help="run the pipeline on an image or a video frame, write outputs to a folder")
    lo.add_argument("input", help="an image, or a video with --frame")
    lo.add_argument("--frame", type=int, default=0, help="frame number of a video")
    lo.add_argument("--out", required=True)
    lo.add_argument("--robot", choices=["jackal", "spot"], default="jackal", help="camera model of this profile, scaled to the image")
    lo.add_argument("--camera", help="JSON camera model instead: width height fx fy cx cy mount_xyz mount_rpy base_height_m")
    lo.add_argument("--waypoints", help="JSON 8 x [x, y, yaw] (default: straight ahead, 0.4 m apart)")
    lo.add_argument("--seed", type=int, default=0)
    lo.add_argument("--config")
    a = ap.parse_args(argv)
    if a.cmd == "worker":
        if not a.connect and not a.listen:
            ap.error("worker: give --connect ENDPOINT (or --listen ENDPOINT)")
        if a.threads:
            set_threads(a.threads)
        from .identity import worker_identity
        from .pipeline import build
        from .worker import Worker, default_worker_id, serve

        config = _config(a.config)
        worker = Worker(build(config), a.id or default_worker_id(), identity=worker_identity(config))
        respond = respond_wrapper(worker) if respond_wrapper else None
        serve(worker, job=a.job, connect=a.connect, listen=a.listen, mode=a.mode, max_items=a.max_items, exit_with_parent=a.exit_with_parent,
              zenoh_config_file=a.zenoh_config, respond=respond)
        return 0
    from .local import run_local

    summary = run_local(a.input, frame=a.frame, out=Path(a.out), robot=a.robot, camera_json=a.camera, waypoints_json=a.waypoints,
                        seed=a.seed, config=_config(a.config))
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
