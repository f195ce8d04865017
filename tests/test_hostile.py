"""A hostile `salsa serve`: a zenoh-python queryable on `salsa/evil/**` that answers with
crafted bundles (climbing and absolute pair ids and bag names, keys that disagree with their
records, forged and undecodable images). `salsa fetch` must write nothing of those replies,
name each one, and never touch anything outside its output folder. `salsa export` applies
the same rules to a dataset file whose pair id was rewritten to climb.

The bundles are built here from the bytes a real build stored, re-encoded by this test's own
ros1 writer (not salsa's)."""

from __future__ import annotations

import json
import struct
import threading
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_salsa
from mcap.reader import make_reader
from mcaptools import with_chunk_crcs
from test_serve import image_data
from test_worker import free_port

GOOD_ID = "0123456789abcdef0123"
CLIMBING_ID = "../../../../PPPPPPPP"  # 20 characters, as long as a real id


def enc(b: bytes | str) -> bytes:
    b = b.encode() if isinstance(b, str) else b
    return struct.pack("<I", len(b)) + b


def split_strings(rec: bytes, n: int) -> tuple[list[bytes], bytes]:
    """The first n length-prefixed strings of a record, and the rest of it."""
    out, at = [], 0
    for _ in range(n):
        (size,) = struct.unpack_from("<I", rec, at)
        out.append(rec[at + 4: at + 4 + size])
        at += 4 + size
    return out, rec[at:]


def pair_record(stored: bytes, pair_id: str, bag: str | None = None) -> bytes:
    """A stored PairRecord with another pair id (and bag): pair_id and bag are its first fields."""
    (old_id, old_bag), rest = split_strings(stored, 2)
    return enc(pair_id) + enc(bag if bag is not None else old_bag) + rest


def with_patch(stored: bytes, schema: str, x: int, y: int, w: int, h: int) -> bytes:
    """A stored PairRecord with another patch rectangle: its four uint32 fields, found from the
    record's end by the fields its schema has after them (measures, float64 each)."""
    fields = [line.split()[:2] for line in schema.splitlines() if line.strip() and not line.startswith("#")]
    after = fields[[name for _, name in fields].index("patch_height") + 1:]
    assert after and all(t == "float64" for t, _ in after), after
    tail = 8 * len(after)
    return stored[:-(16 + tail)] + struct.pack("<4I", x, y, w, h) + stored[len(stored) - tail:]


def frame_record(stored: bytes, bag: str | None = None, index: int | None = None) -> bytes:
    (old_bag,), rest = split_strings(stored, 1)
    (old_index,) = struct.unpack_from("<I", rest)
    return enc(bag if bag is not None else old_bag) + struct.pack("<I", old_index if index is None else index) + rest[4:]


def np_png(w: int, h: int) -> bytes:
    return cv2.imencode(".png", np.zeros((h, w, 3), np.uint8))[1].tobytes()


def forged_png(w: int, h: int) -> bytes:
    """A small PNG whose header claims w x h."""
    ok, png = cv2.imencode(".png", np.zeros((4, 4), np.uint8))
    b = bytearray(png.tobytes())
    b[16:20], b[20:24] = struct.pack(">I", w), struct.pack(">I", h)
    b[29:33] = struct.pack(">I", zlib.crc32(bytes(b[12:29])))  # IHDR's CRC, so only the size is wrong
    return bytes(b)


@pytest.fixture(scope="module")
def real(built_dataset):
    """One stored pair of the built dataset, with its frame: the raw parts a bundle carries."""
    by_topic: dict[str, dict[int, bytes]] = {}
    pair_schema = ""
    for name in ("pairs.mcap", "frames.mcap"):
        with open(built_dataset / name, "rb") as f:
            for schema, ch, m in make_reader(f).iter_messages():
                by_topic.setdefault(ch.topic, {})[m.sequence] = bytes(m.data)
                if ch.topic == "/salsa/pairs" and schema is not None:
                    pair_schema = schema.data.decode()
    seq = min(by_topic["/salsa/pairs"])
    rec = by_topic["/salsa/pairs"][seq]
    (pid, bag), rest = split_strings(rec, 2)
    (index,) = struct.unpack_from("<I", rest)
    frame_seq = next(s for s, fr in by_topic["/salsa/frames"].items() if split_strings(fr, 1)[0][0] == bag and struct.unpack_from("<I", fr, 4 + len(bag))[0] == index)
    return {
        "pair_id": pid.decode(), "bag": bag.decode(), "index": index, "record": rec, "schema": pair_schema,
        "frame": by_topic["/salsa/frames"][frame_seq],
        "jpeg": image_data(by_topic["/salsa/camera/compressed"][frame_seq]),
        "patch": image_data(by_topic["/salsa/pairs/patch"][seq]),
        "mask": image_data(by_topic["/salsa/pairs/mask"][seq]),
    }


