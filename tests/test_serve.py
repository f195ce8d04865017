"""`salsa serve` and `salsa fetch` over real zenoh sessions on loopback: pairs fetched by id
and by filter, frames by key, compared byte for byte with what the stock MCAP reader finds in
the files; bad keys and parameters get error replies; several clients at once."""

from __future__ import annotations

import json
import struct
import subprocess
import threading
import time
from collections import Counter

import numpy as np
import pytest
from conftest import run_salsa, salsa_bin
from mcap.reader import make_reader
from test_worker import free_port


def fields(data: bytes, n: int) -> list[bytes]:
    """The n length-prefixed fields of a ros1-encoded bundle."""
    out, at = [], 0
    for _ in range(n):
        (size,) = struct.unpack_from("<I", data, at)
        out.append(data[at + 4: at + 4 + size])
        at += 4 + size
    assert at == len(data)
    return out


def image_data(msg: bytes) -> bytes:
    """sensor_msgs/CompressedImage: header (seq, stamp, frame_id), format, data."""
    at = 12
    (n,) = struct.unpack_from("<I", msg, at)
    at += 4 + n
    (n,) = struct.unpack_from("<I", msg, at)
    at += 4 + n
    return fields(msg[at:], 1)[0]


@pytest.fixture(scope="module")
def stored(built_dataset):
    """What the files hold, read with the stock reader: pair id -> (record bytes, frame key,
    patch, mask); frame key -> (frame record bytes, jpeg)."""
    pairs, frames = {}, {}
    with open(built_dataset / "pairs.mcap", "rb") as f:
        by_seq = {}
        for _, ch, m in make_reader(f).iter_messages():
            by_seq.setdefault(ch.topic, {})[m.sequence] = bytes(m.data)
    for seq, rec in by_seq["/salsa/pairs"].items():
        pid = fields(rec[: 4 + struct.unpack_from("<I", rec)[0]], 1)[0].decode()
        pairs[pid] = (rec, image_data(by_seq["/salsa/pairs/patch"][seq]), image_data(by_seq["/salsa/pairs/mask"][seq]))
    with open(built_dataset / "frames.mcap", "rb") as f:
        by_seq = {}
        for _, ch, m in make_reader(f).iter_messages():
            by_seq.setdefault(ch.topic, {})[m.sequence] = bytes(m.data)
    for seq, rec in by_seq["/salsa/frames"].items():
        (n,) = struct.unpack_from("<I", rec)
        bag = rec[4:4 + n].decode()
        (index,) = struct.unpack_from("<I", rec, 4 + n)
        frames[(bag, index)] = (rec, image_data(by_seq["/salsa/camera/compressed"][seq]))
    return pairs, frames


