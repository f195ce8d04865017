//! `sensor_msgs/CompressedImage`, the standard ROS1 message, so Foxglove shows the channel
//! as an image and the JPEG bytes of the source bag pass through untouched.

use crate::{Ros1Reader, Ros1Writer, SchemaResult};

pub const IMAGE_SCHEMA_NAME: &str = "sensor_msgs/CompressedImage";

pub const IMAGE_SCHEMA: &str = "\
std_msgs/Header header
string format
uint8[] data
================================================================================
MSG: std_msgs/Header
uint32 seq
time stamp
string frame_id
";

#[derive(Debug, Clone, PartialEq)]
pub struct CompressedImage<'a> {
    pub seq: u32,
    pub stamp_ns: i64,
    pub frame_id: &'a str,
    pub format: &'a str,
    pub data: &'a [u8],
}

impl<'a> CompressedImage<'a> {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Ros1Writer::with_capacity(self.data.len() + 64);
        w.u32(self.seq);
        w.time(self.stamp_ns);
        w.string(self.frame_id);
        w.string(self.format);
        w.bytes(self.data);
        w.into_inner()
    }

    pub fn decode(data: &'a [u8]) -> SchemaResult<Self> {
        let mut r = Ros1Reader::new(data, IMAGE_SCHEMA_NAME);
        let seq = r.u32("header.seq")?;
        let stamp_ns = r.time("header.stamp")?;
        let frame_id = r.string("header.frame_id")?;
        let format = r.string("format")?;
        let data = r.bytes("data")?;
        r.finish()?;
        Ok(Self { seq, stamp_ns, frame_id, format, data })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_keeps_bytes() {
        let jpeg = [0xff, 0xd8, 1, 2, 3, 0xff, 0xd9];
        let m = CompressedImage { seq: 1, stamp_ns: 5_000_000_007, frame_id: "camera", format: "jpeg", data: &jpeg };
        let enc = m.encode();
        assert_eq!(CompressedImage::decode(&enc).unwrap(), m);
    }
}
