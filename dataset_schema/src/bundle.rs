//! What `salsa serve` replies: a pair or a frame with its images, each part in the dataset's
//! own encoding and bytes as stored (dataset_schema/SPEC.md, "Serving").

use crate::record::Message;

pub const PAIR_BUNDLE_SCHEMA_NAME: &str = PairBundle::NAME;
pub const FRAME_BUNDLE_SCHEMA_NAME: &str = FrameBundle::NAME;

crate::ros1_records! {
    message PairBundle ("salsa_msgs/PairBundle", align 24) {
        /// salsa_msgs/PairRecord, as stored in pairs.mcap
        pair: Vec<u8>,
        /// salsa_msgs/Frame of the pair's frame, as stored in frames.mcap
        frame: Vec<u8>,
        /// the camera image's format (jpeg)
        original_format: String,
        /// the frame's camera image, as stored
        original: Vec<u8>,
        /// the edit: the patch (2.0) or the whole edited image (1.x), PNG as stored
        patch_png: Vec<u8>,
        /// 8-bit grey over the same rectangle, 255 inside the edit
        mask_png: Vec<u8>,
    }

    message FrameBundle ("salsa_msgs/FrameBundle", align 24) {
        /// salsa_msgs/Frame, as stored
        frame: Vec<u8>,
        image_format: String,
        /// the camera image, as stored
        image: Vec<u8>,
        /// salsa_msgs/Obstacles, empty when the frame had no scan
        obstacles: Vec<u8>,
        /// salsa_msgs/FramePeople (3.0, whatever the dataset's format), empty when the dataset is not built
        people: Vec<u8>,
    }
}

impl crate::record::Invariants for PairBundle {}
impl crate::record::Invariants for FrameBundle {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundles_round_trip_and_truncation_is_an_error() {
        let p = PairBundle {
            pair: b"rec".to_vec(),
            frame: b"frame".to_vec(),
            original_format: "jpeg".into(),
            original: b"\xff\xd8".to_vec(),
            patch_png: b"png".to_vec(),
            mask_png: b"m".to_vec(),
        };
        let bytes = p.encode();
        assert_eq!(PairBundle::decode(&bytes).unwrap(), p);
        assert!(PairBundle::decode(&bytes[..bytes.len() - 1]).is_err());
        let f = FrameBundle { frame: b"f".to_vec(), image_format: "jpeg".into(), image: b"i".to_vec(), obstacles: Vec::new(), people: b"p".to_vec() };
        assert_eq!(FrameBundle::decode(&f.encode()).unwrap(), f);
    }
}
