"""A build across hosts: the orchestrator in one network namespace, a worker in each of two
others, joined through a zenoh router (`salsa router`) in a fourth, over veth pairs with
addresses of this test's own (10.231.x.0/24; nothing is routed out of the namespaces). The
build must give the same pairs as a local build, and cutting one worker host's link mid-build
must lose nothing. Needs root (ip netns); skipped otherwise."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import uuid

import pytest
from conftest import ROOT, salsa_bin
from test_build import config, finish, journaled, pair_content

pytestmark = [pytest.mark.slow, pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None, reason="needs root and iproute2 for ip netns")]


def ip(*args, ns=None):
    cmd = (["ip", "netns", "exec", ns] if ns else []) + list(args)
    subprocess.run(cmd, check=True, capture_output=True)


class Hosts:
    """A hub namespace holding the router, and one namespace per host with a veth to it."""

    def __init__(self, names):
        tag = uuid.uuid4().hex[:6]
        self.hub = f"salsa-hub-{tag}"
        self.ns = {n: f"salsa-{n}-{tag}" for n in names}
        self.addr, self.hub_addr, self.dev = {}, {}, {}
        ip("ip", "netns", "add", self.hub)
        ip("ip", "link", "set", "lo", "up", ns=self.hub)
        for k, n in enumerate(names, start=1):
            ns = self.ns[n]
            ip("ip", "netns", "add", ns)
            ip("ip", "link", "set", "lo", "up", ns=ns)
            host_dev, hub_dev = f"h{k}{tag}", f"b{k}{tag}"
            ip("ip", "link", "add", host_dev, "netns", ns, "type", "veth", "peer", "name", hub_dev, "netns", self.hub)
            ip("ip", "addr", "add", f"10.231.{k}.2/24", "dev", host_dev, ns=ns)
            ip("ip", "addr", "add", f"10.231.{k}.1/24", "dev", hub_dev, ns=self.hub)
            ip("ip", "link", "set", host_dev, "up", ns=ns)
            ip("ip", "link", "set", hub_dev, "up", ns=self.hub)
            self.addr[n], self.hub_addr[n], self.dev[n] = f"10.231.{k}.2", f"10.231.{k}.1", host_dev

    def popen(self, name, cmd, **kw):
        ns = self.hub if name == "hub" else self.ns[name]
        return subprocess.Popen(["ip", "netns", "exec", ns, *map(str, cmd)], **kw)

    def cut(self, name):
        ip("ip", "link", "set", self.dev[name], "down", ns=self.ns[name])

    def close(self):
        for ns in [*self.ns.values(), self.hub]:
            subprocess.run(["ip", "netns", "pids", ns], capture_output=True)
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
            for p in pids:
                subprocess.run(["kill", "-KILL", p], capture_output=True)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


@pytest.fixture
def hosts():
    try:
        h = Hosts(["orch", "wa", "wb"])
    except subprocess.CalledProcessError as e:
        pytest.skip(f"ip netns unavailable here: {e.stderr.decode(errors='replace').strip()}")
    try:
        yield h
    finally:
        h.close()


@pytest.fixture(scope="module")
def local_build(clean_build):
    bag, out, _ = clean_build
    return bag, pair_content(out)


def worker(hosts, name, job):
    env = dict(os.environ, PYTHONPATH=str(ROOT / "workers"))
    log = open(hosts_log(name), "w")
    return hosts.popen(name, [sys.executable, "-m", "salsa_workers", "worker", "--mode", "client", "--connect",
                              f"tcp/{hosts.hub_addr[name]}:7447", "--job", job, "--id", name],
                       stdout=log, stderr=subprocess.STDOUT, env=env)


def hosts_log(name):
    return f"/tmp/salsa-multihost-{os.getpid()}-{name}.log"


@pytest.mark.parametrize("cut", [False, True], ids=["whole", "link-cut"])
def test_build_across_hosts_through_a_router(hosts, local_build, tmp_path, cut):
    bag, want = local_build
    job = "multi"
    endpoints = [f"--listen=tcp/{hosts.hub_addr[n]}:7447" for n in ("orch", "wa", "wb")]
    router = hosts.popen("hub", [salsa_bin(), "router", *endpoints], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    procs = [router]
    try:
        time.sleep(0.5)
        assert router.poll() is None, router.stderr.read()
        out = tmp_path / "ds"
        # Items on the cut host come back once its heartbeats stop (the zenoh session's own
        # lease of 10 s ends the worker's liveliness token even sooner).
        cfg = config(tmp_path, job=job, heartbeat_timeout_secs=20.0, mode="client")
        orch = hosts.popen("orch", [salsa_bin(), "build", bag, "--out", out, "--workers", "0", "-v", "--config", cfg,
                                    "--connect", f"tcp/{hosts.hub_addr['orch']}:7447"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(orch)
        procs += [worker(hosts, "wa", job), worker(hosts, "wb", job)]
        if cut:
            # Once both hosts work and some results are in: the items on wb are in flight.
            deadline = time.time() + 300
            while (journaled(out) < 3 or '"ready"' not in open(hosts_log("wb")).read()) and time.time() < deadline and orch.poll() is None:
                time.sleep(0.1)
            time.sleep(1.0)
            hosts.cut("wb")
        stdout, stderr = finish(orch, timeout=600)
        assert pair_content(out) == want
        import json

        events = [json.loads(line) for line in stderr.splitlines() if line.startswith("{")]
        ready = {e["worker"] for e in events if e["event"] == "worker_ready"}
        assert ready == {"wa", "wb"}, ready
        by = {e["worker"] for e in events if e["event"] == "result"}
        if cut:
            assert "wa" in by
            gone_or_lost = {e["worker"] for e in events if e["event"] in ("worker_gone", "lost")}
            assert "wb" in gone_or_lost, gone_or_lost
        else:
            assert by == {"wa", "wb"}, by
    finally:
        for p in procs:
            p.kill()
            p.wait()
