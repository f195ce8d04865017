//! A ROS1 bag 2.0 reader: the index (connections, chunk infos, per-chunk index data) is read
//! first without decompressing anything, then messages are read in time order through a small
//! cache of decompressed chunks, so memory stays bounded whatever the bag's length. The file
//! is read with positioned reads, not mapped: mapped pages that have been touched count in
//! the process's resident memory, which would then grow with the bag.

pub mod format;
pub mod info;
mod lz4;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::os::unix::fs::FileExt;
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
    /// The chunk's data in the file: offset and length.
    pub data: (u64, u64),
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
    file: File,
    len: u64,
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
        let file = File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let mut bag = Bag { path: path.to_owned(), name, file, len, connections: vec![], chunks: vec![], index: vec![] };
        bag.read_index()?;
        Ok(bag)
    }

    pub fn file_len(&self) -> u64 {
        self.len
    }

    fn read_exact_at(&self, buf: &mut [u8], pos: u64) -> SalsaResult<()> {
        self.file.read_exact_at(buf, pos).map_err(|source| SalsaError::Io { bag: self.path.clone(), source })
    }

    /// `len` bytes at `pos`, which the caller has checked lie inside the file.
    fn read_vec(&self, pos: u64, len: u64) -> SalsaResult<Vec<u8>> {
        let mut v = vec![0u8; len as usize];
        self.read_exact_at(&mut v, pos)?;
        Ok(v)
    }

    fn read_u32(&self, pos: u64, what: &str) -> SalsaResult<u32> {
        if pos + 4 > self.len {
            return Err(self.truncated(pos, format!("{what} length runs past the end")));
        }
        let mut b = [0u8; 4];
        self.read_exact_at(&mut b, pos)?;
        Ok(u32::from_le_bytes(b))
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

    fn field<T>(&self, r: Result<T, String>, offset: u64, record: &'static str) -> SalsaResult<T> {
        r.map_err(|w| self.bad(offset, record, w))
    }

    /// Reads the header of the record at `pos`, expecting opcode `op`. Returns the header
    /// bytes (parse them with `Fields::parse`) and the data's offset and length, checked to
    /// lie inside the file; the data itself is not read.
    fn record(&self, pos: u64, op: u8) -> SalsaResult<(Vec<u8>, (u64, u64))> {
        let name = op_name(op);
        let hlen = self.read_u32(pos, &format!("{name} record header"))? as u64;
        if pos + 4 + hlen + 4 > self.len {
            return Err(self.truncated(pos, format!("{name} record: header of {hlen} bytes runs past the end")));
        }
        let header = self.read_vec(pos + 4, hlen)?;
        let dlen = self.read_u32(pos + 4 + hlen, name)? as u64;
        let dpos = pos + 8 + hlen;
        if dpos + dlen > self.len {
            return Err(self.truncated(pos, format!("{name} record: data of {dlen} bytes at byte {dpos} runs past the end")));
        }
        let fields = Fields::parse(&header).map_err(|w| self.bad(pos, name, w))?;
        let found = fields.op().map_err(|w| self.bad(pos, name, w))?;
        if found != op {
            return Err(self.bad(pos, name, format!("opcode 0x{found:02x} ({}), expected 0x{op:02x}", op_name(found))));
        }
        Ok((header, (dpos, dlen)))
    }

    fn read_index(&mut self) -> SalsaResult<()> {
        let len = self.len;
        let mut magic = [0u8; 13];
        let n = (len as usize).min(magic.len());
        self.read_exact_at(&mut magic[..n], 0)?;
        if &magic[..n] != MAGIC {
            if len == 0 {
                return Err(SalsaError::EmptyBag { bag: self.path.clone(), what: "the file has 0 bytes".into() });
            }
            return Err(SalsaError::NotABag { bag: self.path.clone(), found: String::from_utf8_lossy(&magic[..n]).into_owned() });
        }
        let pos = MAGIC.len() as u64;
        let (hb, _) = self.record(pos, OP_BAG_HEADER)?;
        let h = Fields::parse(&hb).expect("parsed by record()");
        let index_pos = self.field(h.u64("index_pos"), pos, "bag header")?;
        let conn_count = self.field(h.u32("conn_count"), pos, "bag header")?;
        let chunk_count = self.field(h.u32("chunk_count"), pos, "bag header")?;
        if index_pos == 0 {
            return Err(self.truncated(pos, "the bag header has index_pos 0: the recording was not closed (reindex it with `rosbag reindex`)"));
        }
        if conn_count == 0 && chunk_count == 0 {
            return Err(SalsaError::EmptyBag { bag: self.path.clone(), what: "no connections and no chunks".into() });
        }
        if index_pos >= len {
            return Err(self.truncated(index_pos, format!("the bag header places the index at byte {index_pos}, past the end of the file")));
        }

        let mut pos = index_pos;
        // Counts from the file never size an allocation: a corrupt one would ask for gigabytes.
        let mut connections = Vec::new();
        for _ in 0..conn_count {
            let at = pos;
            let (hb, (dpos, dlen)) = self.record(pos, OP_CONNECTION)?;
            let h = Fields::parse(&hb).expect("parsed by record()");
            let conn = self.field(h.u32("conn"), at, "connection")?;
            let topic = self.field(h.string("topic"), at, "connection")?;
            let data = self.read_vec(dpos, dlen)?;
            let d = Fields::parse(&data).map_err(|w| self.bad(at, "connection", w))?;
            let s = |k: &str| d.get(k).map(|v| String::from_utf8_lossy(v).into_owned()).unwrap_or_default();
            let msg_type = self.field(d.string("type"), at, "connection")?;
            connections.push(Connection { id: conn, topic, msg_type, md5sum: s("md5sum"), definition: s("message_definition") });
            pos = dpos + dlen;
        }
        connections.sort_by_key(|c| c.id);
        connections.dedup_by_key(|c| c.id);
        self.connections = connections;

        let mut chunk_infos = Vec::new();
        for _ in 0..chunk_count {
            let at = pos;
            let (hb, (dpos, dlen)) = self.record(pos, OP_CHUNK_INFO)?;
            let h = Fields::parse(&hb).expect("parsed by record()");
            let ver = self.field(h.u32("ver"), at, "chunk info")?;
            if ver != 1 {
                return Err(self.bad(at, "chunk info", format!("version {ver}, expected 1")));
            }
            let chunk_pos = self.field(h.u64("chunk_pos"), at, "chunk info")?;
            let start_ns = self.field(h.time("start_time"), at, "chunk info")?;
            let end_ns = self.field(h.time("end_time"), at, "chunk info")?;
            let count = self.field(h.u32("count"), at, "chunk info")?;
            if dlen != count as u64 * 8 {
                return Err(self.bad(at, "chunk info", format!("{dlen} data bytes for {count} connections, expected {}", count as u64 * 8)));
            }
            chunk_infos.push((chunk_pos, start_ns, end_ns));
            pos = dpos + dlen;
        }
        if chunk_infos.is_empty() {
            return Err(SalsaError::EmptyBag { bag: self.path.clone(), what: "no chunks (no messages were recorded)".into() });
        }

        let mut index = Vec::new();
        let mut chunks = Vec::with_capacity(chunk_infos.len()); // as many as were read
        for (chunk_pos, start_ns, end_ns) in chunk_infos {
            if chunk_pos >= len {
                return Err(self.truncated(chunk_pos, "chunk info points past the end of the file"));
            }
            let (hb, data) = self.record(chunk_pos, OP_CHUNK)?;
            let h = Fields::parse(&hb).expect("parsed by record()");
            let compression = self.field(h.string("compression"), chunk_pos, "chunk")?;
            let compression = match compression.as_str() {
                "none" => Compression::None,
                "bz2" => Compression::Bz2,
                "lz4" => Compression::Lz4,
                _ => return Err(SalsaError::UnknownCompression { bag: self.path.clone(), offset: chunk_pos, compression }),
            };
            let size = self.field(h.u32("size"), chunk_pos, "chunk")? as u64;
            if size > MAX_CHUNK_BYTES {
                return Err(self.bad(chunk_pos, "chunk", format!("{size} bytes uncompressed, more than the limit of {MAX_CHUNK_BYTES}")));
            }
            let chunk_no = chunks.len() as u32;
            chunks.push(Chunk { offset: chunk_pos, start_ns, end_ns, compression, uncompressed_size: size, data });

            // The index data records of this chunk follow it, one per connection.
            let mut ipos = data.0 + data.1;
            while ipos < index_pos {
                let Ok((hb, (dpos, dlen))) = self.record(ipos, OP_INDEX_DATA) else { break };
                let fields = Fields::parse(&hb).expect("parsed by record()");
                let ver = self.field(fields.u32("ver"), ipos, "index data")?;
                let conn = self.field(fields.u32("conn"), ipos, "index data")?;
                let count = self.field(fields.u32("count"), ipos, "index data")? as u64;
                if ver != 1 {
                    return Err(self.bad(ipos, "index data", format!("version {ver}, expected 1")));
                }
                if self.connection(conn).is_none() {
                    return Err(self.bad(ipos, "index data", format!("connection {conn} is not declared in the index")));
                }
                if dlen != count * 12 {
                    return Err(self.bad(ipos, "index data", format!("{dlen} data bytes for {count} entries, expected {}", count * 12)));
                }
                let data = self.read_vec(dpos, dlen)?;
                for e in data.chunks_exact(12) {
                    let time_ns = time_ns(&e[..8]);
                    let offset = u32::from_le_bytes(e[8..12].try_into().expect("4"));
                    if offset as u64 >= size {
                        return Err(self.bad(ipos, "index data", format!("message offset {offset} outside the chunk's {size} bytes")));
                    }
                    index.push(IndexEntry { time_ns, chunk: chunk_no, offset, conn });
                }
                ipos = dpos + dlen;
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

    /// Reads a chunk and decompresses it into `out`; `scratch` holds the compressed bytes.
    fn load_chunk(&self, chunk: &Chunk, out: &mut Vec<u8>, scratch: &mut Vec<u8>) -> SalsaResult<()> {
        if chunk.compression == Compression::None {
            if chunk.data.1 != chunk.uncompressed_size {
                return Err(SalsaError::CorruptChunk {
                    bag: self.path.clone(),
                    offset: chunk.offset,
                    compression: "none".into(),
                    what: format!("{} data bytes, the chunk header says {}", chunk.data.1, chunk.uncompressed_size),
                });
            }
            out.resize(chunk.data.1 as usize, 0);
            return self.read_exact_at(out, chunk.data.0);
        }
        scratch.resize(chunk.data.1 as usize, 0);
        self.read_exact_at(scratch, chunk.data.0)?;
        let src: &[u8] = scratch;
        let corrupt =
            |what: String| SalsaError::CorruptChunk { bag: self.path.clone(), offset: chunk.offset, compression: chunk.compression.as_str().into(), what };
        let size = chunk.uncompressed_size as usize;
        if chunk.compression == Compression::Bz2 {
            // bz2 can expand a few bytes a thousandfold: grow the buffer as the data comes
            // (never trusting the size field for the allocation), one byte past the size.
            out.clear();
            out.reserve(size.min(src.len().saturating_mul(16) + (1 << 20)));
            bzip2::read::BzDecoder::new(src).take(size as u64 + 1).read_to_end(out).map_err(|e| corrupt(e.to_string()))?;
            if out.len() != size {
                let more = if out.len() > size { "+" } else { "" };
                return Err(corrupt(format!("decompressed to {}{more} bytes, the chunk header says {size}", out.len())));
            }
            return Ok(());
        }
        // lz4 expands at most 255-fold, so a size the data cannot reach is refused before
        // any allocation. Buffers are reused from chunk to chunk: resizing one to about the
        // same size writes nothing.
        if size > src.len().saturating_mul(255) + (1 << 16) {
            return Err(corrupt(format!("{} compressed bytes cannot expand to the {size} the chunk header says", src.len())));
        }
        out.resize(size, 0);
        if lz4::independent_blocks(src) {
            return lz4::decompress_frames(src, out).map_err(corrupt);
        }
        let mut decoder = lz4_flex::frame::FrameDecoder::new(src);
        let mut filled = 0;
        while filled < size {
            match decoder.read(&mut out[filled..]) {
                Ok(0) => return Err(corrupt(format!("decompressed to {filled} bytes, the chunk header says {size}"))),
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(corrupt(e.to_string())),
            }
        }
        match decoder.read(&mut [0u8; 1]) {
            Ok(0) => Ok(()),
            Ok(_) => Err(corrupt(format!("decompressed to more than the {size} bytes the chunk header says"))),
            Err(e) => Err(corrupt(e.to_string())),
        }
    }

    /// Decompresses every chunk and checks every message record against the index, chunk by
    /// chunk: the damage `read_messages` would meet, found up front.
    pub fn check_messages(&self) -> SalsaResult<()> {
        let mut entries = self.index.clone();
        entries.sort_unstable_by_key(|e| (e.chunk, e.offset));
        self.read_messages(&entries, |_, _, _| Ok(()))
    }

    /// Calls `f` for each entry of `entries` (which must be sorted) with its message bytes.
    ///
    /// Chunks are read and decompressed ahead, in the order the messages will need them, on
    /// one thread per core (decompressing and checking lz4 is the larger part of the work;
    /// `f` runs on this thread and the scheduler shares the cores): a bounded number of
    /// chunks is in flight, so memory stays flat in the bag's length.
    pub fn read_messages<F>(&self, entries: &[IndexEntry], f: F) -> SalsaResult<()>
    where
        F: FnMut(&Connection, &IndexEntry, &[u8]) -> SalsaResult<()>,
    {
        self.read_messages_inner(entries, false, f).map(|_| ())
    }

    /// `read_messages`, and the BLAKE3 of the whole file (hex)
    /// from the same reads: the compressed bytes of each chunk go to a hashing thread as
    /// they are read, and that thread reads only what lies between them (record headers,
    /// index records, chunks no entry needs), so each byte of the bag is read from the file
    /// once. A chunk whose bytes come before those of a chunk loaded earlier (unsorted
    /// chunks, or a chunk the cache loads twice) is not waited for: the hasher reads it
    /// itself when it gets there, so at most `PREFETCH_DEPTH` pieces wait per reader.
    pub fn read_messages_and_hash<F>(&self, entries: &[IndexEntry], f: F) -> SalsaResult<String>
    where
        F: FnMut(&Connection, &IndexEntry, &[u8]) -> SalsaResult<()>,
    {
        Ok(self.read_messages_inner(entries, true, f)?.expect("asked to hash"))
    }

    fn read_messages_inner<F>(&self, entries: &[IndexEntry], hash: bool, mut f: F) -> SalsaResult<Option<String>>
    where
        F: FnMut(&Connection, &IndexEntry, &[u8]) -> SalsaResult<()>,
    {
        let loads = load_sequence(entries);
        let readers = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, PREFETCH_THREADS_MAX).min(loads.len().max(1));
        // For each load, whether its compressed bytes go on to the hasher: the loads whose
        // data starts past everything handed on before, so the hasher takes them in order.
        let handed_on: Vec<bool> = if hash {
            let mut past = 0u64;
            loads
                .iter()
                .map(|&c| {
                    let data = self.chunks[c as usize].data;
                    let take = data.0 >= past;
                    if take {
                        past = data.0 + data.1;
                    }
                    take
                })
                .collect()
        } else {
            vec![false; loads.len()]
        };
        let free: std::sync::Mutex<Vec<Vec<u8>>> = Default::default();
        let free_raw: std::sync::Mutex<Vec<Vec<u8>>> = Default::default();
        std::thread::scope(|scope| {
            let mut ready = Vec::with_capacity(readers);
            let mut raw = Vec::with_capacity(readers);
            for k in 0..readers {
                let (tx, rx) = std::sync::mpsc::sync_channel::<SalsaResult<Vec<u8>>>(PREFETCH_DEPTH);
                let (raw_tx, raw_rx) = std::sync::mpsc::sync_channel::<Vec<u8>>(PREFETCH_DEPTH);
                ready.push(rx);
                raw.push(raw_rx);
                let (loads, free, free_raw, handed_on) = (&loads, &free, &free_raw, &handed_on);
                scope.spawn(move || {
                    let mut scratch = Vec::new();
                    for i in (k..loads.len()).step_by(readers) {
                        let chunk = &self.chunks[loads[i] as usize];
                        let mut out = free.lock().map(|mut v| v.pop()).ok().flatten().unwrap_or_default();
                        if handed_on[i] && scratch.capacity() == 0 {
                            scratch = free_raw.lock().map(|mut v| v.pop()).ok().flatten().unwrap_or_default();
                        }
                        let r = self.load_chunk(chunk, &mut out, &mut scratch);
                        let failed = r.is_err();
                        if !failed && handed_on[i] {
                            if chunk.compression == Compression::None {
                                // Read straight into `out`: the file's bytes are the chunk's.
                                scratch.clear();
                                scratch.extend_from_slice(&out);
                            }
                            // The hasher's piece goes first: the hasher takes pieces in load
                            // order, and the consumer may be waiting on an earlier load. If
                            // the hasher has stopped, on an error it reports, reading goes on.
                            let _ = raw_tx.send(std::mem::take(&mut scratch));
                        }
                        // A closed channel means the consumer stopped early: stop too.
                        if tx.send(r.map(|_| out)).is_err() || failed {
                            break;
                        }
                    }
                });
            }
            let plan = HashPlan { loads: &loads, handed_on: &handed_on, free_raw: &free_raw, raw, readers };
            let hasher = hash.then(move || scope.spawn(move || self.hash_alongside(plan)));
            let mut next_load = 0usize;
            let mut cache = ChunkCache::new(CHUNK_CACHE_SLOTS);
            for e in entries {
                let chunk = &self.chunks[e.chunk as usize];
                let buf = cache.get(e.chunk, |out| {
                    let rx = &ready[next_load % readers];
                    debug_assert_eq!(loads.get(next_load), Some(&e.chunk), "the cache replays the planned loads");
                    next_load += 1;
                    let loaded = rx.recv().expect("a reader sends each planned chunk or an error")?;
                    if let Ok(mut v) = free.lock() {
                        v.push(std::mem::replace(out, loaded));
                    }
                    Ok(())
                })?;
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
            drop(ready);
            match hasher {
                Some(h) => h.join().expect("hash thread").map(Some),
                None => Ok(None),
            }
        })
    }

    /// The hashing thread of `read_messages_and_hash`: the file's bytes in order, the pieces
    /// the readers hand on taken from them, the rest read here.
    fn hash_alongside(&self, plan: HashPlan) -> SalsaResult<String> {
        let HashPlan { loads, handed_on, free_raw, raw, readers } = plan;
        let mut h = blake3::Hasher::new();
        let mut buf = vec![0u8; 1 << 20];
        let mut pos = 0u64;
        let mut read_up_to = |h: &mut blake3::Hasher, pos: &mut u64, end: u64| -> SalsaResult<()> {
            while *pos < end {
                let n = ((end - *pos) as usize).min(buf.len());
                self.read_exact_at(&mut buf[..n], *pos)?;
                h.update(&buf[..n]);
                *pos += n as u64;
            }
            Ok(())
        };
        for (i, &c) in loads.iter().enumerate() {
            if !handed_on[i] {
                continue;
            }
            let (start, len) = self.chunks[c as usize].data;
            read_up_to(&mut h, &mut pos, start)?;
            // A closed channel: the reader stopped on an error, which the caller reports.
            let Ok(piece) = raw[i % readers].recv() else {
                return Err(SalsaError::Io { bag: self.path.clone(), source: std::io::Error::other("reading stopped before the hash was complete") });
            };
            debug_assert_eq!(piece.len() as u64, len);
            h.update(&piece);
            pos = start + len;
            if let Ok(mut v) = free_raw.lock() {
                v.push(piece);
            }
        }
        read_up_to(&mut h, &mut pos, self.len)?;
        Ok(h.finalize().to_hex().to_string())
    }
}

/// What the hashing thread of `read_messages_and_hash` works from: the planned loads,
/// which of them the readers hand on, a channel from each reader, and where the handed-on
/// buffers go back for reuse.
struct HashPlan<'a> {
    loads: &'a [u32],
    handed_on: &'a [bool],
    free_raw: &'a std::sync::Mutex<Vec<Vec<u8>>>,
    raw: Vec<std::sync::mpsc::Receiver<Vec<u8>>>,
    readers: usize,
}

/// Decompressed chunks kept for the messages still to read from them.
const CHUNK_CACHE_SLOTS: usize = 4;
/// Chunks each reading thread may have decompressed and waiting.
const PREFETCH_DEPTH: usize = 2;
const PREFETCH_THREADS_MAX: usize = 4;

/// The chunks reading `entries` in order loads, in order: the cache's misses, replayed on
/// the index alone so the chunks can be decompressed ahead of need.
fn load_sequence(entries: &[IndexEntry]) -> Vec<u32> {
    let mut loads = Vec::new();
    let mut cache = ChunkCache::new(CHUNK_CACHE_SLOTS);
    for e in entries {
        cache
            .get(e.chunk, |_| {
                loads.push(e.chunk);
                Ok(())
            })
            .expect("the replay loads nothing");
    }
    loads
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
