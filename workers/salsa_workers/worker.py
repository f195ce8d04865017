"""The worker process: takes work items over zenoh, returns results.

Key expressions (dataset_schema/SPEC.md, "Work protocol"), for a job name J and worker id W:
- `salsa/J/alive/W`: a liveliness token, declared once the models are loaded: the worker is
  ready, and it disappears when the worker's session ends (exit, crash, lost link);
- `salsa/J/worker/W/work`: a queryable; a query's payload is an encoded `WorkItem`, the reply
  an encoded `WorkResult`. Items are processed one at a time, in arrival order.
- `salsa/J/progress/W`: heartbeats, every `HEARTBEAT_SECS` while the worker lives and at the
  start of each item; the payload is the id of the item in progress (empty between items).
  The orchestrator keeps an item's lease while they come, so a slow frame is not a lost one.
- `salsa/J/nearby`: the orchestrator's queryable of the items' nearby frames, whose bytes a
  work item leaves out: a worker asks (`<item id>/<k>`) only when it removes someone.

A bad item (bytes that do not decode, an image that does not decode, a failure in a model)
gets a `WorkResult` with status ERROR and the reason; the worker goes on.
"""

from __future__ import annotations

import copy
import json
import os
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any, cast

import cv2
import numpy as np

from . import _codec
from .models import scene
from .relevance import CameraModel, RelevanceConfig

STATUS = {name: code for code, name in enumerate(_codec.STATUS_NAMES)}
# How long a worker waits for the orchestrator to send a nearby frame's bytes.
NEARBY_TIMEOUT_S = 30.0


class NearbyFrames(Sequence):
    """A work item's nearby frames as (stamp, BGR image), in its order. Their bytes come with
    the item or, where the item leaves them out (SPEC.md, "Work protocol"), from `fetch`
    (`<item id>/<k>` -> bytes) on first use: most frames remove nobody and never need them. A
    frame that cannot be had is an error of the item, never a removal made without it."""

    def __init__(self, item: _codec.WorkItem, fetch: Callable[[str], bytes] | None):
        self._item_id, self._entries, self._fetch = item["item_id"], item["nearby"], fetch
        self._frames: list[tuple[int, np.ndarray | None]] | None = None

    def __len__(self) -> int:
        return len(self._entries)

    def __getitem__(self, k):
        return self.frames()[k]

    def __iter__(self):
        return iter(self.frames())

    def frames(self) -> list[tuple[int, np.ndarray | None]]:
        if self._frames is None:
            out = []
            for k, n in enumerate(self._entries):
                data = n["image"]
                if not data:
                    if self._fetch is None:
                        raise RuntimeError(f"{self._item_id}: nearby frame {k} (stamp {n['stamp_ns']}) came without its bytes, and this worker has no orchestrator to ask")
                    data = self._fetch(f"{self._item_id}/{k}")
                out.append((n["stamp_ns"], cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)))
            self._frames = out
        return self._frames


