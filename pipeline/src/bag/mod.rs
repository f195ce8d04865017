//! A ROS1 bag 2.0 reader: the index (connections, chunk infos, per-chunk index data) is read
//! first without decompressing anything, then messages are read in time order through a small
//! cache of decompressed chunks, so memory stays bounded whatever the bag's length.

pub mod format;

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use format::*;

use crate::error::{SalsaError, SalsaResult};

/// Chunks larger than this (uncompressed) are refused: a corrupt size field must not make
/// the reader allocate gigabytes. rosbag's default chunk threshold is 768 KiB.
pub const MAX_CHUNK_BYTES: u64 = 512 << 20;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    None,
    Bz2,
    Lz4,
}

impl Compression {
    pub fn as_str(self) -> &'static str {
        match self {
            Compression::None => "none",
            Compression::Bz2 => "bz2",
            Compression::Lz4 => "lz4",
        }
    }
}

#[derive(Debug, Clone)]
pub struct Connection {
    pub id: u32,
    pub topic: String,
    pub msg_type: String,
    pub md5sum: String,
    pub definition: String,
}

#[derive(Debug, Clone)]
pub struct Chunk {
    /// Byte offset of the chunk record in the file.
    pub offset: u64,
    pub start_ns: i64,
    pub end_ns: i64,
    pub compression: Compression,
    pub uncompressed_size: u64,
    /// The chunk's data in the file.
    pub data: (usize, usize),
}

/// One message as the index places it: connection, record time, chunk and offset in it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct IndexEntry {
    pub time_ns: i64,
    pub chunk: u32,
    pub offset: u32,
    pub conn: u32,
}

pub struct Bag {
    pub path: PathBuf,
    pub name: String,
    map: memmap2::Mmap,
    /// Sorted by id.
    pub connections: Vec<Connection>,
    pub chunks: Vec<Chunk>,
    /// Every message, sorted by (time, chunk, offset).
    pub index: Vec<IndexEntry>,
}

impl std::fmt::Debug for Bag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bag").field("path", &self.path).field("chunks", &self.chunks.len()).finish()
    }
}

