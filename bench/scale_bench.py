"""Scale benchmark of the Rust side of `salsa build`: the real orchestrator, zenoh, journal,
assembly, report and reader at 1k, 10k and 100k work items, with workers that answer at once
(salsa_testkit.instant_worker: real zenoh loop, identity and codec; results of real size).

    python bench/scale_bench.py [--sizes 1000,10000,100000] [--workers 2] [--max-in-flight N] [--keep DIR]

Input: one generated SCAND-format Jackal bag of 240 s (3 Hz camera, 10 Hz VLP-16 clouds,
lz4), about SCAND's mean bag length, linked under as many names as the size needs (SCAND has
138 bags; 100k items take 139 of these). Every camera frame is a work item.

For each size, printed beside the targets:
  items/s           items journaled over the time from the first item sent to the last result
  cpu ms            the orchestrator's CPU time per item over that time (user + system)
  wrk ms            the workers' CPU time per item, all of them over their whole lives (start-up
                    included): with the orchestrator's, what the machine's cores share
  orch. RSS         peak resident memory of `salsa build` while it orchestrates (sampled)
  journal           bytes of DATASET/.build when the last result is in
  resume            a second build interrupted (SIGINT) at half its items, then run again:
                    seconds from its start to its first item sent
  assemble          seconds from the last result to the process's exit (pairs.mcap, metadata),
                    and peak RSS over that time
  label             seconds and peak RSS before the first item (labelling the bags, items)
  report            `salsa report DATASET`: seconds and peak RSS
  reader            the Python reader: open seconds, and mean ms of 200 random pair fetches
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SALSA = ROOT / "target" / "release" / "salsa"
PY = sys.executable
OUT = ROOT / "bench" / "out"
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "workers"), str(ROOT / "testkit")]))


def template_bag() -> Path:
    p = OUT / "scale-240s-3hz.bag"
    if not p.exists():
        OUT.mkdir(parents=True, exist_ok=True)
        t = time.time()
        subprocess.run([PY, "-m", "salsa_testkit.scandgen", str(p), "--robot", "jackal", "--scenario", "sidewalk", "--seconds", "240",
                        "--compression", "lz4", "--lidar", "points", "--camera-rate", "3"], check=True, env=ENV, stdout=subprocess.DEVNULL)
        print(f"generated {p.name}: {p.stat().st_size / 1e6:.0f} MB in {time.time() - t:.0f} s", flush=True)
    return p


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_of(pid: int, kind: str = "VmRSS") -> int:
    """Resident bytes of a process: VmRSS, or RssAnon (its own memory, without the pages of
    files it maps, which the kernel can drop at will)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(kind + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def cpu_seconds(pid: int) -> float:
    """User and system CPU seconds a process has used so far."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def dir_bytes(p: Path) -> int:
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) if p.exists() else 0


# How `salsa build -v` names an event on its JSON line (keys sorted, no spaces).
EVENT_KEY = '"event":"'


class Build:
    """One `salsa build` with instant workers: its events as they come, with the wall time
    of each, and its resident memory sampled by phase."""

    def __init__(self, bags: list[Path], out: Path, workers: int, job: str, stop_after: int | None = None, max_in_flight: int | None = None):
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        cfg = out.parent / f"{job}.toml"
        flight = f"max_in_flight = {max_in_flight}\n" if max_in_flight else ""
        cfg.write_text(f'[build]\njob = "{job}"\nlisten = ["{endpoint}"]\n{flight}')
        self.t0 = time.perf_counter()
        self.proc = subprocess.Popen([str(SALSA), "build", *map(str, bags), "--out", str(out), "--workers", "0", "-v", "--config", str(cfg)],
                                     stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=dict(ENV, SALSA_PYTHON=PY))
        self.workers = [subprocess.Popen([PY, "-m", "salsa_testkit.instant_worker", "--connect", endpoint, "--job", job, "--threads", "1"],
                                         env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(workers)]
        # Each event's first and last wall time: the bench shares the cores with what it
        # measures, so it reads an event's name off its line and parses only `start` whole.
        self.first_at: dict[str, float] = {}
        self.last_at: dict[str, float] = {}
        self.phase = "label"
        self.peak = {"label": 0, "orchestrate": 0, "assemble": 0}
        self.peak_anon = dict(self.peak)
        self.journal_at_end = 0
        self.out = out
        self.stop_after = stop_after
        self.results = 0
        self.tail: list[str] = []
        sampler = threading.Thread(target=self._sample, daemon=True)
        sampler.start()
        for line in self.proc.stderr:  # type: ignore[union-attr]
            now = time.perf_counter() - self.t0
            if not line.startswith("{"):
                self.tail = (self.tail + [line])[-20:]
                continue
            at = line.find(EVENT_KEY)
            event = line[at + len(EVENT_KEY):line.find('"', at + len(EVENT_KEY))] if at >= 0 else ""
            self.first_at.setdefault(event, now)
            self.last_at[event] = now
            if event == "send" and self.phase == "label":
                self.phase = "orchestrate"
                self.cpu_at_first_send = cpu_seconds(self.proc.pid)
            if event == "result":
                self.results += 1
                if self.results == self.total:
                    self.orchestration_cpu = cpu_seconds(self.proc.pid) - self.cpu_at_first_send
                    self.journal_at_end = dir_bytes(out / ".build")
                    self.phase = "assemble"
                if self.stop_after is not None and self.results == self.stop_after:
                    self.proc.send_signal(signal.SIGINT)
            if event == "start":
                self.total = json.loads(line)["to_do"]
        self.code = self.proc.wait()
        self.wall = time.perf_counter() - self.t0
        self.workers_cpu = sum(cpu_seconds(w.pid) for w in self.workers)
        for w in self.workers:
            w.terminate()
        for w in self.workers:
            w.wait()

    total = 1 << 62
    cpu_at_first_send = 0.0
    orchestration_cpu = 0.0

    def _sample(self):
        while self.proc.poll() is None:
            self.peak[self.phase] = max(self.peak[self.phase], rss_of(self.proc.pid))
            self.peak_anon[self.phase] = max(self.peak_anon[self.phase], rss_of(self.proc.pid, "RssAnon"))
            time.sleep(0.05)

    def first(self, name: str) -> float:
        return self.first_at[name]

    def last(self, name: str) -> float:
        return self.last_at[name]

    def check(self):
        if self.code != 0:
            sys.exit(f"salsa build exited {self.code}:\n{''.join(self.tail)}")


def timed(cmd: list[str], env=None, ok=(0,)) -> tuple[float, int, str]:
    t = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    _, status, ru = os.wait4(p.pid, 0)
    out = p.stdout.read().decode()  # type: ignore[union-attr]
    err = p.stderr.read().decode()  # type: ignore[union-attr]
    if os.waitstatus_to_exitcode(status) not in ok:
        sys.exit(f"{' '.join(cmd)} failed:\n{err[-2000:]}")
    return time.perf_counter() - t, ru.ru_maxrss * 1024, out


READER = """
import json, random, sys, time
t = time.perf_counter()
from salsa_workers.reader import open_dataset
pairs = open_dataset(sys.argv[1]).pairs()
n = len(pairs)
opened = time.perf_counter() - t
rng = random.Random(0)
picks = [rng.randrange(n) for _ in range(200)]
t = time.perf_counter()
for i in picks:
    assert pairs[i]["pair_id"]
print(json.dumps({"open_s": opened, "fetch_ms": (time.perf_counter() - t) / len(picks) * 1e3, "pairs": n}))
"""


def main():
    global SALSA
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1000,10000,100000")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--max-in-flight", type=int, help="[build] max_in_flight (default: the config's)")
    ap.add_argument("--salsa", default=str(SALSA), help="the salsa binary (default: this checkout's release build)")
    ap.add_argument("--keep", help="keep the datasets in this folder (default: a folder under bench/out, removed)")
    a = ap.parse_args()
    SALSA = Path(a.salsa)
    if not SALSA.exists():
        sys.exit(f"{SALSA} missing: run bash scripts/setup.sh")
    template = template_bag()
    work = Path(a.keep) if a.keep else OUT / "scale"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    probe = work / "probe"
    _, _, _ = timed([str(SALSA), "label", str(template), "--out", str(probe)])
    meta = json.loads(timed([str(SALSA), "inspect", "meta", str(probe), "--json"])[2])
    per_bag = sum(b["frames"] for b in meta["bags"])
    print(f"template: {template.name}, {template.stat().st_size / 1e6:.0f} MB, {per_bag} frames")

    rows = []
    for size in [int(s) for s in a.sizes.split(",") if s]:
        n_bags = -(-size // per_bag)
        bag_dir = work / f"bags-{size}"
        bag_dir.mkdir()
        bags = []
        for k in range(n_bags):
            b = bag_dir / f"scale_{k:03d}.bag"
            os.link(template, b)
            bags.append(b)
        full = Build(bags, work / f"ds-{size}", a.workers, f"scale{size}", max_in_flight=a.max_in_flight)
        full.check()
        items = full.results
        window = full.last("result") - full.first("send")
        ds = work / f"ds-{size}"

        half = Build(bags, work / f"half-{size}", a.workers, f"half{size}", stop_after=items // 2, max_in_flight=a.max_in_flight)
        resumed = Build(bags, work / f"half-{size}", a.workers, f"half{size}", max_in_flight=a.max_in_flight)
        resumed.check()
        resume_s = resumed.first("send")

        report_s, report_rss, _ = timed([str(SALSA), "report", str(ds), "--out", str(work / f"report-{size}")], ok=(0, 1))  # 1: checks failed
        reader = json.loads(timed([PY, "-c", READER, str(ds)], env=ENV)[2])
        rows.append({
            "size": size, "items": items, "bags": n_bags, "items_per_s": items / window, "orch_rss": full.peak["orchestrate"],
            "orch_anon": full.peak_anon["orchestrate"], "orch_cpu_ms": 1e3 * full.orchestration_cpu / items,
            "workers_cpu_ms": 1e3 * full.workers_cpu / items, "label_anon": full.peak_anon["label"],
            "journal": full.journal_at_end, "resume_s": resume_s, "resumed_items": resumed.results, "half_code": half.code,
            "assemble_s": full.wall - full.last("result"), "assemble_rss": full.peak["assemble"], "label_s": full.first("send"),
            "label_rss": full.peak["label"], "report_s": report_s, "report_rss": report_rss, "pairs_mcap": (ds / "pairs.mcap").stat().st_size,
            "open_s": reader["open_s"], "fetch_ms": reader["fetch_ms"], "pairs": reader["pairs"],
            "frames_mcap": (ds / "frames.mcap").stat().st_size,
        })
        r = rows[-1]
        print(f"{size}: {items} items from {n_bags} bags, {r['pairs']} pairs; {r['items_per_s']:.0f} items/s, orchestrator {r['orch_rss'] / 1e6:.0f} MB, "
              f"resume {r['resume_s']:.2f} s ({r['resumed_items']} left), assemble {r['assemble_s']:.2f} s", flush=True)
        for d in [bag_dir, work / f"half-{size}"] + ([] if a.keep else [ds, work / f"report-{size}"]):
            shutil.rmtree(d, ignore_errors=True)

    (OUT / "scale_bench.json").write_text(json.dumps(rows, indent=1))  # for bench/paper_scale.py
    mb = 1e6
    print()
    print(f"{'items':>8}{'items/s':>9}{'cpu ms':>7}{'wrk ms':>7}{'orch MB':>9}{'anon MB':>9}{'journal MB':>11}{'resume s':>9}{'assem s':>9}{'assem MB':>9}"
          f"{'label s':>9}{'label MB':>9}{'report s':>9}{'report MB':>10}{'open s':>8}{'fetch ms':>9}{'pairs MB':>9}")
    for r in rows:
        print(f"{r['items']:8d}{r['items_per_s']:9.0f}{r['orch_cpu_ms']:7.2f}{r['workers_cpu_ms']:7.2f}{r['orch_rss'] / mb:9.0f}{r['orch_anon'] / mb:9.0f}{r['journal'] / mb:11.1f}{r['resume_s']:9.2f}{r['assemble_s']:9.2f}"
              f"{r['assemble_rss'] / mb:9.0f}{r['label_s']:9.1f}{r['label_rss'] / mb:9.0f}{r['report_s']:9.2f}{r['report_rss'] / mb:10.0f}"
              f"{r['open_s']:8.2f}{r['fetch_ms']:9.2f}{r['pairs_mcap'] / mb:9.0f}")
    print("targets: orchestrator < 300 MB at 100k and flat in items; >= 2,000 items/s; resume < 10 s at 100k; every stage linear or better")
    if len(rows) >= 2:
        a0, a1 = rows[0], rows[-1]
        k = a1["items"] / a0["items"]
        print(f"growth from {a0['items']} to {a1['items']} items ({k:.0f}x):")
        for key, name in [("orch_rss", "orchestrator RSS"), ("orch_anon", "orchestrator anon"), ("label_anon", "labelling anon"), ("journal", "journal bytes"), ("resume_s", "resume"), ("assemble_s", "assembly time"),
                          ("assemble_rss", "assembly RSS"), ("report_s", "report time"), ("report_rss", "report RSS"), ("open_s", "reader open"),
                          ("fetch_ms", "reader fetch")]:
            print(f"  {name:18} x{a1[key] / a0[key] if a0[key] else float('nan'):.1f}")


if __name__ == "__main__":
    main()
