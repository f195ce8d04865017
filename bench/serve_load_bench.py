"""Load on `salsa serve`: 64 concurrent clients (each its own zenoh session, over TCP on
loopback) sending filter queries (`salsa/NAME/pairs?kind=object;limit=L;offset=O`), against
the issue's bound: server RSS under 500 MB and no failed query other than the "server busy"
replies it counts. Two server settings in one run: the default pool and queue, and a queue so
small that the overload path is taken.

    python bench/serve_load_bench.py [--dataset DIR] [--clients 64] [--rounds 4] [--limit 8]

Without --dataset a bag is generated and built with two local workers first. Every request
goes to 127.0.0.1 only, a bounded number of times.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import random
import socket
import statistics
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from serve_bench import build_dataset  # bench/ is the script's own folder

from salsa_testkit.people import default_video

os.environ.setdefault("SALSA_PERSON_BANK", str(default_video()))

ROOT = Path(__file__).resolve().parents[1]
SALSA = ROOT / "target" / "release" / "salsa"
PROCESSES = 4


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def client_process(endpoint: str, threads: int, rounds: int, limit: int, pairs: int, seed: int, out) -> None:
    import zenoh

    results: list[dict] = []
    lock = threading.Lock()
    start = threading.Barrier(threads)

    def client(k: int) -> None:
        rng = random.Random(seed * 1000 + k)
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        with zenoh.open(conf) as s:
            start.wait()
            for _ in range(rounds):
                offset = rng.randrange(max(1, pairs - limit))
                t = time.perf_counter()
                ok, nbytes, busy, other = 0, 0, 0, []
                for r in s.get(f"salsa/bench/pairs?kind=object;limit={limit};offset={offset}", timeout=60.0,
                               consolidation=zenoh.ConsolidationMode.NONE):
                    if r.ok is not None:
                        ok += 1
                        nbytes += len(r.ok.payload.to_bytes())
                    else:
                        why = r.err.payload.to_bytes().decode(errors="replace")
                        if why.startswith("server busy"):
                            busy += 1
                        else:
                            other.append(why)
                with lock:
                    results.append({"s": time.perf_counter() - t, "ok": ok, "bytes": nbytes, "busy": busy, "errors": other,
                                    "expected": min(limit, pairs - offset)})

    ts = [threading.Thread(target=client, args=(k,)) for k in range(threads)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    out.put(results)


def server_status(pid: int) -> dict[str, int]:
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        k, _, v = line.partition(":")
        if k in ("VmRSS", "VmHWM", "Threads"):
            fields[k] = int(v.split()[0])
    return fields


def run(ds: Path, work: Path, clients: int, rounds: int, limit: int, pairs: int, serve_conf: str) -> dict:
    conf = work / f"serve-{abs(hash(serve_conf))}.toml"
    conf.write_text(serve_conf)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = subprocess.Popen([str(SALSA), "serve", str(ds), "--listen", endpoint, "--name", "bench", "--config", str(conf)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    line = server.stderr.readline()
    while "ready" not in line:
        assert server.poll() is None, "salsa serve exited"
        line = server.stderr.readline()
    peak_threads, stop = [0], threading.Event()

    def sample() -> None:
        while not stop.is_set():
            peak_threads[0] = max(peak_threads[0], server_status(server.pid)["Threads"])
            time.sleep(0.02)

    sampler = threading.Thread(target=sample)
    sampler.start()
    q: mp.Queue = mp.Queue()
    per = clients // PROCESSES
    t0 = time.perf_counter()
    procs = [mp.Process(target=client_process, args=(endpoint, per, rounds, limit, pairs, i, q)) for i in range(PROCESSES)]
    for p in procs:
        p.start()
    results = [r for _ in procs for r in q.get(timeout=600)]
    wall = time.perf_counter() - t0
    for p in procs:
        p.join(timeout=60)
    status = server_status(server.pid)
    stop.set()
    sampler.join()
    server.terminate()
    server.wait(timeout=30)
    answered = [r for r in results if not r["busy"]]
    failed = [r for r in results if r["errors"] or (not r["busy"] and r["ok"] != r["expected"])]
    lat = sorted(r["s"] for r in answered)
    return {
        "queries": len(results), "answered": len(answered), "busy": sum(1 for r in results if r["busy"]), "failed": len(failed),
        "failures": [r["errors"][:1] or [f"{r['ok']} of {r['expected']} replies"] for r in failed][:3],
        "pairs": sum(r["ok"] for r in results), "mb": sum(r["bytes"] for r in results) / 1e6, "wall": wall,
        "p50": statistics.median(lat) if lat else float("nan"), "p99": lat[min(len(lat) - 1, int(0.99 * len(lat)))] if lat else float("nan"),
        "rss_mb": status["VmHWM"] / 1024, "threads": peak_threads[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset")
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--clients", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--limit", type=int, default=8)
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="salsa-serve-load-"))
    ds = Path(a.dataset) if a.dataset else build_dataset(work, a.seconds)
    pairs = sum(1 for line in subprocess.run([str(SALSA), "inspect", "pairs", str(ds), "--json"], capture_output=True, text=True, check=True).stdout.splitlines()
                if json.loads(line)["kind"] == "object")
    print(f"dataset {ds}: {pairs} object pairs; {a.clients} clients x {a.rounds} filter queries of up to {a.limit} pairs, "
          f"{PROCESSES} client processes, TCP on loopback, {os.cpu_count()} cores")
    print(f"{'server':<34} {'queries':>7} {'answered':>8} {'busy':>5} {'failed':>6} {'pairs/s':>8} {'MB/s':>6} {'p50 s':>7} {'p99 s':>7} {'peak RSS MB':>11} {'threads':>7}")
    for label, conf in (("default [serve] (4/core, queue 64)", ""), ("threads 2, queue 4 (overload)", "[serve]\nthreads = 2\nqueue = 4\n")):
        r = run(ds, work, a.clients, a.rounds, a.limit, pairs, conf)
        print(f"{label:<34} {r['queries']:>7} {r['answered']:>8} {r['busy']:>5} {r['failed']:>6} {r['pairs'] / r['wall']:>8.1f} {r['mb'] / r['wall']:>6.1f} "
              f"{r['p50']:>7.3f} {r['p99']:>7.3f} {r['rss_mb']:>11.1f} {r['threads']:>7}")
        if r["failures"]:
            print("   failures:", r["failures"])
    print("target: peak RSS < 500 MB and no failed query other than the counted 'server busy' replies")


if __name__ == "__main__":
    main()
