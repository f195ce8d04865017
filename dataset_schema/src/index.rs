//! Where each message's bytes lie in an MCAP file salsa wrote, found through the file's
//! summary (channels, chunk and metadata indexes) and the chunks' message indexes, without
//! reading the messages: a reader or server opens a dataset in time independent of its size
//! and touches only what it returns. Works on the file's bytes; no I/O here (`dataset.rs`
//! maps the files).
//!
//! The records are parsed here (https://mcap.dev/spec) rather than by the mcap crate's
//! reader, which sizes allocations from lengths in the file: here every offset and length is
//! checked against the file before it is used, nothing is allocated ahead of what the bytes
//! hold, and a damaged or hostile file gives an error naming the byte, never a panic. The
//! summary's and every chunk's CRC32 are checked where the file has them (a CRC of 0 means
//! none, as the spec says), so a flipped byte anywhere in the records is a located error
//! before anything is decoded from them.

use std::collections::BTreeMap;
use std::path::Path;

use crate::{SchemaError, SchemaResult};

/// One message: its sequence, log time, and its data as a range of the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageAt {
    pub sequence: u32,
    pub log_time: u64,
    pub data: (usize, usize),
}

const MAGIC: &[u8] = b"\x89MCAP0\r\n";
const OP_FOOTER: u8 = 0x02;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_MESSAGE_INDEX: u8 = 0x07;
const OP_CHUNK_INDEX: u8 = 0x08;
const OP_METADATA: u8 = 0x0C;
const OP_METADATA_INDEX: u8 = 0x0D;
/// A message record's fixed fields: channel id (u16), sequence (u32), log and publish time (u64).
const MESSAGE_HEADER_LEN: usize = 22;
/// Opcode (u8) and record length (u64) before every record's body.
const RECORD_PREFIX_LEN: usize = 9;
/// A chunk record's fields before its compression string: start and end time, uncompressed
/// size (u64 each), uncompressed CRC (u32).
const CHUNK_FIXED_LEN: usize = 28;
/// Footer body: summary start, summary offset start (u64 each), summary CRC (u32).
const FOOTER_LEN: usize = 20;

fn index_err(file: &Path, offset: usize, what: impl std::fmt::Display) -> SchemaError {
    SchemaError::BadIndex { file: file.to_owned(), offset, what: what.to_string() }
}

fn read_u16(map: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(map.get(at..at.checked_add(2)?)?.try_into().ok()?))
}

fn read_u32(map: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(map.get(at..at.checked_add(4)?)?.try_into().ok()?))
}

fn read_u64(map: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(map.get(at..at.checked_add(8)?)?.try_into().ok()?))
}

/// A cursor over one record's body; every read is checked against the body.
struct Body<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Body<'a> {
    fn u16(&mut self) -> Option<u16> {
        let v = read_u16(self.bytes, self.pos)?;
        self.pos += 2;
        Some(v)
    }
    fn u32(&mut self) -> Option<u32> {
        let v = read_u32(self.bytes, self.pos)?;
        self.pos += 4;
        Some(v)
    }
    fn u64(&mut self) -> Option<u64> {
        let v = read_u64(self.bytes, self.pos)?;
        self.pos += 8;
        Some(v)
    }
    /// A length-prefixed run of bytes (u32 length).
    fn prefixed(&mut self) -> Option<&'a [u8]> {
        let n = self.u32()? as usize;
        let s = self.bytes.get(self.pos..)?.get(..n)?;
        self.pos += n;
        Some(s)
    }
    fn string(&mut self) -> Option<&'a str> {
        std::str::from_utf8(self.prefixed()?).ok()
    }
}

/// One record of the file: its opcode, its body, and the offset after it.
fn record(map: &[u8], at: usize) -> Option<(u8, &[u8], usize)> {
    let op = *map.get(at)?;
    let len = usize::try_from(read_u64(map, at + 1)?).ok()?;
    let start = at.checked_add(RECORD_PREFIX_LEN)?;
    let body = map.get(start..)?.get(..len)?;
    Some((op, body, start + len))
}

/// A chunk and where its message indexes are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkIndex {
    pub chunk_start_offset: u64,
    pub message_index_offsets: Vec<(u16, u64)>,
    pub compression: String,
}

/// What salsa reads of an MCAP summary section.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Summary {
    /// Channel id -> topic.
    pub channels: BTreeMap<u16, String>,
    pub chunk_indexes: Vec<ChunkIndex>,
    /// Metadata record name -> its offset in the file.
    pub metadata_indexes: BTreeMap<String, u64>,
}

