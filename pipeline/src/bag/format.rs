//! ROS1 bag format 2.0 records: opcodes, header fields and their parsing.
//! Reference: the rosbag "Bag Format 2.0" description.

pub const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

pub const OP_MESSAGE_DATA: u8 = 0x02;
pub const OP_BAG_HEADER: u8 = 0x03;
pub const OP_INDEX_DATA: u8 = 0x04;
pub const OP_CHUNK: u8 = 0x05;
pub const OP_CHUNK_INFO: u8 = 0x06;
pub const OP_CONNECTION: u8 = 0x07;

pub fn op_name(op: u8) -> &'static str {
    match op {
        OP_MESSAGE_DATA => "message data",
        OP_BAG_HEADER => "bag header",
        OP_INDEX_DATA => "index data",
        OP_CHUNK => "chunk",
        OP_CHUNK_INFO => "chunk info",
        OP_CONNECTION => "connection",
        _ => "unknown",
    }
}

/// A record header: `name=value` fields, each prefixed by its `uint32` length.
#[derive(Debug, Default)]
pub struct Fields<'a> {
    pub fields: Vec<(&'a [u8], &'a [u8])>,
}

impl<'a> Fields<'a> {
    pub fn parse(mut buf: &'a [u8]) -> Result<Self, String> {
        let mut fields = Vec::new();
        while !buf.is_empty() {
            if buf.len() < 4 {
                return Err(format!("{} stray bytes after the last header field", buf.len()));
            }
            let len = u32::from_le_bytes(buf[..4].try_into().expect("4")) as usize;
            buf = &buf[4..];
            if len > buf.len() {
                return Err(format!("header field of {len} bytes, only {} left", buf.len()));
            }
            let field = &buf[..len];
            buf = &buf[len..];
            let eq = field.iter().position(|&b| b == b'=').ok_or_else(|| format!("header field without '=': {:?}", String::from_utf8_lossy(field)))?;
            fields.push((&field[..eq], &field[eq + 1..]));
        }
        Ok(Self { fields })
    }

    pub fn get(&self, name: &str) -> Option<&'a [u8]> {
        self.fields.iter().find(|(k, _)| *k == name.as_bytes()).map(|(_, v)| *v)
    }

    pub fn require(&self, name: &str) -> Result<&'a [u8], String> {
        self.get(name).ok_or_else(|| format!("header field `{name}` missing"))
    }

    pub fn op(&self) -> Result<u8, String> {
        let v = self.require("op")?;
        if v.len() != 1 {
            return Err(format!("`op` field has {} bytes, expected 1", v.len()));
        }
        Ok(v[0])
    }

    pub fn u32(&self, name: &str) -> Result<u32, String> {
        let v = self.require(name)?;
        Ok(u32::from_le_bytes(v.try_into().map_err(|_| format!("`{name}` has {} bytes, expected 4", v.len()))?))
    }

    pub fn u64(&self, name: &str) -> Result<u64, String> {
        let v = self.require(name)?;
        Ok(u64::from_le_bytes(v.try_into().map_err(|_| format!("`{name}` has {} bytes, expected 8", v.len()))?))
    }

    /// ROS `time`: `uint32` seconds then `uint32` nanoseconds, as nanoseconds.
    pub fn time(&self, name: &str) -> Result<i64, String> {
        let v = self.require(name)?;
        if v.len() != 8 {
            return Err(format!("`{name}` has {} bytes, expected 8", v.len()));
        }
        Ok(time_ns(v))
    }

    pub fn string(&self, name: &str) -> Result<String, String> {
        let v = self.require(name)?;
        String::from_utf8(v.to_vec()).map_err(|_| format!("`{name}` is not UTF-8"))
    }
}

pub fn time_ns(v: &[u8]) -> i64 {
    let s = u32::from_le_bytes(v[..4].try_into().expect("4")) as i64;
    let ns = u32::from_le_bytes(v[4..8].try_into().expect("4")) as i64;
    s * 1_000_000_000 + ns
}

/// One record's placement in a buffer: its header bytes and its data bytes.
#[derive(Debug, Clone, Copy)]
pub struct RecordSpan {
    pub header: (usize, usize),
    pub data: (usize, usize),
    pub end: usize,
}

/// Locates the record starting at `pos` in `buf`, checking both lengths against the buffer.
pub fn record_at(buf: &[u8], pos: usize) -> Result<RecordSpan, String> {
    let read_len = |at: usize, what: &str| -> Result<usize, String> {
        if at.checked_add(4).is_none_or(|e| e > buf.len()) {
            return Err(format!("{what} length at byte {at} runs past the end ({} bytes)", buf.len()));
        }
        Ok(u32::from_le_bytes(buf[at..at + 4].try_into().expect("4")) as usize)
    };
    let hlen = read_len(pos, "header")?;
    let hstart = pos + 4;
    let hend = hstart
        .checked_add(hlen)
        .filter(|&e| e <= buf.len())
        .ok_or_else(|| format!("header of {hlen} bytes at byte {hstart} runs past the end ({} bytes)", buf.len()))?;
    let dlen = read_len(hend, "data")?;
    let dstart = hend + 4;
    let dend = dstart
        .checked_add(dlen)
        .filter(|&e| e <= buf.len())
        .ok_or_else(|| format!("data of {dlen} bytes at byte {dstart} runs past the end ({} bytes)", buf.len()))?;
    Ok(RecordSpan { header: (hstart, hend), data: (dstart, dend), end: dend })
}