@pytest.fixture(scope="module")
def server(built_dataset):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen([str(salsa_bin()), "serve", str(built_dataset), "--listen", endpoint, "--name", "ds"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 30
    line = ""
    while time.time() < deadline and "ready" not in line:
        line = proc.stderr.readline()
        assert line or proc.poll() is None, "salsa serve exited"
    assert "ready" in line
    yield endpoint
    proc.terminate()
    proc.wait(timeout=30)


@pytest.fixture(scope="module")
def session(server):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([server]))
    s = zenoh.open(conf)
    yield s
    s.close()


def get(session, selector):
    import zenoh

    ok, err = [], []
    # Every reply of salsa/ds/pairs has that key: without consolidation zenoh keeps them all.
    for r in session.get(selector, timeout=30.0, consolidation=zenoh.ConsolidationMode.NONE):
        if r.ok is not None:
            ok.append((str(r.ok.key_expr), r.ok.payload.to_bytes()))
        else:
            err.append(r.err.payload.to_bytes().decode())
    return ok, err


def check_pair(stored, key, payload):
    pairs, frames = stored
    pair, frame, fmt, original, e, m = fields(payload, 6)
    pid = fields(pair[: 4 + struct.unpack_from("<I", pair)[0]], 1)[0].decode()
    assert key == f"salsa/ds/pair/{pid}" or key == "salsa/ds/pairs", key
    rec, edited, mask = pairs[pid]
    assert pair == rec and e == edited and m == mask and fmt == b"jpeg"
    (n,) = struct.unpack_from("<I", rec, 4 + len(pid))
    bag = rec[8 + len(pid): 8 + len(pid) + n].decode()
    (index,) = struct.unpack_from("<I", rec, 8 + len(pid) + n)
    assert (frame, original) == frames[(bag, index)]
    return pid


def test_pair_by_id_is_the_stored_bytes(session, stored):
    pid = sorted(stored[0])[0]
    ok, err = get(session, f"salsa/ds/pair/{pid}")
    assert err == [] and len(ok) == 1
    assert check_pair(stored, *ok[0]) == pid


def test_pairs_by_filter(session, stored, built_dataset):
    pairs = [json.loads(l) for l in run_salsa("inspect", "pairs", built_dataset, "--json").stdout.splitlines()]
    ok, err = get(session, "salsa/ds/pairs?kind=object")
    assert err == [] and {check_pair(stored, k, p) for k, p in ok} == {p["pair_id"] for p in pairs if p["kind"] == "object"}
    category = Counter(p["category"] for p in pairs if p["category"]).most_common(1)[0][0]
    ok, _ = get(session, f"salsa/ds/pairs?category={category}")
    assert len(ok) == sum(p["category"] == category for p in pairs)
    ok, _ = get(session, "salsa/ds/pairs?kind=appearance;attribute=identity")
    assert len(ok) == sum(p["kind"] == "appearance" and "identity" in p["attributes"] for p in pairs)
    ok, _ = get(session, "salsa/ds/pairs?limit=3;offset=2")
    assert [check_pair(stored, k, p) for k, p in ok] == [p["pair_id"] for p in pairs][2:5]
    frames = {(f["bag"], f["index"]): f["tier"] for f in map(json.loads, run_salsa("inspect", "frames", built_dataset, "--json").stdout.splitlines())}
    ok, _ = get(session, "salsa/ds/pairs?tier=SLOW_AVOID")
    assert len(ok) == sum(frames[(p["bag"], p["frame_index"])] == "SLOW_AVOID" for p in pairs)
    ok, _ = get(session, "salsa/ds/pair/*")
    assert len(ok) == len(pairs)


def test_frame_by_key(session, stored):
    (bag, index), (rec, jpeg) = sorted(stored[1].items())[3]
    ok, err = get(session, f"salsa/ds/frame/{bag}/{index}")
    assert err == [] and len(ok) == 1
    frame, fmt, image, obstacles, people = fields(ok[0][1], 5)
    assert frame == rec and image == jpeg and fmt == b"jpeg" and people


@pytest.mark.parametrize("selector, says", [
    ("salsa/ds/pair/nope", "no pair"),
    ("salsa/ds/pairs?colour=red", "unknown parameter"),
    ("salsa/ds/pairs?kind=person", "expected object"),
    ("salsa/ds/pairs?limit=many", "not a number"),
    ("salsa/ds/pairs?limit=999999", "above this server's maximum of 10000"),
    ("salsa/ds/frame/build.bag/x", "not a number"),
    ("salsa/ds/frame/nope.bag/0", "no frame"),
    ("salsa/ds/stuff", "expected salsa/ds/pair"),
])
def test_bad_keys_and_parameters_get_error_replies(session, selector, says):
    ok, err = get(session, selector)
    assert ok == [] and len(err) == 1 and says in err[0], err


def test_many_clients_at_once(server, stored):
    import zenoh

    results, errors = [], []

    def client():
        try:
            conf = zenoh.Config()
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("connect/endpoints", json.dumps([server]))
            with zenoh.open(conf) as s:
                ok, err = get(s, "salsa/ds/pairs?kind=object")
                results.append(sorted(check_pair(stored, k, p) for k, p in ok))
                errors.extend(err)
        except Exception as e:  # noqa: BLE001
            errors.append(repr(e))

    threads = [threading.Thread(target=client) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert errors == [] and len(results) == 4 and all(r == results[0] for r in results) and results[0]


def test_fetch_writes_the_export_layout(server, built_dataset, tmp_path):
    r = run_salsa("fetch", "salsa/ds/pairs?kind=object;limit=2", "--connect", server, "--out", tmp_path / "fetched")
    assert "fetched 2 pairs" in r.stdout
    run_salsa("export", built_dataset, "--out", tmp_path / "exported", "--kind", "object", "--limit", "2")
    fetched = sorted(p.name for p in (tmp_path / "fetched").iterdir())
    assert fetched == sorted(p.name for p in (tmp_path / "exported").iterdir())
    for pid in fetched:
        for f in ("original.png", "edited.png", "mask.png", "pair.json"):
            assert (tmp_path / "fetched" / pid / f).read_bytes() == (tmp_path / "exported" / pid / f).read_bytes(), (pid, f)
    bad = run_salsa("fetch", "salsa/ds/pair/nope", "--connect", server, "--out", tmp_path / "none", check=False)
    assert bad.returncode == 1 and "no pair" in bad.stderr


def make_certs(d):
    """A CA, and a server and a client certificate it signed (openssl, this test's own)."""
    def run(*a):
        subprocess.run(["openssl", *a], check=True, capture_output=True, cwd=d)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=salsa-test-ca", "-keyout", "ca-key.pem", "-out", "ca.pem")
    (d / "san.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for who in ("server", "client"):
        run("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=localhost", "-keyout", f"{who}-key.pem", "-out", f"{who}.csr")
        run("x509", "-req", "-in", f"{who}.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem", "-CAcreateserial", "-days", "2", "-extfile", "san.cnf", "-out", f"{who}.pem")


def tls_conf(d, role, with_cert=True):
    tls = {"root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True}
    if role == "server":
        tls |= {"listen_certificate": str(d / "server.pem"), "listen_private_key": str(d / "server-key.pem")}
    elif with_cert:
        tls |= {"connect_certificate": str(d / "client.pem"), "connect_private_key": str(d / "client-key.pem")}
    return {"transport": {"link": {"tls": tls}}}


def test_tls_with_client_certificates(built_dataset, stored, tmp_path):
    """Served over mutual TLS: a client with a certificate the CA signed gets pairs; one
    without (or on plain TCP) gets nothing."""
    import zenoh

    make_certs(tmp_path)
    (tmp_path / "server.json5").write_text(json.dumps(tls_conf(tmp_path, "server")))
    port = free_port()
    endpoint = f"tls/localhost:{port}"
    proc = subprocess.Popen([str(salsa_bin()), "serve", str(built_dataset), "--listen", endpoint, "--name", "ds",
                             "--zenoh-config", str(tmp_path / "server.json5")], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        while line and "ready" not in line:
            line = proc.stderr.readline()
        assert "ready" in line, proc.stderr.read()

        def client(endpoint, conf):
            c = zenoh.Config.from_json5(json.dumps(conf)) if conf else zenoh.Config()
            c.insert_json5("scouting/multicast/enabled", "false")
            c.insert_json5("connect/endpoints", json.dumps([endpoint]))
            try:
                s = zenoh.open(c)
            except zenoh.ZError:
                return None  # could not even connect
            try:
                return get(s, "salsa/ds/pairs?limit=2")
            finally:
                s.close()

        ok, err = client(endpoint, tls_conf(tmp_path, "client"))
        assert err == [] and len(ok) == 2
        for k, p in ok:
            check_pair(stored, k, p)
        for refused in (client(endpoint, tls_conf(tmp_path, "client", with_cert=False)), client(f"tcp/127.0.0.1:{port}", None)):
            assert refused is None or refused == ([], []), refused
        # salsa fetch with the client's certificate in a zenoh config file.
        (tmp_path / "client.json5").write_text(json.dumps(tls_conf(tmp_path, "client")))
        r = run_salsa("fetch", "salsa/ds/pairs?limit=1", "--connect", endpoint, "--out", tmp_path / "f", "--timeout", "10",
                      "--zenoh-config", tmp_path / "client.json5", check=False)
        assert r.returncode == 0 and "fetched 1 pairs" in r.stdout, r.stderr
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_python_client(server, stored, built_dataset):
    from salsa_workers.client import Client, ServeError
    from salsa_workers.reader import open_dataset

    reader = open_dataset(built_dataset).pairs(kind="object")
    with Client([server]) as c:
        got = list(c.pairs("ds", kind="object", limit=3))
        assert [g["meta"]["pair_id"] for g in got] == reader.ids()[:3]
        one = c.pair("ds", got[0]["meta"]["pair_id"])
        local = reader.by_id(got[0]["meta"]["pair_id"])
        assert one["meta"] == local["meta"] and np.array_equal(one["mask"], local["mask"])
        assert one["patch_png"] == stored[0][one["meta"]["pair_id"]][1]
        # The client pastes the patch onto its own (OpenCV) decode of the JPEG, the reader onto
        # its own: the same pixels inside the patch, each its own original outside it.
        x, y, w, h = (one["meta"]["patch"][k] for k in ("x", "y", "width", "height"))
        assert np.array_equal(one["edited_rgb"][y:y + h, x:x + w], local["edited"][y:y + h, x:x + w])
        outside = np.ones(one["mask"].shape, bool)
        outside[y:y + h, x:x + w] = False
        assert np.array_equal(one["edited_rgb"][outside], one["original_rgb"][outside])
        assert np.array_equal(local["edited"][outside], local["original"][outside])
        f = c.frame("ds", local["bag"], local["frame_index"])
        assert f["frame"]["index"] == local["frame_index"] and f["image"] == stored[1][(local["bag"], local["frame_index"])][1]
        with pytest.raises(ServeError, match="no pair"):
            c.pair("ds", "nope")
