//! ROS1 serialization primitives (little-endian, `uint32` length prefixes), used both for
//! the dataset's own messages and for decoding the messages of source bags.

use crate::{SchemaError, SchemaResult};

/// Appends ROS1-serialized values to a byte buffer.
#[derive(Default, Debug)]
pub struct Ros1Writer {
    pub buf: Vec<u8>,
}

impl Ros1Writer {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn with_capacity(n: usize) -> Self {
        Self { buf: Vec::with_capacity(n) }
    }
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn i8(&mut self, v: i8) {
        self.buf.push(v as u8);
    }
    pub fn u32(&mut self, v: u32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn i64(&mut self, v: i64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// A `float32[]`: its length, then the values.
    pub fn f32_array(&mut self, v: &[f32]) {
        self.u32(v.len() as u32);
        <f32 as crate::record::Ros1Field>::write_all(v, self);
    }

    pub fn f32(&mut self, v: f32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// ROS1 `time`: seconds and nanoseconds as two `uint32`.
    pub fn time(&mut self, ns: i64) {
        let ns = ns.max(0) as u64;
        self.u32((ns / 1_000_000_000) as u32);
        self.u32((ns % 1_000_000_000) as u32);
    }
    pub fn string(&mut self, s: &str) {
        self.bytes(s.as_bytes());
    }
    /// A variable-length `uint8[]`: length prefix, then the bytes untouched.
    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
    }
    pub fn into_inner(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads ROS1-serialized values from a byte slice, never past its end and never allocating
/// more than the slice holds (lengths are checked against what remains before use).
#[derive(Debug, Clone)]
pub struct Ros1Reader<'a> {
    data: &'a [u8],
    pos: usize,
    /// What is being read, for error messages (a message type, a field).
    context: &'static str,
}

impl<'a> Ros1Reader<'a> {
    pub fn new(data: &'a [u8], context: &'static str) -> Self {
        Self { data, pos: 0, context }
    }
    /// What is being read (a message type), for errors.
    pub fn context(&self) -> &'static str {
        self.context
    }
    pub fn position(&self) -> usize {
        self.pos
    }
    pub fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }
    fn short(&self, field: &'static str, needed: usize) -> SchemaError {
        SchemaError::Truncated { context: self.context, field, offset: self.pos, needed, available: self.remaining() }
    }
    pub fn take(&mut self, n: usize, field: &'static str) -> SchemaResult<&'a [u8]> {
        if n > self.remaining() {
            return Err(self.short(field, n));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    pub fn skip(&mut self, n: usize, field: &'static str) -> SchemaResult<()> {
        self.take(n, field).map(|_| ())
    }
    pub fn u8(&mut self, field: &'static str) -> SchemaResult<u8> {
        Ok(self.take(1, field)?[0])
    }
    pub fn i8(&mut self, field: &'static str) -> SchemaResult<i8> {
        Ok(self.take(1, field)?[0] as i8)
    }
    pub fn u32(&mut self, field: &'static str) -> SchemaResult<u32> {
        let b = self.take(4, field)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    pub fn i64(&mut self, field: &'static str) -> SchemaResult<i64> {
        let b = self.take(8, field)?;
        Ok(i64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
    pub fn u64(&mut self, field: &'static str) -> SchemaResult<u64> {
        let b = self.take(8, field)?;
        Ok(u64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
    pub fn f64(&mut self, field: &'static str) -> SchemaResult<f64> {
        let b = self.take(8, field)?;
        Ok(f64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
    /// A `float32[]`, its length checked against the bytes left.
    pub fn f32_array(&mut self, field: &'static str) -> SchemaResult<Vec<f32>> {
        let n = self.array_len(field, 4)?;
        <f32 as crate::record::Ros1Field>::read_n(self, n, field)
    }

    pub fn f32(&mut self, field: &'static str) -> SchemaResult<f32> {
        let b = self.take(4, field)?;
        Ok(f32::from_le_bytes(b.try_into().expect("4 bytes")))
    }
    pub fn time(&mut self, field: &'static str) -> SchemaResult<i64> {
        let s = self.u32(field)? as i64;
        let ns = self.u32(field)? as i64;
        Ok(s * 1_000_000_000 + ns)
    }
    /// A variable-length `uint8[]`, borrowed.
    pub fn bytes(&mut self, field: &'static str) -> SchemaResult<&'a [u8]> {
        let n = self.u32(field)? as usize;
        self.take(n, field)
    }
    pub fn string(&mut self, field: &'static str) -> SchemaResult<&'a str> {
        let offset = self.pos;
        let b = self.bytes(field)?;
        std::str::from_utf8(b).map_err(|_| SchemaError::BadUtf8 { context: self.context, field, offset })
    }
    /// An array length, checked against the bytes left given the smallest element size, so
    /// a corrupt count cannot make the caller allocate more than the message holds.
    pub fn array_len(&mut self, field: &'static str, min_element_size: usize) -> SchemaResult<usize> {
        let n = self.u32(field)? as usize;
        if n.saturating_mul(min_element_size.max(1)) > self.remaining() {
            return Err(self.short(field, n.saturating_mul(min_element_size.max(1))));
        }
        Ok(n)
    }
    pub fn finish(&self) -> SchemaResult<()> {
        if self.remaining() != 0 {
            return Err(SchemaError::TrailingBytes { context: self.context, extra: self.remaining() });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_primitives() {
        let mut w = Ros1Writer::new();
        w.u32(7);
        w.string("héllo");
        w.f64(-1.5);
        w.time(1_500_000_001);
        w.bytes(&[1, 2, 3]);
        let buf = w.into_inner();
        let mut r = Ros1Reader::new(&buf, "test");
        assert_eq!(r.u32("a").unwrap(), 7);
        assert_eq!(r.string("b").unwrap(), "héllo");
        assert_eq!(r.f64("c").unwrap(), -1.5);
        assert_eq!(r.time("d").unwrap(), 1_500_000_001);
        assert_eq!(r.bytes("e").unwrap(), &[1, 2, 3]);
        r.finish().unwrap();
    }

    #[test]
    fn huge_length_is_an_error_not_an_allocation() {
        let buf = [0xff, 0xff, 0xff, 0xff, 1, 2];
        let mut r = Ros1Reader::new(&buf, "test");
        let err = r.array_len("points", 16).unwrap_err();
        assert!(err.to_string().contains("points"), "{err}");
        let mut r = Ros1Reader::new(&buf, "test");
        assert!(r.bytes("data").is_err());
    }
}