def pair_bundle(real, record=None, frame=None, original=None, patch=None, mask=None) -> bytes:
    return b"".join([enc(record or real["record"]), enc(frame or real["frame"]), enc("jpeg"), enc(original or real["jpeg"]),
                     enc(patch or real["patch"]), enc(mask or real["mask"])])


def frame_bundle(real, frame=None, image_format="jpeg", image=None) -> bytes:
    return b"".join([enc(frame or real["frame"]), enc(image_format), enc(image or real["jpeg"]), enc(b""), enc(b"")])


class HostileServer:
    """A zenoh peer that answers every query on salsa/evil/** from a table: query key ->
    [(reply key, payload)]."""

    def __init__(self, answers: dict[str, list[tuple[str, bytes]]]):
        import zenoh

        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        self.session = zenoh.open(conf)
        self.answers = answers
        self.lock = threading.Lock()

        def answer(q):
            for key, payload in self.answers.get(str(q.key_expr), []):
                q.reply(key, payload)
            q.drop()

        self.queryable = self.session.declare_queryable("salsa/evil/**", answer)

    def close(self):
        self.queryable.undeclare()
        self.session.close()


def tree(root: Path, skip: Path) -> dict[str, tuple[int, int]]:
    """Every file under root but those under skip: path -> (size, mtime)."""
    out = {}
    for p in root.rglob("*"):
        if p.is_file() and skip not in p.parents:
            st = p.stat()
            out[str(p.relative_to(root))] = (st.st_size, st.st_mtime_ns)
    return out


@pytest.fixture
def out_dir(tmp_path):
    # Deep enough that every climbing name tried here would land inside tmp_path, where the
    # test can see it.
    d = tmp_path / "w" / "x" / "y" / "z" / "out"
    d.parent.mkdir(parents=True)
    (tmp_path / "w" / "bystander.txt").write_text("must stay as it is")
    return d


def fetch(server, key, out, expect_ok=False):
    r = run_salsa("fetch", key, "--connect", server.endpoint, "--out", out, "--timeout", "5", check=False)
    assert (r.returncode == 0) == expect_ok, (r.returncode, r.stdout, r.stderr)
    return r


