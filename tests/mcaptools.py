"""Tools for tests that rewrite an MCAP file in place to model a hostile or damaged dataset:
the CRC32s the reader checks, recomputed after the rewrite (a hostile file can carry valid
ones). Independent of salsa's reader: the stock `mcap` package finds the chunks, zlib computes
the CRCs, the record layout is the MCAP spec's."""

from __future__ import annotations

import struct
import zlib
from io import BytesIO

from mcap.reader import make_reader

# A chunk record: opcode (1), length (8), then message start and end time, uncompressed size
# (8 each) and the uncompressed CRC (4), the compression string, the records' length, the records.
CHUNK_CRC_AT = 1 + 8 + 24


def with_chunk_crcs(data: bytes) -> bytes:
    """`data` with each chunk's CRC32 made that of its records as they now are."""
    out = bytearray(data)
    for chunk in make_reader(BytesIO(data)).get_summary().chunk_indexes:
        at = chunk.chunk_start_offset
        (n,) = struct.unpack_from("<I", out, at + CHUNK_CRC_AT + 4)
        records_at = at + CHUNK_CRC_AT + 4 + 4 + n + 8
        (records_len,) = struct.unpack_from("<Q", out, records_at - 8)
        struct.pack_into("<I", out, at + CHUNK_CRC_AT, zlib.crc32(out[records_at:records_at + records_len]))
    return bytes(out)
