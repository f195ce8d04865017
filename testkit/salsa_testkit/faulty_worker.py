"""A worker with a fault, for the orchestrator's fault tests: the real pipeline and the real
zenoh worker loop, answering wrongly on purpose.

    python -m salsa_testkit.faulty_worker FAULT [worker options]

FAULT is `hang-after:N` (stop answering after N items, staying alive), `garbage-after:N`
(answer malformed bytes from item N+1 on), `duplicate` (answer every item twice) or
`wrong-ids` (well-formed results whose pair ids are not SPEC.md's: the hex reversed)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

FAULTS = ("hang-after", "garbage-after", "duplicate", "wrong-ids")


def parse_fault(spec: str) -> tuple[str, int]:
    kind, _, n = spec.partition(":")
    if kind not in FAULTS:
        raise ValueError(f"fault {spec!r}: expected hang-after:N, garbage-after:N, duplicate or wrong-ids")
    return kind, int(n or 0)


def faulty(process: Callable[[bytes], bytes], spec: str) -> Callable[[bytes], list[bytes]]:
    """The answers of a worker with this fault, item by item."""
    kind, n = parse_fault(spec)
    done = 0

    def respond(payload: bytes) -> list[bytes]:
        nonlocal done
        if kind == "hang-after" and done >= n:
            while True:  # alive, never answering
                time.sleep(3600)
        out = process(payload)
        if kind == "garbage-after" and done >= n:
            out = b"\x00garbage" + out[:16]
        if kind == "wrong-ids":
            from salsa_workers import _codec

            r = _codec.decode_work_result(out)
            for p in r["pairs"]:
                p["pair_id"] = p["pair_id"][::-1]
            if not r["pairs"] and r["status"] != _codec.STATUS_NAMES.index("error"):
                # A frame without pairs gets one: a dropped pair of a made-up id, so that every
                # result of this worker lies.
                r["pairs"] = [{"pair_id": "0" * 20, "variant": "object-0", "kind": "object", "category": "trash_can", "attributes": [], "contrast": "",
                               "boxes": [[0.0, 0.0, 1.0, 1.0]], "path_distance": [0.5], "saliency_person": 0.0, "saliency_edited": 0.0, "prompt_id": "",
                               "prompt_version": "", "seed": 1, "psnr_outside_mask": 100.0, "seam": 0.0, "verified": False, "drop_reason": "person_still_detected",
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

    return worker_main(["worker", *argv], respond_wrapper=lambda process: faulty(process, spec))


if __name__ == "__main__":
    sys.exit(main())
