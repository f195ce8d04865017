//! Where each message's bytes lie in an MCAP file salsa wrote, found through the file's
//! summary (chunk indexes) and the chunks' message indexes, without reading the messages:
//! a reader or server opens a dataset in time independent of its size and touches only
//! what it returns. Works on the file's bytes; no I/O here (`dataset.rs` maps the files).
//!
//! Every offset and length read from the file is checked against the file before it is
//! used: a damaged or hostile file gives an error naming the byte, never a panic or an
//! out-of-range slice.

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

const OP_MESSAGE: u8 = 0x05;
/// A message record's fixed fields: channel id (u16), sequence (u32), log and publish time (u64).
const MESSAGE_HEADER_LEN: usize = 22;
/// Opcode (u8) and record length (u64) before every record's body.
const RECORD_PREFIX_LEN: usize = 9;
/// A chunk record's fields before its compression string: start and end time, uncompressed
/// size (u64 each), uncompressed CRC (u32).
const CHUNK_FIXED_LEN: usize = 28;

fn index_err(file: &Path, offset: usize, what: impl std::fmt::Display) -> SchemaError {
    SchemaError::BadIndex { file: file.to_owned(), offset, what: what.to_string() }
}

fn read_u32(map: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(map.get(at..at.checked_add(4)?)?.try_into().ok()?))
}

fn read_u64(map: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(map.get(at..at.checked_add(8)?)?.try_into().ok()?))
}

/// The file's summary section (chunk and metadata indexes, channels).
pub fn summary(map: &[u8], file: &Path) -> SchemaResult<mcap::Summary> {
    mcap::Summary::read(map)
        .map_err(|source| SchemaError::Mcap { file: file.to_owned(), source })?
        .ok_or_else(|| index_err(file, map.len(), "no summary section"))
}

/// The named metadata record's key-value map, found through the summary.
pub fn metadata_record(map: &[u8], summary: &mcap::Summary, name: &str, file: &Path) -> SchemaResult<Option<BTreeMap<String, String>>> {
    let Some(idx) = summary.metadata_indexes.iter().find(|m| m.name == name) else { return Ok(None) };
    let record = mcap::read::metadata(map, idx).map_err(|source| SchemaError::Mcap { file: file.to_owned(), source })?;
    Ok(Some(record.metadata))
}

/// The messages of each topic, in log-time order (then file order). The error says what is
/// wrong and at which byte.
pub fn message_ranges(map: &[u8], summary: &mcap::Summary, file: &Path) -> SchemaResult<BTreeMap<String, Vec<MessageAt>>> {
    let mut out: BTreeMap<String, Vec<MessageAt>> = BTreeMap::new();
    for ci in &summary.chunk_indexes {
        let chunk = usize::try_from(ci.chunk_start_offset).map_err(|_| index_err(file, usize::MAX, "chunk offset beyond the address space"))?;
        if !ci.compression.is_empty() {
            return Err(index_err(file, chunk, format!("chunk is {}-compressed; salsa writes uncompressed chunks", ci.compression)));
        }
        // Chunk record: opcode, length, then start/end time, uncompressed size, crc, the
        // compression string, the records' length, the records.
        let past_end = || index_err(file, chunk, "chunk runs past the end of the file");
        let body = chunk.checked_add(RECORD_PREFIX_LEN).ok_or_else(past_end)?;
        let compression_len = read_u32(map, body + CHUNK_FIXED_LEN).ok_or_else(past_end)? as usize;
        let records_len_at = (body + CHUNK_FIXED_LEN + 4).checked_add(compression_len).ok_or_else(past_end)?;
        let records_len = read_u64(map, records_len_at).ok_or_else(past_end)?;
        let records = records_len_at + 8;
        let records_end = usize::try_from(records_len).ok().and_then(|n| records.checked_add(n)).filter(|&e| e <= map.len()).ok_or_else(past_end)?;
        let indexes = summary.read_message_indexes(map, ci).map_err(|source| SchemaError::Mcap { file: file.to_owned(), source })?;
        for (channel, entries) in indexes {
            let list = out.entry(channel.topic.clone()).or_default();
            for e in entries {
                let not_a_message = |at: usize| index_err(file, at, "the message index points here, where there is no message");
                let at =
                    usize::try_from(e.offset).ok().and_then(|o| records.checked_add(o)).filter(|&a| a < records_end).ok_or_else(|| not_a_message(records))?;
                let len = read_u64(map, at + 1).and_then(|l| usize::try_from(l).ok()).ok_or_else(|| not_a_message(at))?;
                let end = (at + RECORD_PREFIX_LEN).checked_add(len).filter(|&e| e <= records_end);
                if map.get(at) != Some(&OP_MESSAGE) || len < MESSAGE_HEADER_LEN || end.is_none() {
                    return Err(not_a_message(at));
                }
                let sequence = read_u32(map, at + RECORD_PREFIX_LEN + 2).ok_or_else(|| not_a_message(at))?;
                list.push(MessageAt { sequence, log_time: e.log_time, data: (at + RECORD_PREFIX_LEN + MESSAGE_HEADER_LEN, len - MESSAGE_HEADER_LEN) });
            }
        }
    }
    for list in out.values_mut() {
        list.sort_by_key(|m| (m.log_time, m.data.0));
    }
    Ok(out)
}
