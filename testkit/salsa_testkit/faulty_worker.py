"""A worker with a fault, for the orchestrator's fault tests: the real pipeline and the real
zenoh worker loop, answering wrongly on purpose.

    python -m salsa_testkit.faulty_worker FAULT [worker options]

FAULT is one of
- `hang-after:N`: after N items, freeze: no answer and no more heartbeats, the process and its
  liveliness token staying (a worker stopped in a debugger, or deadlocked with the GIL held);
- `lie-after:N`: after N items, never answer, its heartbeats naming the item the whole time;
- `slow:SECONDS`: take SECONDS longer over every item, heartbeating all the while (a busy GPU);
- `garbage-after:N`: answer malformed bytes from item N+1 on;
- `duplicate`: answer every item twice;
- `wrong-ids`: well-formed results whose pair ids are not SPEC.md's (the hex reversed)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

FAULTS = ("hang-after", "lie-after", "slow", "garbage-after", "duplicate", "wrong-ids")


def parse_fault(spec: str) -> tuple[str, float]:
    kind, _, n = spec.partition(":")
    if kind not in FAULTS:
        raise ValueError(f"fault {spec!r}: expected hang-after:N, lie-after:N, slow:SECONDS, garbage-after:N, duplicate or wrong-ids")
    return kind, float(n or 0)


def faulty(worker, spec: str) -> Callable[[bytes], list[bytes]]:
    """The answers of `worker` (a salsa_workers.worker.Worker) with this fault, item by item."""
    from salsa_workers import _codec

    kind, n = parse_fault(spec)
    done = 0

    def respond(payload: bytes) -> list[bytes]:
        nonlocal done
        if kind in ("hang-after", "lie-after") and done >= n:
            if kind == "hang-after":
                worker.heartbeat.pause()
            else:
                worker.heartbeat.working_on(_codec.decode_work_item(payload)["item_id"])
            while True:  # alive, never answering
                time.sleep(3600)
        if kind == "slow":
            worker.heartbeat.working_on(_codec.decode_work_item(payload)["item_id"])
            time.sleep(n)
        out = worker.process(payload)
        if kind == "garbage-after" and done >= n:
            out = b"\x00garbage" + out[:16]
        if kind == "wrong-ids":
            r = _codec.decode_work_result(out)
            for p in r["pairs"]:
                p["pair_id"] = p["pair_id"][::-1]
            if not r["pairs"] and r["status"] != _codec.STATUS_NAMES.index("error"):
                # A frame without pairs gets one: a dropped pair of a made-up id, so that every
                # result of this worker lies.
                r["pairs"] = [{"pair_id": "0" * 20, "variant": "object-0", "kind": "object", "category": "trash_can", "attributes": [], "contrast": "",
                               "boxes": [[0.0, 0.0, 1.0, 1.0]], "path_distance": [0.5], "saliency_person": 0.0, "saliency_edited": 0.0, "prompt_id": "",
                               "prompt_version": "", "seed": 1, "psnr_outside_mask": 100.0, "seam": 0.0, "real_fill_share": 0.0, "off_surface_share": 0.0, "cloned_share": 0.0, "verified": False, "drop_reason": "person_still_detected",
                               "patch": (0, 0, 0, 0), "patch_png": b"", "mask_png": b""}]
            out = _codec.encode_work_result(r)
        done += 1
        return [out, out] if kind == "duplicate" else [out]

    return respond


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    spec = argv.pop(0)
    parse_fault(spec)
    from salsa_workers.__main__ import main as worker_main

    return worker_main(["worker", *argv], respond_wrapper=lambda worker: faulty(worker, spec))


if __name__ == "__main__":
    sys.exit(main())