def test_hostile_pair_replies_write_nothing_outside_or_of_themselves(real, tmp_path, out_dir):
    good = pair_record(real["record"], real["pair_id"])
    answers = {
        "salsa/evil/pairs": [
            ("salsa/evil/pairs", pair_bundle(real, record=pair_record(real["record"], CLIMBING_ID))),
            ("salsa/evil/pairs", pair_bundle(real, record=pair_record(real["record"], str(tmp_path / "abs")))),
            ("salsa/evil/pairs", pair_bundle(real, record=pair_record(real["record"], GOOD_ID, bag="../../../"), frame=frame_record(real["frame"], bag="../../../"))),
            ("salsa/evil/pairs", pair_bundle(real, patch=forged_png(100_000, 100_000))),
            # A patch that would be pasted outside the frame, or over a rectangle not its size.
            ("salsa/evil/pairs", pair_bundle(real, record=with_patch(good, real["schema"], 2**32 - 8, 0, 16, 16), patch=np_png(16, 16), mask=np_png(16, 16))),
            ("salsa/evil/pairs", pair_bundle(real, record=with_patch(good, real["schema"], 0, 0, 16, 16), patch=np_png(17, 16), mask=np_png(16, 16))),
            ("salsa/evil/pairs", pair_bundle(real, mask=real["mask"][: len(real["mask"]) // 2])),
            ("salsa/evil/pairs", pair_bundle(real, original=b"not a jpeg at all")),
            ("salsa/evil/pairs", pair_bundle(real, frame=frame_record(real["frame"], index=real["index"] + 1))),
            ("salsa/evil/pairs", pair_bundle(real, record=good)),  # the one honest reply
        ],
        f"salsa/evil/pair/{GOOD_ID}": [(f"salsa/evil/pair/{GOOD_ID}", pair_bundle(real))],  # a record of another id
    }
    server = HostileServer(answers)
    try:
        before = tree(tmp_path, out_dir)
        r = fetch(server, "salsa/evil/pairs", out_dir)
        assert "fetched 1 pairs" in r.stdout and "9 replies rejected" in r.stdout, r.stdout
        for says in [f"pair id {CLIMBING_ID!r}".replace("'", '"') + " is not a pair id", "is not a pair id", "bag name \"../../../\" is not a bag name",
                     "patch: ", "mask: ", "original image is not an image", "but comes with frame", "does not lie inside the",
                     "comes with a 17x16 image"]:
            assert says in r.stderr, (says, r.stderr)
        assert sorted(p.name for p in out_dir.iterdir()) == [real["pair_id"]]
        assert sorted(p.name for p in (out_dir / real["pair_id"]).iterdir()) == ["edited.png", "mask.png", "original.png", "pair.json"]

        r = fetch(server, f"salsa/evil/pair/{GOOD_ID}", out_dir)
        assert f"the key names pair {GOOD_ID}, the record inside is pair \"{real['pair_id']}\"" in r.stderr, r.stderr
        assert tree(tmp_path, out_dir) == before
        assert not (tmp_path / "abs").exists() and not (tmp_path / "w" / "PPPPPPPP").exists()
    finally:
        server.close()


def test_hostile_frame_replies_write_nothing_outside(real, tmp_path, out_dir):
    bag, index = real["bag"], real["index"]
    answers = {
        f"salsa/evil/frame/{bag}/{index}": [
            (f"salsa/evil/frame/{bag}/{index}", frame_bundle(real, frame=frame_record(real["frame"], bag="../../../"))),
            (f"salsa/evil/frame/{bag}/{index}", frame_bundle(real, image=b"\x89PNG\r\n\x1a\n garbage")),
            # The sender's format string never names the file: image.jpeg from the bytes.
            (f"salsa/evil/frame/{bag}/{index}", frame_bundle(real, image_format="../../../../x")),
        ],
        "salsa/evil/frame/**": [
            ("salsa/evil/frame/../3", frame_bundle(real, frame=frame_record(real["frame"], bag="..", index=3))),
            ("salsa/evil/frame/-rf/3", frame_bundle(real, frame=frame_record(real["frame"], bag="-rf", index=3))),
            (f"salsa/evil/frame/{bag}/-1", frame_bundle(real)),
        ],
    }
    server = HostileServer(answers)
    try:
        before = tree(tmp_path, out_dir)
        r = fetch(server, f"salsa/evil/frame/{bag}/{index}", out_dir)
        assert "fetched 0 pairs and 1 frames" in r.stdout and "2 replies rejected" in r.stdout, r.stdout
        assert f"the key names frame {bag} #{index}, the record inside is frame \"../../../\"" in r.stderr, r.stderr
        assert sorted(p.name for p in (out_dir / "frames" / bag / str(index)).iterdir()) == ["frame.json", "image.jpeg"]
        assert (out_dir / "frames" / bag / str(index) / "image.jpeg").read_bytes() == real["jpeg"]

        r = fetch(server, "salsa/evil/frame/**", out_dir)
        assert "3 replies rejected" in r.stdout, r.stdout
        for says in ['bag name ".." is not a bag name', 'bag name "-rf" is not a bag name', 'frame index "-1" is not a frame index']:
            assert says in r.stderr, (says, r.stderr)
        assert tree(tmp_path, out_dir) == before
        assert sorted(str(p.relative_to(out_dir)) for p in out_dir.rglob("*") if p.is_file()) == [f"frames/{bag}/{index}/frame.json", f"frames/{bag}/{index}/image.jpeg"]
    finally:
        server.close()


def test_export_refuses_a_climbing_pair_id_from_the_dataset_file(built_dataset, tmp_path, out_dir):
    """pairs.mcap with one pair's id rewritten in place (same length) to climb: export names it,
    writes the other pairs, and nothing outside its folder."""
    ds = tmp_path / "patched"
    ds.mkdir()
    (ds / "frames.mcap").write_bytes((built_dataset / "frames.mcap").read_bytes())
    pairs = (built_dataset / "pairs.mcap").read_bytes()
    victim = json.loads(run_salsa("inspect", "pairs", built_dataset, "--json").stdout.splitlines()[0])["pair_id"]
    assert pairs.count(victim.encode()) >= 1
    (ds / "pairs.mcap").write_bytes(with_chunk_crcs(pairs.replace(victim.encode(), CLIMBING_ID.encode())))
    before = tree(tmp_path, out_dir)
    r = run_salsa("export", ds, "--out", out_dir, check=False)
    assert r.returncode == 1 and "is not a pair id" in r.stderr and "1 refused" in r.stdout, (r.stdout, r.stderr)
    n = len(run_salsa("inspect", "pairs", built_dataset, "--json").stdout.splitlines())
    assert len(list(out_dir.iterdir())) == n - 1 and not (out_dir / victim).exists()
    assert tree(tmp_path, out_dir) == before
    assert not (tmp_path / "w" / "PPPPPPPP").exists()


def test_gnm_export_refuses_a_climbing_pair_id_from_the_dataset_file(built_dataset, tmp_path, out_dir):
    """The same patched pairs.mcap through `salsa export --format gnm`: the pair is named and
    left out, every other trajectory is written, nothing lands outside the folder."""
    ds = tmp_path / "patched"
    ds.mkdir()
    (ds / "frames.mcap").write_bytes((built_dataset / "frames.mcap").read_bytes())
    pairs = (built_dataset / "pairs.mcap").read_bytes()
    victim = json.loads(run_salsa("inspect", "pairs", built_dataset, "--json").stdout.splitlines()[0])["pair_id"]
    (ds / "pairs.mcap").write_bytes(with_chunk_crcs(pairs.replace(victim.encode(), CLIMBING_ID.encode())))
    before = tree(tmp_path, out_dir)
    r = run_salsa("export", ds, "--format", "gnm", "--out", out_dir, check=False)
    assert r.returncode == 1 and "is not a pair id" in r.stderr and "1 refused" in r.stdout, (r.stdout, r.stderr)
    n = len(run_salsa("inspect", "pairs", built_dataset, "--json").stdout.splitlines())
    index = json.loads((out_dir / "index.json").read_text())
    names = [t["name"] for t in index["trajectories"] if t["kind"] == "pair"]
    assert len(names) + len(index["left_out"]) == n - 1 and not any(victim in x or "PPPPPPPP" in x for x in names)
    assert victim not in {x["pair_id"] for x in index["left_out"]}
    assert tree(tmp_path, out_dir) == before
    assert not (tmp_path / "w" / "PPPPPPPP").exists()


def test_export_limit_1_reads_only_its_own_frames_image(built_dataset, tmp_path):
    """Every camera message of frames.mcap but the first pair's frame is overwritten in place
    with bytes that do not decode as a CompressedImage: `export --limit 1` must still work, so
    it read none of them (a reader that loads every image, as export once did, fails)."""
    first = json.loads(run_salsa("inspect", "pairs", built_dataset, "--json").stdout.splitlines()[0])
    frames = bytearray((built_dataset / "frames.mcap").read_bytes())
    poisoned = 0
    with open(built_dataset / "frames.mcap", "rb") as f:
        records = {m.sequence: bytes(m.data) for _, ch, m in make_reader(f).iter_messages() if ch.topic == "/salsa/frames"}
    with open(built_dataset / "frames.mcap", "rb") as f:
        for _, ch, m in make_reader(f).iter_messages():
            if ch.topic != "/salsa/camera/compressed":
                continue
            (bag,), rest = split_strings(records[m.sequence], 1)
            if (bag.decode(), struct.unpack_from("<I", rest)[0]) == (first["bag"], first["frame_index"]):
                continue
            at = frames.find(bytes(m.data))
            assert at > 0
            frames[at:at + len(m.data)] = b"\xff" * len(m.data)  # string lengths of 4 GiB: no CompressedImage
            poisoned += 1
    assert poisoned >= 10
    ds = tmp_path / "poisoned"
    ds.mkdir()
    (ds / "frames.mcap").write_bytes(with_chunk_crcs(bytes(frames)))
    (ds / "pairs.mcap").write_bytes((built_dataset / "pairs.mcap").read_bytes())
    r = run_salsa("export", ds, "--out", tmp_path / "one", "--limit", "1")
    assert "exported 1 pairs" in r.stdout
    assert [p.name for p in (tmp_path / "one").iterdir()] == [first["pair_id"]]
    # The whole export does reach a poisoned image, and says where.
    r = run_salsa("export", ds, "--out", tmp_path / "all", check=False)
    assert r.returncode != 0 and "frames.mcap" in r.stderr, r.stderr


def test_a_dataset_of_an_unknown_major_version_is_refused_by_every_reader(built_dataset, tmp_path):
    """frames.mcap with the next major format_version written into its metadata (same length,
    in place): the verbs and the Python reader refuse it, naming the file and both versions."""
    from salsa_workers import _codec
    from salsa_workers.reader import open_dataset

    key, value = b"format_version", _codec.FORMAT_VERSION.encode()
    old = struct.pack("<I", len(key)) + key + struct.pack("<I", len(value)) + value
    frames = (built_dataset / "frames.mcap").read_bytes()
    assert frames.count(old) == 1
    ds = tmp_path / "future"
    ds.mkdir()
    future = f"{int(_codec.FORMAT_VERSION.split('.')[0]) + 1}.0"
    assert len(future) == len(value)
    (ds / "frames.mcap").write_bytes(frames.replace(old, old[:-len(value)] + future.encode()))
    for verb in (["inspect", "frames", ds], ["inspect", "meta", ds], ["report", ds, "--out", tmp_path / "r"]):
        r = run_salsa(*verb, check=False)
        assert r.returncode != 0 and f'format version "{future}"' in r.stderr and _codec.FORMAT_VERSION in r.stderr and "frames.mcap" in r.stderr, (verb, r.stderr)
    with pytest.raises(_codec.SchemaError, match=f'format version "{future}"'):
        open_dataset(ds)
