//! What `salsa serve` replies: a pair or a frame with its images, each part in the dataset's
//! own encoding and bytes as stored (dataset_schema/SPEC.md, "Serving").

use crate::{Ros1Reader, Ros1Writer, SchemaResult};

pub const PAIR_BUNDLE_SCHEMA_NAME: &str = "salsa_msgs/PairBundle";
pub const PAIR_BUNDLE_SCHEMA: &str = "\
uint8[] pair            # salsa_msgs/PairRecord, as stored in pairs.mcap
uint8[] frame           # salsa_msgs/Frame of the pair's frame, as stored in frames.mcap
string original_format  # the camera image's format (jpeg)
uint8[] original        # the frame's camera image, as stored
uint8[] patch_png       # the edit: the patch (2.0) or the whole edited image (1.x), PNG as stored
uint8[] mask_png        # 8-bit grey over the same rectangle, 255 inside the edit
";

pub const FRAME_BUNDLE_SCHEMA_NAME: &str = "salsa_msgs/FrameBundle";
pub const FRAME_BUNDLE_SCHEMA: &str = "\
uint8[] frame           # salsa_msgs/Frame, as stored
string image_format
uint8[] image           # the camera image, as stored
uint8[] obstacles       # salsa_msgs/Obstacles, empty when the frame had no scan
uint8[] people          # salsa_msgs/FramePeople (3.0, whatever the dataset's format), empty when the dataset is not built
";

#[derive(Debug, Clone, PartialEq, Default)]
pub struct PairBundle<'a> {
    pub pair: &'a [u8],
    pub frame: &'a [u8],
    pub original_format: &'a str,
    pub original: &'a [u8],
    pub patch_png: &'a [u8],
    pub mask_png: &'a [u8],
}

impl<'a> PairBundle<'a> {
    pub fn encode(&self) -> Vec<u8> {
        let n = self.pair.len() + self.frame.len() + self.original.len() + self.patch_png.len() + self.mask_png.len();
        let mut w = Ros1Writer::with_capacity(n + 64);
        w.bytes(self.pair);
        w.bytes(self.frame);
        w.string(self.original_format);
        w.bytes(self.original);
        w.bytes(self.patch_png);
        w.bytes(self.mask_png);
        w.into_inner()
    }

    pub fn decode(data: &'a [u8]) -> SchemaResult<Self> {
        let mut r = Ros1Reader::new(data, PAIR_BUNDLE_SCHEMA_NAME);
        let b = Self {
            pair: r.bytes("pair")?,
            frame: r.bytes("frame")?,
            original_format: r.string("original_format")?,
            original: r.bytes("original")?,
            patch_png: r.bytes("patch_png")?,
            mask_png: r.bytes("mask_png")?,
        };
        r.finish()?;
        Ok(b)
    }
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameBundle<'a> {
    pub frame: &'a [u8],
    pub image_format: &'a str,
    pub image: &'a [u8],
    pub obstacles: &'a [u8],
    pub people: &'a [u8],
}

impl<'a> FrameBundle<'a> {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Ros1Writer::with_capacity(self.frame.len() + self.image.len() + self.obstacles.len() + self.people.len() + 64);
        w.bytes(self.frame);
        w.string(self.image_format);
        w.bytes(self.image);
        w.bytes(self.obstacles);
        w.bytes(self.people);
        w.into_inner()
    }

    pub fn decode(data: &'a [u8]) -> SchemaResult<Self> {
        let mut r = Ros1Reader::new(data, FRAME_BUNDLE_SCHEMA_NAME);
        let b = Self {
            frame: r.bytes("frame")?,
            image_format: r.string("image_format")?,
            image: r.bytes("image")?,
            obstacles: r.bytes("obstacles")?,
            people: r.bytes("people")?,
        };
        r.finish()?;
        Ok(b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundles_round_trip_and_truncation_is_an_error() {
        let p = PairBundle { pair: b"rec", frame: b"frame", original_format: "jpeg", original: b"\xff\xd8", patch_png: b"png", mask_png: b"m" };
        let bytes = p.encode();
        assert_eq!(PairBundle::decode(&bytes).unwrap(), p);
        assert!(PairBundle::decode(&bytes[..bytes.len() - 1]).is_err());
        let f = FrameBundle { frame: b"f", image_format: "jpeg", image: b"i", obstacles: b"", people: b"p" };
        assert_eq!(FrameBundle::decode(&f.encode()).unwrap(), f);
    }
}
