//! `pairs.mcap`: the pairs a build made, and the people of every frame sent to the workers.

use crate::patch::PatchRect;
use crate::record::Ros1Field;
use crate::work::{Boxes, Pair};
use crate::{Ros1Reader, Ros1Writer, SchemaResult};

pub const PAIR_SCHEMA_NAME: &str = "salsa_msgs/PairRecord";
pub const PEOPLE_SCHEMA_NAME: &str = "salsa_msgs/FramePeople";

pub const TOPIC_PAIRS: &str = "/salsa/pairs";
pub const TOPIC_PAIR_PATCH: &str = "/salsa/pairs/patch";
/// Format 1.x: the edited image, the whole frame.
pub const TOPIC_PAIR_EDITED: &str = "/salsa/pairs/edited";
pub const TOPIC_PAIR_MASK: &str = "/salsa/pairs/mask";
pub const TOPIC_PEOPLE: &str = "/salsa/people";
pub const BUILD_METADATA_NAME: &str = "salsa.build";

/// The fields a pair record has in every format version.
macro_rules! pair_record_fields {
    () => {
        "\
string pair_id
string bag
uint32 frame_index
int64 stamp_ns
string variant
string kind                 # object, appearance, contrast
string category             # object category, empty otherwise
string[] attributes         # what changed (appearance)
string contrast             # low, original, high; empty otherwise
float64[] boxes             # 4 per edited person: x0 y0 x1 y1, pixels
float64[] path_distance     # m, per edited person
float64 saliency_person     # delta E of the person against its surroundings
float64 saliency_edited     # the same of the edited region
string prompt_id
string prompt_version
uint64 seed
float64 psnr_outside_mask   # dB, 100 when identical
bool verified
string backends_json        # detector, segmenter, editor: name, version, weights hash
string worker_id
"
    };
}

pub const PAIR_SCHEMA: &str = concat!(
    "\
# One verified counterfactual pair (dataset_schema/SPEC.md, \"Pairs\"). Its edit is the patch
# (the /salsa/pairs/patch image) and the mask over it (/salsa/pairs/mask) of the same
# sequence; the original is the frame's image in frames.mcap (same bag and frame index), and
# the edited scene is that image, decoded, with the patch pasted at (patch_x, patch_y).
",
    pair_record_fields!(),
    "\
uint32 patch_x              # pixels, the patch's top left corner in the frame
uint32 patch_y
uint32 patch_width          # the patch PNG's size
uint32 patch_height
float64 seam                # gradient along the edit's border over its surroundings' (SPEC.md, \"Pairs\")
float64 real_fill_share     # share of the removal hole filled from nearby frames' pixels (2.1)
"
);

/// The record as format 1.x wrote it: no patch, the edited image is the whole frame.
pub const PAIR_SCHEMA_1X: &str = concat!(
    "\
# One verified counterfactual pair (dataset_schema/SPEC.md, \"Pairs\"). Its edited image and
# edit mask are the /salsa/pairs/edited and /salsa/pairs/mask messages of the same sequence;
# the original is the frame's image in frames.mcap (same bag and frame index).
",
    pair_record_fields!()
);

#[derive(Debug, Clone, PartialEq, Default)]
pub struct PairRecord {
    pub bag: String,
    pub frame_index: u32,
    pub stamp_ns: i64,
    pub backends_json: String,
    pub worker_id: String,
    /// The pair as the worker returned it (images travel on their own channels).
    pub pair: Pair,
}