/// The file's summary section, found through its footer.
pub fn summary(map: &[u8], file: &Path) -> SchemaResult<Summary> {
    if !map.starts_with(MAGIC) || !map.ends_with(MAGIC) || map.len() < 2 * MAGIC.len() + RECORD_PREFIX_LEN + FOOTER_LEN {
        return Err(index_err(file, 0, "not an MCAP file (magic bytes missing at the start or the end)"));
    }
    let footer = map.len() - MAGIC.len() - RECORD_PREFIX_LEN - FOOTER_LEN;
    let bad_footer = || index_err(file, footer, "no footer record before the closing magic bytes");
    let (op, body, _) = record(map, footer).ok_or_else(bad_footer)?;
    if op != OP_FOOTER || body.len() != FOOTER_LEN {
        return Err(bad_footer());
    }
    let summary_start = usize::try_from(read_u64(body, 0).ok_or_else(bad_footer)?).unwrap_or(usize::MAX);
    if summary_start == 0 {
        return Err(index_err(file, footer, "no summary section"));
    }
    if summary_start < MAGIC.len() || summary_start > footer {
        return Err(index_err(file, footer, format!("the footer puts the summary at byte {summary_start}, outside the file")));
    }
    // The summary CRC covers the summary section and the footer up to the CRC itself.
    let expected = read_u32(body, 16).ok_or_else(bad_footer)?;
    if expected != 0 {
        let found = crc32fast::hash(&map[summary_start..footer + RECORD_PREFIX_LEN + 16]);
        if found != expected {
            return Err(SchemaError::BadChecksum { file: file.to_owned(), offset: summary_start, what: "summary section", expected, found });
        }
    }
    let mut out = Summary::default();
    let mut at = summary_start;
    while at < footer {
        let (op, body, next) = record(map, at).filter(|r| r.2 <= footer).ok_or_else(|| index_err(file, at, "summary record runs past the summary section"))?;
        let mut b = Body { bytes: body, pos: 0 };
        let malformed = |what: &str| index_err(file, at, format!("malformed {what} record"));
        match op {
            OP_CHANNEL => {
                let id = b.u16().ok_or_else(|| malformed("channel"))?;
                let _schema = b.u16().ok_or_else(|| malformed("channel"))?;
                let topic = b.string().ok_or_else(|| malformed("channel"))?;
                out.channels.insert(id, topic.to_owned());
            }
            OP_CHUNK_INDEX => {
                let bad = || malformed("chunk index");
                let (_start, _end) = (b.u64().ok_or_else(bad)?, b.u64().ok_or_else(bad)?);
                let chunk_start_offset = b.u64().ok_or_else(bad)?;
                let _chunk_length = b.u64().ok_or_else(bad)?;
                let offsets = b.prefixed().ok_or_else(bad)?;
                if offsets.len() % 10 != 0 {
                    return Err(bad());
                }
                let message_index_offsets =
                    offsets.chunks_exact(10).map(|e| (u16::from_le_bytes([e[0], e[1]]), u64::from_le_bytes(e[2..10].try_into().expect("8 bytes")))).collect();
                let _message_index_length = b.u64().ok_or_else(bad)?;
                let compression = b.string().ok_or_else(bad)?.to_owned();
                out.chunk_indexes.push(ChunkIndex { chunk_start_offset, message_index_offsets, compression });
            }
            OP_METADATA_INDEX => {
                let bad = || malformed("metadata index");
                let offset = b.u64().ok_or_else(bad)?;
                let _length = b.u64().ok_or_else(bad)?;
                let name = b.string().ok_or_else(bad)?;
                out.metadata_indexes.insert(name.to_owned(), offset);
            }
            _ => {} // schemas, statistics, offsets: not needed to find messages
        }
        at = next;
    }
    Ok(out)
}

/// The named metadata record's key-value map, found through the summary.
pub fn metadata_record(map: &[u8], summary: &Summary, name: &str, file: &Path) -> SchemaResult<Option<BTreeMap<String, String>>> {
    let Some(&offset) = summary.metadata_indexes.get(name) else { return Ok(None) };
    let at = usize::try_from(offset).unwrap_or(usize::MAX);
    let bad = |what: &str| index_err(file, at, format!("metadata record `{name}`: {what}"));
    let (op, body, _) = record(map, at).ok_or_else(|| bad("runs past the end of the file"))?;
    if op != OP_METADATA {
        return Err(bad("no metadata record at the offset its index gives"));
    }
    let mut b = Body { bytes: body, pos: 0 };
    if b.string().ok_or_else(|| bad("malformed name"))? != name {
        return Err(bad("its name differs from its index's"));
    }
    let entries = b.prefixed().ok_or_else(|| bad("the map runs past the record"))?;
    let mut m = Body { bytes: entries, pos: 0 };
    let mut out = BTreeMap::new();
    while m.pos < entries.len() {
        let k = m.string().ok_or_else(|| bad("malformed key"))?;
        let v = m.string().ok_or_else(|| bad("malformed value"))?;
        out.insert(k.to_owned(), v.to_owned());
    }
    Ok(Some(out))
}

