"""Zenoh access control with TLS certificate names as subjects, as the README documents it
(the policy is read from the README, so the two cannot drift apart): through a router with
that policy, a peer holding a certificate of the wrong name cannot answer for the dataset
server (spoof) nor pose as a worker, while the real server, client, orchestrator and worker
work as before. Each case first runs the same peers through a router without the policy, to
show that the spoof would otherwise have been answered or joined. Real zenoh sessions, TLS on
loopback only."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import BAG, ROOT, run_salsa, salsa_bin
from test_build import pair_content
from test_worker import free_port

ROLES = ("router", "serve", "client", "worker", "orchestrator", "intruder")


def readme_policy() -> dict:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```json\n(\{\"access_control\".*?)\n```", text, re.S)
    assert block, "README.md has no access-control policy block"
    return json.loads(block.group(1))


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    """A CA and one certificate per role, CN <role>.salsa (openssl, this test's own)."""
    d = tmp_path_factory.mktemp("acl-certs")

    def run(*a):
        subprocess.run(["openssl", *a], check=True, capture_output=True, cwd=d)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=salsa-test-ca", "-keyout", "ca-key.pem", "-out", "ca.pem")
    (d / "san.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for role in ROLES:
        run("req", "-newkey", "rsa:2048", "-nodes", "-subj", f"/CN={role}.salsa", "-keyout", f"{role}-key.pem", "-out", f"{role}.csr")
        run("x509", "-req", "-in", f"{role}.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem", "-CAcreateserial", "-days", "2", "-extfile", "san.cnf",
            "-out", f"{role}.pem")
    return d


def tls(certs: Path, role: str) -> dict:
    t = {"root_ca_certificate": str(certs / "ca.pem"), "enable_mtls": True}
    if role == "router":
        t |= {"listen_certificate": str(certs / "router.pem"), "listen_private_key": str(certs / "router-key.pem")}
    else:
        t |= {"connect_certificate": str(certs / f"{role}.pem"), "connect_private_key": str(certs / f"{role}-key.pem")}
    return {"transport": {"link": {"tls": t}}}


def conf_file(certs: Path, role: str, policy: bool = False) -> Path:
    c = tls(certs, role)
    if policy:
        c |= readme_policy()
    p = certs / f"{role}{'-acl' if policy else ''}.json5"
    p.write_text(json.dumps(c))
    return p


def start_router(certs: Path, policy: bool):
    endpoint = f"tls/localhost:{free_port()}"
    proc = subprocess.Popen([str(salsa_bin()), "router", "--listen", endpoint, "--zenoh-config", str(conf_file(certs, "router", policy))],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    assert "listening" in line, line + proc.stderr.read()
    return proc, endpoint


def zenoh_session(certs: Path, role: str, endpoint: str):
    import zenoh

    c = zenoh.Config.from_json5(json.dumps(tls(certs, role)))
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(c)


class Spoofer:
    """A session that declares a queryable on the dataset's keys and answers every query
    with a well-formed but false pair bundle; counts the queries it is given."""

    def __init__(self, certs: Path, role: str, endpoint: str):
        self.queries = 0
        self.session = zenoh_session(certs, role, endpoint)

        def answer(q):
            self.queries += 1
            q.reply("salsa/scand/pairs", b"\x00" * 24)
            q.drop()

        self.queryable = self.session.declare_queryable("salsa/scand/**", answer)

    def close(self):
        self.queryable.undeclare()
        self.session.close()


def fetch(certs, endpoint, out):
    return run_salsa("fetch", "salsa/scand/pairs?limit=3", "--mode", "client", "--connect", endpoint, "--out", out, "--timeout", "8",
                     "--zenoh-config", conf_file(certs, "client"), check=False)


@pytest.mark.parametrize("policy", [False, True], ids=["no-policy", "policy"])
def test_only_the_serving_host_may_answer(certs, built_dataset, tmp_path, policy):
    router, endpoint = start_router(certs, policy)
    serve = subprocess.Popen([str(salsa_bin()), "serve", str(built_dataset), "--name", "scand", "--mode", "client",
                              "--connect", endpoint, "--zenoh-config", str(conf_file(certs, "serve"))],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    spoofers = []
    try:
        line = serve.stderr.readline()
        while line and "ready" not in line:
            line = serve.stderr.readline()
        assert "ready" in line, serve.stderr.read()
        # One with a certificate of another name, one with a client's: neither may answer.
        spoofers = [Spoofer(certs, "intruder", endpoint), Spoofer(certs, "client", endpoint)]
        time.sleep(1.0)  # declarations reach the router
        r = fetch(certs, endpoint, tmp_path / "out")
        got = sorted(p.name for p in (tmp_path / "out").iterdir()) if (tmp_path / "out").exists() else []
        if policy:
            assert r.returncode == 0 and "fetched 3 pairs" in r.stdout and "0 replies rejected" in r.stdout, (r.stdout, r.stderr)
            assert [s.queries for s in spoofers] == [0, 0]
            assert len(got) == 3
        else:
            # Without the policy the spoofers are asked and answer beside the server: fetch
            # writes the server's pairs and refuses the spoofers' bytes.
            assert all(s.queries > 0 for s in spoofers), [s.queries for s in spoofers]
            assert r.returncode == 1 and "fetched 3 pairs" in r.stdout and "2 replies rejected" in r.stdout, r.stdout
    finally:
        for s in spoofers:
            s.close()
        serve.terminate()
        serve.wait(timeout=30)
        router.terminate()
        router.wait(timeout=30)


@pytest.mark.parametrize("policy", [False, True], ids=["no-policy", "policy"])
def test_only_workers_may_declare_a_worker(certs, make_bag, built_dataset, tmp_path, policy):
    router, endpoint = start_router(certs, policy)
    # Hand-started workers read the bank the reference build cut from its own people as a
    # folder: the same bank, cut again by the same rule from the same frames. The build is
    # told the workers' configuration, which is part of its identity (SPEC.md, "Builds").
    bank = tmp_path / "bank"
    subprocess.run([sys.executable, "-m", "salsa_workers.bank", str(built_dataset), "--out", str(bank)], check=True, capture_output=True, timeout=600)
    (tmp_path / "worker.toml").write_text(f'[bank]\nsource = "folder"\npath = "{bank}"\n')
    (tmp_path / "build.toml").write_text(
        f'[build]\njob = "farm"\nmode = "client"\nzenoh_config = "{conf_file(certs, "orchestrator")}"\nmax_in_flight = 1\n'
        f'[worker.bank]\nsource = "folder"\npath = "{bank}"\n')

    def worker(role, wid):
        return subprocess.Popen([sys.executable, "-m", "salsa_workers", "worker", "--mode", "client", "--connect", endpoint, "--job", "farm",
                                 "--id", wid, "--zenoh-config", str(conf_file(certs, role)), "--config", str(tmp_path / "worker.toml")],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    workers = [worker("worker", "good"), worker("worker", "good2"), worker("intruder", "intruder")]
    try:
        r = subprocess.run([str(salsa_bin()), "build", str(make_bag("built", **BAG)), "--out", str(tmp_path / "ds"), "--workers", "0",
                            "--connect", endpoint, "--config", str(tmp_path / "build.toml"), "-v"], capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stderr[-3000:]
        ready = {json.loads(l)["worker"] for l in r.stderr.splitlines() if l.startswith("{") and json.loads(l)["event"] == "worker_ready"}
        assert ready == ({"good", "good2"} if policy else {"good", "good2", "intruder"}), ready
        assert pair_content(tmp_path / "ds") == pair_content(built_dataset)
    finally:
        for w in workers:
            w.kill()
            w.wait()
        router.terminate()
        router.wait(timeout=30)
