//! Where each message's bytes lie in an MCAP file salsa wrote, found through the file's
//! summary (chunk indexes) and the chunks' message indexes, without reading the messages:
//! a reader or server opens a dataset in time independent of its size and touches only
//! what it returns. Works on the file's bytes (a memory map); no I/O here.

use std::collections::BTreeMap;

/// One message: its sequence, log time, and its data as a range of the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageAt {
    pub sequence: u32,
    pub log_time: u64,
    pub data: (usize, usize),
}

fn bad(what: impl std::fmt::Display) -> String {
    what.to_string()
}

/// The messages of each topic, in log-time order (then file order). The error says what is
/// wrong and at which byte.
pub fn message_ranges(map: &[u8]) -> Result<BTreeMap<String, Vec<MessageAt>>, String> {
    let summary = mcap::Summary::read(map).map_err(bad)?.ok_or_else(|| bad("no summary section"))?;
    let u64_at = |at: usize| map.get(at..at + 8).map(|b| u64::from_le_bytes(b.try_into().expect("8")));
    let mut out: BTreeMap<String, Vec<MessageAt>> = BTreeMap::new();
    for ci in &summary.chunk_indexes {
        if !ci.compression.is_empty() {
            return Err(bad(format!("chunk at byte {} is {}-compressed; salsa writes uncompressed chunks", ci.chunk_start_offset, ci.compression)));
        }
        // Chunk record: opcode, length, then start/end time, uncompressed size, crc, the
        // compression string, the records' length, the records.
        let body = ci.chunk_start_offset as usize + 9;
        let clen = map.get(body + 28..body + 32).map(|b| u32::from_le_bytes(b.try_into().expect("4")) as usize).ok_or_else(|| bad(format!("chunk at byte {} runs past the end", ci.chunk_start_offset)))?;
        let records = body + 32 + clen + 8;
        let indexes = summary.read_message_indexes(map, ci).map_err(|e| bad(format!("message index of the chunk at byte {}: {e}", ci.chunk_start_offset)))?;
        for (channel, entries) in indexes {
            let list = out.entry(channel.topic.clone()).or_default();
            for e in entries {
                let at = records + e.offset as usize;
                let len = u64_at(at + 1).ok_or_else(|| bad(format!("message at byte {at} runs past the end")))? as usize;
                if map.get(at) != Some(&0x05) || len < 22 || at + 9 + len > map.len() {
                    return Err(bad(format!("the message index points at byte {at}, where there is no message")));
                }
                let seq = u32::from_le_bytes(map[at + 11..at + 15].try_into().expect("4"));
                list.push(MessageAt { sequence: seq, log_time: e.log_time, data: (at + 9 + 22, len - 22) });
            }
        }
    }
    for list in out.values_mut() {
        list.sort_by_key(|m| (m.log_time, m.data.0));
    }
    Ok(out)
}