/// The messages of each topic, in log-time order (then file order). The error says what is
/// wrong and at which byte. `done_with` is told each chunk's byte range (with its message
/// indexes) once its checksum and its messages have been read (a caller reading a map may
/// let those pages go: see `Dataset::release_resident`).
pub fn message_ranges(map: &[u8], summary: &Summary, file: &Path, done_with: &dyn Fn(usize, usize)) -> SchemaResult<BTreeMap<String, Vec<MessageAt>>> {
    let mut out: BTreeMap<String, Vec<MessageAt>> = BTreeMap::new();
    for ci in &summary.chunk_indexes {
        let chunk = usize::try_from(ci.chunk_start_offset).unwrap_or(usize::MAX);
        if !ci.compression.is_empty() {
            return Err(index_err(file, chunk, format!("chunk is {}-compressed; salsa writes uncompressed chunks", ci.compression)));
        }
        // Chunk record: opcode, length, then start/end time, uncompressed size, crc, the
        // compression string, the records' length, the records.
        let past_end = || index_err(file, chunk, "chunk runs past the end of the file");
        let (_, body, _) = record(map, chunk).ok_or_else(past_end)?;
        let expected = read_u32(body, CHUNK_FIXED_LEN - 4).ok_or_else(past_end)?;
        let mut b = Body { bytes: body, pos: CHUNK_FIXED_LEN };
        b.string().ok_or_else(past_end)?;
        let records_len = usize::try_from(b.u64().ok_or_else(past_end)?).map_err(|_| past_end())?;
        let records = chunk + RECORD_PREFIX_LEN + b.pos;
        let records_end = records.checked_add(records_len).filter(|&e| e <= chunk + RECORD_PREFIX_LEN + body.len()).ok_or_else(past_end)?;
        if expected != 0 {
            let found = crc32fast::hash(&map[records..records_end]);
            if found != expected {
                return Err(SchemaError::BadChecksum { file: file.to_owned(), offset: chunk, what: "chunk", expected, found });
            }
        }
        // The message indexes follow their chunk: their pages are let go with it.
        let mut read_to = records_end;
        for &(channel, index_at) in &ci.message_index_offsets {
            let index_at = usize::try_from(index_at).unwrap_or(usize::MAX);
            let bad_index = || index_err(file, index_at, "no message index where the chunk index says");
            let (op, body, index_end) = record(map, index_at).ok_or_else(bad_index)?;
            read_to = read_to.max(index_end);
            let mut b = Body { bytes: body, pos: 0 };
            if op != OP_MESSAGE_INDEX || b.u16() != Some(channel) {
                return Err(bad_index());
            }
            let entries = b.prefixed().ok_or_else(bad_index)?;
            if entries.len() % 16 != 0 {
                return Err(bad_index());
            }
            let topic = summary
                .channels
                .get(&channel)
                .ok_or_else(|| index_err(file, index_at, format!("message index of channel {channel}, which the summary does not have")))?;
            let list = out.entry(topic.clone()).or_default();
            for e in entries.chunks_exact(16) {
                let log_time = u64::from_le_bytes(e[..8].try_into().expect("8 bytes"));
                let offset = u64::from_le_bytes(e[8..].try_into().expect("8 bytes"));
                let not_a_message = |at: usize| index_err(file, at, "the message index points here, where there is no message");
                let at =
                    usize::try_from(offset).ok().and_then(|o| records.checked_add(o)).filter(|&a| a < records_end).ok_or_else(|| not_a_message(records))?;
                let (op, body, next) = record(map, at).ok_or_else(|| not_a_message(at))?;
                if op != OP_MESSAGE || body.len() < MESSAGE_HEADER_LEN || next > records_end || read_u16(body, 0) != Some(channel) {
                    return Err(not_a_message(at));
                }
                let sequence = read_u32(body, 2).ok_or_else(|| not_a_message(at))?;
                list.push(MessageAt { sequence, log_time, data: (at + RECORD_PREFIX_LEN + MESSAGE_HEADER_LEN, body.len() - MESSAGE_HEADER_LEN) });
            }
        }
        done_with(chunk, read_to - chunk);
    }
    for list in out.values_mut() {
        list.sort_by_key(|m| (m.log_time, m.data.0));
    }
    Ok(out)
}