impl PairRecord {
    /// The record as format 2.1 stores it, with its patch.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = self.encode_fields();
        let r = self.pair.patch;
        for v in [r.x, r.y, r.width, r.height] {
            w.u32(v);
        }
        w.f64(self.pair.seam);
        w.f64(self.pair.real_fill_share);
        w.into_inner()
    }

    /// The record as format 1.x stored it (`PAIR_SCHEMA_1X`): the pair's image is the frame.
    pub fn encode_1x(&self) -> Vec<u8> {
        self.encode_fields().into_inner()
    }

    fn encode_fields(&self) -> Ros1Writer {
        let p = &self.pair;
        let mut w = Ros1Writer::with_capacity(512);
        w.string(&p.pair_id);
        w.string(&self.bag);
        w.u32(self.frame_index);
        w.i64(self.stamp_ns);
        w.string(&p.variant);
        w.string(&p.kind);
        w.string(&p.category);
        w.u32(p.attributes.len() as u32);
        for a in &p.attributes {
            w.string(a);
        }
        w.string(&p.contrast);
        Ros1Field::write(&p.boxes, &mut w);
        Ros1Field::write(&p.path_distance, &mut w);
        w.f64(p.saliency_person);
        w.f64(p.saliency_edited);
        w.string(&p.prompt_id);
        w.string(&p.prompt_version);
        w.buf.extend_from_slice(&p.seed.to_le_bytes());
        w.f64(p.psnr_outside_mask);
        w.u8(p.verified as u8);
        w.string(&self.backends_json);
        w.string(&self.worker_id);
        w
    }

    /// A record of either format: one without the patch fields (1.x) has an all-zero
    /// `patch`, which `PatchRect::on_frame` reads as the whole frame.
    pub fn decode(data: &[u8]) -> SchemaResult<Self> {
        let mut r = Ros1Reader::new(data, PAIR_SCHEMA_NAME);
        let pair_id = r.string("pair_id")?.to_owned();
        let bag = r.string("bag")?.to_owned();
        let frame_index = r.u32("frame_index")?;
        let stamp_ns = r.i64("stamp_ns")?;
        let variant = r.string("variant")?.to_owned();
        let kind = r.string("kind")?.to_owned();
        let category = r.string("category")?.to_owned();
        let n = r.array_len("attributes", 4)?;
        let attributes = (0..n).map(|_| r.string("attributes").map(str::to_owned)).collect::<SchemaResult<_>>()?;
        let contrast = r.string("contrast")?.to_owned();
        let boxes = Boxes::read(&mut r, "boxes")?;
        let path_distance = Vec::<f64>::read(&mut r, "path_distance")?;
        let saliency_person = r.f64("saliency_person")?;
        let saliency_edited = r.f64("saliency_edited")?;
        let prompt_id = r.string("prompt_id")?.to_owned();
        let prompt_version = r.string("prompt_version")?.to_owned();
        let seed = r.i64("seed")? as u64;
        let psnr_outside_mask = r.f64("psnr_outside_mask")?;
        let verified = r.u8("verified")? != 0;
        let backends_json = r.string("backends_json")?.to_owned();
        let worker_id = r.string("worker_id")?.to_owned();
        // A 1.x record ends here: no patch (the whole frame), no seam measure, no real share.
        let (patch, seam) = if r.remaining() == 0 {
            (PatchRect::default(), f64::NAN)
        } else {
            (PatchRect { x: r.u32("patch_x")?, y: r.u32("patch_y")?, width: r.u32("patch_width")?, height: r.u32("patch_height")? }, r.f64("seam")?)
        };
        // A 2.0 record ends here: what share of the hole came from nearby frames is unknown.
        let real_fill_share = if r.remaining() == 0 { f64::NAN } else { r.f64("real_fill_share")? };
        r.finish()?;
        Ok(Self {
            bag,
            frame_index,
            stamp_ns,
            backends_json,
            worker_id,
            pair: Pair {
                pair_id,
                variant,
                kind,
                category,
                attributes,
                contrast,
                boxes,
                path_distance,
                saliency_person,
                saliency_edited,
                prompt_id,
                prompt_version,
                seed,
                psnr_outside_mask,
                verified,
                drop_reason: String::new(),
                seam,
                real_fill_share,
                patch,
                patch_png: Vec::new(),
                mask_png: Vec::new(),
            },
        })
    }

    /// The `salsa inspect pairs --json` object.
    pub fn to_json(&self) -> serde_json::Value {
        let p = &self.pair;
        let none_if_empty = |s: &str| if s.is_empty() { serde_json::Value::Null } else { serde_json::json!(s) };
        let backends: serde_json::Value = serde_json::from_str(&self.backends_json).unwrap_or(serde_json::Value::Null);
        serde_json::json!({
            "pair_id": p.pair_id,
            "kind": p.kind,
            "bag": self.bag,
            "frame_index": self.frame_index,
            "stamp_ns": self.stamp_ns,
            "variant": p.variant,
            "category": none_if_empty(&p.category),
            "attributes": p.attributes,
            "contrast": none_if_empty(&p.contrast),
            "boxes": p.boxes.0,
            "path_distance": p.path_distance,
            "saliency": {"person": p.saliency_person, "edited": p.saliency_edited},
            "prompt_id": none_if_empty(&p.prompt_id),
            "prompt_version": none_if_empty(&p.prompt_version),
            "backends": backends,
            "seed": p.seed,
            "psnr_outside_mask": p.psnr_outside_mask,
            "seam": if p.seam.is_finite() { serde_json::json!(p.seam) } else { serde_json::Value::Null },
            "real_fill_share": if p.real_fill_share.is_finite() { serde_json::json!(p.real_fill_share) } else { serde_json::Value::Null },
            "patch": if p.patch == PatchRect::default() {
                serde_json::Value::Null
            } else {
                serde_json::json!({"x": p.patch.x, "y": p.patch.y, "width": p.patch.width, "height": p.patch.height})
            },
            "verified": p.verified,
            "worker_id": self.worker_id,
        })
    }
}