def nearby_fetcher(session, job: str, timeout_s: float = NEARBY_TIMEOUT_S) -> Callable[[str], bytes]:
    """Asks the orchestrator of `job` for a nearby frame's bytes (`<item id>/<k>`)."""
    key = f"salsa/{job}/nearby"

    def fetch(request: str) -> bytes:
        for reply in session.get(key, payload=request.encode(), timeout=timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            why = reply.err.payload.to_bytes().decode(errors="replace") if reply.err is not None else "an empty reply"
            raise RuntimeError(f"nearby frame {request}: the orchestrator says: {why}")
        raise RuntimeError(f"nearby frame {request}: no answer on {key} within {timeout_s:g} s")

    return fetch


def zenoh_config(connect=(), listen=(), mode: str = "peer", file: str | None = None):
    """`file` (zenoh JSON5: TLS, authentication) if given, then the mode and endpoints on top,
    as the orchestrator does (pipeline/src/net.rs)."""
    import zenoh

    conf = zenoh.Config.from_file(file) if file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    # Only the endpoints given: no multicast or gossip scouting.
    for key, value in _codec.ZENOH_SESSION_SETTINGS:
        conf.insert_json5(key, value)
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


class Heartbeat:
    """Says that the worker is alive, and which item it is working on, every `interval_s` on
    its progress key (from a thread of its own, so a long model call does not silence it)."""

    def __init__(self, interval_s: float = _codec.HEARTBEAT_SECS):
        self.interval_s = interval_s
        self.item = ""
        self._lock = threading.Lock()
        self._stopped = threading.Event()
        self._paused = False
        self._publisher = None
        self._thread: threading.Thread | None = None

    def start(self, session, key: str) -> None:
        self._publisher = session.declare_publisher(key)
        self._thread = threading.Thread(target=self._run, name="heartbeat", daemon=True)
        self._thread.start()

    def working_on(self, item_id: str) -> None:
        """Names the item in progress ('' between items), and says so at once."""
        self.item = item_id
        self.beat()

    def beat(self) -> None:
        with self._lock:
            if self._publisher is not None and not self._paused:
                self._publisher.put(self.item.encode())

    def pause(self) -> None:
        """No more beats: what a frozen process looks like (salsa_testkit.faulty_worker)."""
        with self._lock:
            self._paused = True

    def _run(self) -> None:
        while not self._stopped.wait(self.interval_s):
            self.beat()

    def stop(self) -> None:
        self._stopped.set()
        if self._thread is not None:
            self._thread.join()
        with self._lock:
            if self._publisher is not None:
                self._publisher.undeclare()
                self._publisher = None


class Worker:
    """`identity` (identity.worker_identity of the worker's config) goes into every pair id,
    and an item whose build expects another identity is refused, saying what differs."""

    def __init__(self, generator, worker_id: str, identity: dict | None = None):
        from . import identity as ident

        self.generator = generator
        self.worker_id = worker_id
        self.heartbeat = Heartbeat()
        self.identity = identity
        self.identity_digest = ident.digest(identity) if identity is not None else None
        generator.identity = self.identity_digest
        # Where the nearby frames a work item leaves out come from (set by `serve`).
        self.fetch_nearby: Callable[[str], bytes] | None = None

    def _error(self, item_id: str, reason: str) -> bytes:
        return _codec.encode_work_result({"item_id": item_id, "worker_id": self.worker_id, "status": STATUS["error"], "reason": reason,
                                          "people": [], "backends_json": "{}", "timings_json": "{}", "pairs": []})

    def process(self, payload: bytes) -> bytes:
        """The encoded result of one encoded work item. Never raises."""
        started = time.perf_counter()
        try:
            item = _codec.decode_work_item(payload)
        except Exception as e:  # noqa: BLE001  (any bad input becomes an error result)
            return self._error("", f"malformed work item ({len(payload)} bytes): {e}")
        item_id = item["item_id"]
        self.heartbeat.working_on(item_id)
        try:
            img = cv2.imdecode(np.frombuffer(item["image"], np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                return self._error(item_id, f"{item['bag']} frame {item['frame_index']}: the {item['image_format']} image ({len(item['image'])} bytes) does not decode")
            camera = CameraModel.from_work_item(item["camera"])
            if (img.shape[1], img.shape[0]) != (camera.width, camera.height):
                camera = camera.scaled(img.shape[1], img.shape[0])
            options = json.loads(item["options_json"] or "{}")
            expected = options.get("identity")
            if expected is not None and self.identity is not None:
                from . import identity as ident

                if ident.digest(expected) != self.identity_digest:
                    what = "; ".join(ident.differences(expected, self.identity)[:8])
                    return self._error(item_id, f"{_codec.IDENTITY_MISMATCH}: this worker would make other pixels than the build's workers: {what}")
            gen = self.generator
            if options.get("relevance"):
                gen = _with_relevance(gen, RelevanceConfig(**options["relevance"]))
            points = np.stack([np.asarray(item["obstacles_x"], np.float64), np.asarray(item["obstacles_y"], np.float64)], axis=1)
            nearby = NearbyFrames(item, self.fetch_nearby)
            r = gen.run(img, item["waypoints"], camera, item["bag"], item["frame_index"], item["stamp_ns"], item["dataset_seed"], points,
                        people_only=bool(options.get("people_only")), jpeg_quality=scene.jpeg_quality(item["image"]), nearby=nearby)
            result = result_dict(item_id, self.worker_id, r, gen.backends(), img, whole_frame=bool(options.get("whole_frame_patches")))
            # `handle`: all of this item's time in the worker but the final encode, for the
            # orchestrator's account of its own overhead (bench/build_bench.py).
            timings = json.loads(result["timings_json"])
            timings["handle"] = round(time.perf_counter() - started, 4)
            result["timings_json"] = json.dumps(timings, sort_keys=True)
            return _codec.encode_work_result(result)
        except Exception as e:  # noqa: BLE001
            return self._error(item_id, f"processing failed: {type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}")


def _with_relevance(gen, relevance):
    """The generator with the work item's relevance thresholds, every other setting its own (a
    copy made field by field had lost the leftover-limbs check)."""
    out = copy.copy(gen)
    out.relevance = relevance
    return out


def png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    assert ok
    return buf.tobytes()


def patch_rect(original: np.ndarray, edited: np.ndarray, mask: np.ndarray, boxes) -> tuple[int, int, int, int]:
    """The rectangle a pair's edit is stored in (SPEC.md, "Pairs"): it holds every pixel the
    edit changed, the edit mask grown by verification's dilation and the edited people's
    boxes, clipped to the image. (x, y, width, height)."""
    height, width = mask.shape[:2]
    grow = _codec.VERIFY_DILATE_PX
    rects = []
    diff = cv2.absdiff(original, edited)
    # The changed pixels' columns from one pass over the channels side by side.
    channels = diff.shape[2] if diff.ndim == 3 else 1
    bx, by, bw, bh = cv2.boundingRect(np.ascontiguousarray(diff).reshape(height, width * channels))
    if bw and bh:
        rects.append((bx // channels - grow, by - grow, (bx + bw - 1) // channels + 1 + grow, by + bh + grow))
    mx, my, mw, mh = cv2.boundingRect(mask)
    if mw and mh:
        rects.append((mx - grow, my - grow, mx + mw + grow, my + mh + grow))
    for x0, y0, x1, y1 in boxes:
        rects.append((int(np.floor(x0)), int(np.floor(y0)), int(np.ceil(x1)), int(np.ceil(y1))))
    x0, y0 = max(0, min(r[0] for r in rects)), max(0, min(r[1] for r in rects))
    x1, y1 = min(width, max(r[2] for r in rects)), min(height, max(r[3] for r in rects))
    return x0, y0, max(1, x1 - x0), max(1, y1 - y0)


def wire_pair(p, patch: tuple[int, int, int, int], patch_png: bytes, mask_png: bytes) -> _codec.Pair:
    """A generator's pair as the declared `salsa_msgs/Pair`: every declared field
    (`_codec.PAIR_KEYS`) from the pair's attribute of the same name, as a plain Python value;
    these few from the shape they have here (none is the empty string, the saliency a dict,
    the images as encoded)."""
    shaped: dict[str, Any] = {
        "category": p.category or "", "contrast": p.contrast or "", "prompt_id": p.prompt_id or "", "prompt_version": p.prompt_version or "",
        "drop_reason": p.drop_reason or "", "attributes": list(p.attributes), "boxes": [[float(v) for v in b] for b in p.boxes],
        "path_distance": [float(d) for d in p.path_distance], "saliency_person": float(p.saliency.get("person", 0.0)),
        "saliency_edited": float(p.saliency.get("edited", 0.0)), "patch": patch, "patch_png": patch_png, "mask_png": mask_png,
    }
    plain = lambda v: v.item() if isinstance(v, np.generic) else v  # noqa: E731
    return cast("_codec.Pair", {k: shaped[k] if k in shaped else plain(getattr(p, k)) for k in _codec.PAIR_KEYS})


def result_dict(item_id: str, worker_id: str, r, backends: dict, original: np.ndarray, whole_frame: bool = False) -> _codec.WorkResult:
    """The work result of a generator's run on `original`: each verified pair's edit as its
    patch (the whole frame with `whole_frame`, for a 1.1 build)."""
    pairs: list[_codec.Pair] = []
    for p in r.pairs + r.dropped:
        patch, patch_png, mask_png = (0, 0, 0, 0), b"", b""
        if p.verified:
            height, width = p.mask.shape[:2]
            patch = (0, 0, width, height) if whole_frame else patch_rect(original, p.edited, p.mask, p.boxes)
            x, y, w, h = patch
            patch_png, mask_png = png(p.edited[y:y + h, x:x + w]), png(p.mask[y:y + h, x:x + w])
        pairs.append(wire_pair(p, patch, patch_png, mask_png))
    status = STATUS["pairs"] if r.reason is None else STATUS[r.reason]
    return {"item_id": item_id, "worker_id": worker_id, "status": status, "reason": r.reason or "",
            "people": [d.to_json() for d in r.people], "backends_json": json.dumps(backends, sort_keys=True),
            "timings_json": json.dumps({k: round(v, 4) for k, v in r.timings.items()}, sort_keys=True), "pairs": pairs}


def serve(worker: Worker, *, job: str, connect=(), listen=(), mode: str = "peer", max_items: int | None = None,
          exit_with_parent: bool = False, zenoh_config_file: str | None = None, connect_timeout_s: float = 60.0,
          respond: Callable[[bytes], list[bytes]] | None = None):
    """Answers work items until interrupted (or `max_items`). `respond` turns a query's
    payload into its replies; by default the one result of `worker.process`."""
    respond = respond or (lambda payload: [worker.process(payload)])
    if exit_with_parent:
        watch_parent(worker.worker_id)
    session = open_session(lambda: zenoh_config(connect, listen, mode, zenoh_config_file), connect, connect_timeout_s)
    worker.fetch_nearby = nearby_fetcher(session, job)
    queryable = session.declare_queryable(f"salsa/{job}/worker/{worker.worker_id}/work")
    token = session.liveliness().declare_token(f"salsa/{job}/alive/{worker.worker_id}")
    worker.heartbeat.start(session, f"salsa/{job}/progress/{worker.worker_id}")
    print(json.dumps({"ready": worker.worker_id, "job": job, "zid": str(session.zid())}), flush=True)
    done = 0
    try:
        while max_items is None or done < max_items:
            # Blocking (Ctrl-C still interrupts it): a poll's sleep between items would idle
            # the worker whenever its queue runs dry, a bubble per item at a thousand a second.
            q = queryable.recv()
            payload = q.payload.to_bytes() if q.payload is not None else b""
            for out in respond(payload):
                q.reply(q.key_expr, out)
            q.drop()
            worker.heartbeat.working_on("")
            done += 1
    except KeyboardInterrupt:
        pass
    finally:
        worker.heartbeat.stop()
        token.undeclare()
        queryable.undeclare()
        session.close()


def watch_parent(worker_id: str, poll_s: float = 0.25) -> None:
    """Ends this process as soon as the one that started it is gone, even in the middle of an
    item or with more items already received: their orchestrator died with their results (it
    journals only what it receives), and a worker computing for nobody holds a GPU."""
    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(poll_s)
        log(f"worker {worker_id}: the process that started it is gone; exiting")
        os._exit(0)

    threading.Thread(target=watch, name="watch-parent", daemon=True).start()


def open_session(make_config, connect, timeout_s: float):
    """A zenoh session, trying again for up to timeout_s while the endpoints cannot be
    reached: workers may start before their router or orchestrator, or while a link is down."""
    import zenoh

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(make_config())  # a config is used up by one open
        except zenoh.ZError as e:
            if time.monotonic() >= deadline:
                raise RuntimeError(f"cannot reach {', '.join(connect) or 'the endpoints'} after {timeout_s:g} s: {e}") from e
            log(f"cannot reach {', '.join(connect)} yet ({e}); trying again")
            time.sleep(1.0)


def default_worker_id() -> str:
    return f"{socket.gethostname()}-{os.getpid()}"


def log(*a):
    print(*a, file=sys.stderr, flush=True)
