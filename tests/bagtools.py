"""Reads the record layout of a ROS1 bag (offsets, opcodes, header fields) so tests can damage
a bag at a known place. Independent of salsa's reader; just the 2.0 record framing."""

from __future__ import annotations

import struct
from pathlib import Path

MAGIC = b"#ROSBAG V2.0\n"


def fields(header: bytes) -> dict[str, bytes]:
    out, i = {}, 0
    while i < len(header):
        (n,) = struct.unpack_from("<I", header, i)
        f = header[i + 4 : i + 4 + n]
        k, _, v = f.partition(b"=")
        out[k.decode()] = v
        i += 4 + n
    return out


def records(path: Path):
    """(offset, op, fields, data_offset, data_len) of every top-level record."""
    buf = Path(path).read_bytes()
    assert buf.startswith(MAGIC)
    pos = len(MAGIC)
    while pos + 4 <= len(buf):
        (hl,) = struct.unpack_from("<I", buf, pos)
        h = fields(buf[pos + 4 : pos + 4 + hl])
        (dl,) = struct.unpack_from("<I", buf, pos + 4 + hl)
        yield pos, h["op"][0], h, pos + 8 + hl, dl
        pos = pos + 8 + hl + dl


def chunks(path: Path):
    return [r for r in records(path) if r[1] == 0x05]