crate::ros1_records! {
    /// What the workers found in one frame.
    message FramePeople ("salsa_msgs/FramePeople", align 28) {
        @const "uint8 STATUS_PAIRS=0";
        @const "uint8 STATUS_NO_PEOPLE=1";
        @const "uint8 STATUS_NO_RELEVANT_PEOPLE=2";
        @const "uint8 STATUS_ERROR=3";
        bag: String,
        frame_index: u32,
        stamp_ns: i64,
        status: u8,
        reason: String,
        /// detections: box, score, relevant, reason, ground, path_distance, ground_source, lidar_distance, camera_distance, disagreement, feet_visible, contact_px, contact_source, judged
        people_json: String,
        pairs_made: u32,
        pairs_verified: u32,
        /// [{variant, reason}] of the pairs that failed verification
        dropped_json: String,
        worker_id: String,
        /// work items sent for this frame (1 unless a worker failed)
        attempts: u32,
    }
}

impl crate::record::Invariants for FramePeople {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip() {
        let p = PairRecord {
            bag: "a.bag".into(),
            frame_index: 4,
            stamp_ns: 9,
            backends_json: "{}".into(),
            worker_id: "w".into(),
            pair: Pair {
                pair_id: "x".into(),
                kind: "object".into(),
                category: "trash_can".into(),
                boxes: Boxes(vec![[1.0, 2.0, 3.0, 4.0]]),
                path_distance: vec![0.3],
                seed: 7,
                verified: true,
                patch: PatchRect { x: 3, y: 4, width: 5, height: 6 },
                seam: 1.25,
                real_fill_share: 0.75,
                ..Default::default()
            },
        };
        assert_eq!(PairRecord::decode(&p.encode()).unwrap(), p);
        // A 2.0 record ends at the seam: the share of real pixels reads back as unknown.
        let bytes = p.encode();
        let v2 = PairRecord::decode(&bytes[..bytes.len() - 8]).unwrap();
        assert!(v2.pair.real_fill_share.is_nan() && v2.pair.seam == 1.25 && v2.pair.patch == p.pair.patch);
        // A 1.x record has no patch: it reads back with none, the rest the same.
        let v1 = PairRecord::decode(&p.encode_1x()).unwrap();
        assert!(v1.pair.seam.is_nan());
        let mut expected = p.clone();
        expected.pair.patch = PatchRect::default();
        expected.pair.seam = v1.pair.seam;
        expected.pair.real_fill_share = v1.pair.real_fill_share;
        assert_eq!(format!("{v1:?}"), format!("{expected:?}"));
        assert_eq!(p.encode().len(), p.encode_1x().len() + 32);
        let f = FramePeople {
            bag: "a.bag".into(),
            frame_index: 2,
            status: 2,
            reason: "no_relevant_people".into(),
            people_json: "[]".into(),
            attempts: 1,
            ..Default::default()
        };
        assert_eq!(FramePeople::decode(&f.encode()).unwrap(), f);
    }
}