impl Bag {
    pub fn open(path: &Path) -> SalsaResult<Bag> {
        let io = |source| SalsaError::Io { bag: path.to_owned(), source };
        let file = std::fs::File::open(path).map_err(io)?;
        // The map is read-only and the bag is not expected to change while it is labelled;
        // memmap2's constructor is unsafe only for that reason.
        #[allow(unsafe_code)]
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io)?;
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let mut bag = Bag { path: path.to_owned(), name, map, connections: vec![], chunks: vec![], index: vec![] };
        bag.read_index()?;
        Ok(bag)
    }

    pub fn bytes(&self) -> &[u8] {
        &self.map
    }

    pub fn file_len(&self) -> u64 {
        self.map.len() as u64
    }

    pub fn connection(&self, id: u32) -> Option<&Connection> {
        self.connections.binary_search_by_key(&id, |c| c.id).ok().map(|i| &self.connections[i])
    }

    /// Topics in the bag, sorted, each with its type.
    pub fn topics(&self) -> BTreeMap<String, String> {
        self.connections.iter().map(|c| (c.topic.clone(), c.msg_type.clone())).collect()
    }

    fn truncated(&self, offset: u64, what: impl Into<String>) -> SalsaError {
        SalsaError::Truncated { bag: self.path.clone(), offset, file_len: self.file_len(), what: what.into() }
    }

    fn bad(&self, offset: u64, record: &'static str, what: impl Into<String>) -> SalsaError {
        SalsaError::BadRecord { bag: self.path.clone(), offset, record, what: what.into() }
    }

    fn field<T>(&self, r: Result<T, String>, offset: usize, record: &'static str) -> SalsaResult<T> {
        r.map_err(|w| self.bad(offset as u64, record, w))
    }

    /// Parses the record at `pos` of the file, expecting opcode `op`.
    fn record(&self, pos: usize, op: u8) -> SalsaResult<(Fields<'_>, &[u8], usize)> {
        let buf: &[u8] = &self.map;
        let span = record_at(buf, pos).map_err(|w| self.truncated(pos as u64, format!("{} record: {w}", op_name(op))))?;
        let fields = Fields::parse(&buf[span.header.0..span.header.1]).map_err(|w| self.bad(pos as u64, op_name(op), w))?;
        let found = fields.op().map_err(|w| self.bad(pos as u64, op_name(op), w))?;
        if found != op {
            return Err(self.bad(
                pos as u64,
                op_name(op),
                format!("opcode 0x{found:02x} ({}), expected 0x{op:02x}", op_name(found)),
            ));
        }
        Ok((fields, &buf[span.data.0..span.data.1], span.end))
    }

    fn read_index(&mut self) -> SalsaResult<()> {
        let len = self.map.len();
        if len < MAGIC.len() || &self.map[..MAGIC.len()] != MAGIC {
            let found = String::from_utf8_lossy(&self.map[..len.min(13)]).into_owned();
            if len == 0 {
                return Err(SalsaError::EmptyBag { bag: self.path.clone(), what: "the file has 0 bytes".into() });
            }
            return Err(SalsaError::NotABag { bag: self.path.clone(), found });
        }
        let pos = MAGIC.len();
        let (h, _, _) = self.record(pos, OP_BAG_HEADER)?;
        let index_pos = self.field(h.u64("index_pos"), pos, "bag header")?;
        let conn_count = self.field(h.u32("conn_count"), pos, "bag header")?;
        let chunk_count = self.field(h.u32("chunk_count"), pos, "bag header")?;
        if index_pos == 0 || conn_count == 0 && chunk_count == 0 {
            if index_pos == 0 {
                return Err(self.truncated(
                    pos as u64,
                    "the bag header has index_pos 0: the recording was not closed (reindex it with `rosbag reindex`)",
                ));
            }
            return Err(SalsaError::EmptyBag { bag: self.path.clone(), what: "no connections and no chunks".into() });
        }
        if index_pos >= len as u64 {
            return Err(self.truncated(
                index_pos,
                format!("the bag header places the index at byte {index_pos}, past the end of the file"),
            ));
        }

        let mut pos = index_pos as usize;
        let mut connections = Vec::with_capacity((conn_count as usize).min(4096));
        for _ in 0..conn_count {
            let at = pos;
            let (h, data, end) = self.record(pos, OP_CONNECTION)?;
            let conn = h.u32("conn").map_err(|w| self.bad(at as u64, "connection", w))?;
            let topic = h.string("topic").map_err(|w| self.bad(at as u64, "connection", w))?;
            let d = Fields::parse(data).map_err(|w| self.bad(at as u64, "connection", w))?;
            let s = |k: &str| d.get(k).map(|v| String::from_utf8_lossy(v).into_owned()).unwrap_or_default();
            let msg_type = d.string("type").map_err(|w| self.bad(at as u64, "connection", w))?;
            connections.push(Connection { id: conn, topic, msg_type, md5sum: s("md5sum"), definition: s("message_definition") });
            pos = end;
        }
        connections.sort_by_key(|c| c.id);
        connections.dedup_by_key(|c| c.id);
        self.connections = connections;

        let mut chunk_infos = Vec::with_capacity((chunk_count as usize).min(1 << 20));
        for _ in 0..chunk_count {
            let at = pos;
            let (h, data, end) = self.record(pos, OP_CHUNK_INFO)?;
            let ver = self.field(h.u32("ver"), at, "chunk info")?;
            if ver != 1 {
                return Err(self.bad(at as u64, "chunk info", format!("version {ver}, expected 1")));
            }
            let chunk_pos = self.field(h.u64("chunk_pos"), at, "chunk info")?;
            let start_ns = self.field(h.time("start_time"), at, "chunk info")?;
            let end_ns = self.field(h.time("end_time"), at, "chunk info")?;
            let count = self.field(h.u32("count"), at, "chunk info")?;
            if data.len() != count as usize * 8 {
                return Err(self.bad(at as u64, "chunk info", format!("{} data bytes for {count} connections, expected {}", data.len(), count as usize * 8)));
            }
            chunk_infos.push((chunk_pos, start_ns, end_ns));
            pos = end;
        }
        if chunk_infos.is_empty() {
            return Err(SalsaError::EmptyBag { bag: self.path.clone(), what: "no chunks (no messages were recorded)".into() });
        }

        let mut index = Vec::new();
        let mut chunks = Vec::with_capacity(chunk_infos.len());
        for (chunk_pos, start_ns, end_ns) in chunk_infos {
            if chunk_pos >= len as u64 {
                return Err(self.truncated(chunk_pos, "chunk info points past the end of the file"));
            }
            let at = chunk_pos as usize;
            let (h, _, end) = self.record(at, OP_CHUNK)?;
            let compression = h.string("compression").map_err(|w| self.bad(chunk_pos, "chunk", w))?;
            let compression = match compression.as_str() {
                "none" => Compression::None,
                "bz2" => Compression::Bz2,
                "lz4" => Compression::Lz4,
                _ => return Err(SalsaError::UnknownCompression { bag: self.path.clone(), offset: chunk_pos, compression }),
            };
            let size = h.u32("size").map_err(|w| self.bad(chunk_pos, "chunk", w))? as u64;
            if size > MAX_CHUNK_BYTES {
                return Err(self.bad(chunk_pos, "chunk", format!("{size} bytes uncompressed, more than the limit of {MAX_CHUNK_BYTES}")));
            }
            let span = record_at(&self.map, at).expect("checked by record()");
            let chunk_no = chunks.len() as u32;
            chunks.push(Chunk { offset: chunk_pos, start_ns, end_ns, compression, uncompressed_size: size, data: span.data });

            // The index data records of this chunk follow it, one per connection.
            let mut ipos = end;
            while ipos < index_pos as usize {
                let span = match record_at(&self.map, ipos) {
                    Ok(s) => s,
                    Err(_) => break,
                };
                let Ok(fields) = Fields::parse(&self.map[span.header.0..span.header.1]) else { break };
                if fields.op() != Ok(OP_INDEX_DATA) {
                    break;
                }
                let ver = self.field(fields.u32("ver"), ipos, "index data")?;
                let conn = self.field(fields.u32("conn"), ipos, "index data")?;
                let count = self.field(fields.u32("count"), ipos, "index data")? as usize;
                if ver != 1 {
                    return Err(self.bad(ipos as u64, "index data", format!("version {ver}, expected 1")));
                }
                if self.connection(conn).is_none() {
                    return Err(self.bad(ipos as u64, "index data", format!("connection {conn} is not declared in the index")));
                }
                let data = &self.map[span.data.0..span.data.1];
                if data.len() != count * 12 {
                    return Err(self.bad(ipos as u64, "index data", format!("{} data bytes for {count} entries, expected {}", data.len(), count * 12)));
                }
                for e in data.chunks_exact(12) {
                    let time_ns = time_ns(&e[..8]);
                    let offset = u32::from_le_bytes(e[8..12].try_into().expect("4"));
                    if offset as u64 >= size {
                        return Err(self.bad(ipos as u64, "index data", format!("message offset {offset} outside the chunk's {size} bytes")));
                    }
                    index.push(IndexEntry { time_ns, chunk: chunk_no, offset, conn });
                }
                ipos = span.end;
            }
        }
        if index.is_empty() {
            return Err(SalsaError::EmptyBag { bag: self.path.clone(), what: "the index lists no messages".into() });
        }
        index.sort_unstable();
        self.chunks = chunks;
        self.index = index;
        Ok(())
    }

    /// Decompresses a chunk into `out` (unused for uncompressed chunks, which are borrowed).
    fn decompress(&self, chunk: &Chunk, out: &mut Vec<u8>) -> SalsaResult<()> {
        let src = &self.map[chunk.data.0..chunk.data.1];
        let corrupt = |what: String| SalsaError::CorruptChunk {
            bag: self.path.clone(),
            offset: chunk.offset,
            compression: chunk.compression.as_str().into(),
            what,
        };
        out.clear();
        // Never trust the size field for the allocation: cap by what the compressed bytes
        // could plausibly expand to, and stop reading one byte past the declared size.
        out.reserve((chunk.uncompressed_size as usize).min(src.len().saturating_mul(16) + (1 << 20)));
        let limit = chunk.uncompressed_size + 1;
        let res = match chunk.compression {
            Compression::None => unreachable!("uncompressed chunks are borrowed"),
            Compression::Lz4 => lz4_flex::frame::FrameDecoder::new(src).take(limit).read_to_end(out),
            Compression::Bz2 => bzip2::read::BzDecoder::new(src).take(limit).read_to_end(out),
        };
        res.map_err(|e| corrupt(e.to_string()))?;
        if out.len() as u64 != chunk.uncompressed_size {
            return Err(corrupt(format!(
                "decompressed to {}{} bytes, the chunk header says {}",
                out.len(),
                if out.len() as u64 > chunk.uncompressed_size { "+" } else { "" },
                chunk.uncompressed_size
            )));
        }
        Ok(())
    }

    /// Calls `f` for each entry of `entries` (which must be sorted) with its message bytes.
    pub fn read_messages<F>(&self, entries: &[IndexEntry], mut f: F) -> SalsaResult<()>
    where
        F: FnMut(&Connection, &IndexEntry, &[u8]) -> SalsaResult<()>,
    {
        let mut cache = ChunkCache::new(4);
        for e in entries {
            let chunk = &self.chunks[e.chunk as usize];
            let buf: &[u8] = if chunk.compression == Compression::None {
                let d = &self.map[chunk.data.0..chunk.data.1];
                if d.len() as u64 != chunk.uncompressed_size {
                    return Err(SalsaError::CorruptChunk {
                        bag: self.path.clone(),
                        offset: chunk.offset,
                        compression: "none".into(),
                        what: format!("{} data bytes, the chunk header says {}", d.len(), chunk.uncompressed_size),
                    });
                }
                d
            } else {
                cache.get(e.chunk, |out| self.decompress(chunk, out))?
            };
            let conn = self.connection(e.conn).expect("validated when indexing");
            let at = e.offset as usize;
            let msg_err = |what: String| SalsaError::BadRecord {
                bag: self.path.clone(),
                offset: chunk.offset,
                record: "message data",
                what: format!("at byte {at} of the chunk ({} topic {}): {what}", chunk.compression.as_str(), conn.topic),
            };
            let span = record_at(buf, at).map_err(msg_err)?;
            let fields = Fields::parse(&buf[span.header.0..span.header.1]).map_err(msg_err)?;
            if fields.op() != Ok(OP_MESSAGE_DATA) {
                return Err(msg_err("not a message data record".into()));
            }
            if fields.u32("conn").map_err(msg_err)? != e.conn {
                return Err(msg_err(format!("connection differs from the index's {}", e.conn)));
            }
            f(conn, e, &buf[span.data.0..span.data.1])?;
        }
        Ok(())
    }
}

/// The last few decompressed chunks. Messages are read in time order and chunks are written
/// in time order, so a handful is enough for each chunk to be decompressed about once.
struct ChunkCache {
    slots: Vec<(u32, Vec<u8>, u64)>,
    capacity: usize,
    tick: u64,
}

impl ChunkCache {
    fn new(capacity: usize) -> Self {
        Self { slots: Vec::new(), capacity, tick: 0 }
    }

    fn get<F>(&mut self, chunk: u32, fill: F) -> SalsaResult<&[u8]>
    where
        F: FnOnce(&mut Vec<u8>) -> SalsaResult<()>,
    {
        self.tick += 1;
        if let Some(i) = self.slots.iter().position(|s| s.0 == chunk) {
            self.slots[i].2 = self.tick;
            return Ok(&self.slots[i].1);
        }
        let i = if self.slots.len() < self.capacity {
            self.slots.push((chunk, Vec::new(), self.tick));
            self.slots.len() - 1
        } else {
            let i = (0..self.slots.len()).min_by_key(|&i| self.slots[i].2).expect("non-empty");
            self.slots[i].0 = chunk;
            self.slots[i].2 = self.tick;
            i
        };
        if let Err(e) = fill(&mut self.slots[i].1) {
            self.slots[i].0 = u32::MAX;
            return Err(e);
        }
        Ok(&self.slots[i].1)
    }
}
