//! `pairs.mcap`: the pairs a build made, and the people of every frame sent to the workers.

use crate::patch::PatchRect;
use crate::record::Ros1Field;
use crate::work::Pair;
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

/// The stored layout of `salsa_msgs/PairRecord`, declared once: per format version that
/// added them, its fields in file order, each as its stored name, the value it stores and its
/// schema comment (the type is the value's). A record of an older format ends where the first
/// group it lacks would begin. The schema texts, the encoder and the decoder are generated
/// from it: a field added to `Pair` is stored by one line here, in a group of its version.
macro_rules! pair_record_layout {
    ($( since $since:literal { $( $name:ident = $($path:ident).+ $(, $doc:literal)? ; )* } )*) => {
        /// Each group's schema lines, in file order.
        fn layout_lines() -> Vec<(&'static str, Vec<String>)> {
            let rec = PairRecord::default();
            vec![$( ($since, vec![$( schema_line(ros_type_of(&rec.$($path).+), stringify!($name), concat!($($doc)?)), )*]), )*]
        }

        /// The first `groups` groups of `rec`.
        fn write_layout(rec: &PairRecord, w: &mut Ros1Writer, groups: usize) {
            let mut group = 0;
            $(
                if group < groups {
                    $( Ros1Field::write(&rec.$($path).+, w); )*
                }
                group += 1;
            )*
            let _ = group;
        }

        /// A record and how many groups it has: the first always, each next one while bytes
        /// remain.
        fn read_layout(r: &mut Ros1Reader<'_>) -> SchemaResult<(PairRecord, usize)> {
            let mut rec = PairRecord::default();
            let mut groups = 0;
            $(
                if groups == 0 || r.remaining() > 0 {
                    $( rec.$($path).+ = Ros1Field::read(r, stringify!($name))?; )*
                    groups += 1;
                }
            )*
            Ok((rec, groups))
        }
    };
}

pair_record_layout! {
    since "1.0" {
        pair_id = pair.pair_id;
        bag = bag;
        frame_index = frame_index;
        stamp_ns = stamp_ns;
        variant = pair.variant;
        kind = pair.kind, "object, appearance, contrast";
        category = pair.category, "object category, empty otherwise";
        attributes = pair.attributes, "what changed (appearance)";
        contrast = pair.contrast, "low, original, high; empty otherwise";
        boxes = pair.boxes, "4 per edited person: x0 y0 x1 y1, pixels";
        path_distance = pair.path_distance, "m, per edited person";
        saliency_person = pair.saliency_person, "delta E of the person against its surroundings";
        saliency_edited = pair.saliency_edited, "the same of the edited region";
        prompt_id = pair.prompt_id;
        prompt_version = pair.prompt_version;
        seed = pair.seed;
        psnr_outside_mask = pair.psnr_outside_mask, "dB, 100 when identical";
        verified = pair.verified;
        backends_json = backends_json, "detector, segmenter, editor: name, version, weights hash";
        worker_id = worker_id;
    }
    since "2.0" {
        patch_x = pair.patch.x, "pixels, the patch's top left corner in the frame";
        patch_y = pair.patch.y;
        patch_width = pair.patch.width, "the patch PNG's size";
        patch_height = pair.patch.height;
        seam = pair.seam, "gradient along the edit's border over its surroundings' (SPEC.md, \"Pairs\")";
    }
    since "2.1" {
        real_fill_share = pair.real_fill_share, "share of the removal hole filled from nearby frames' pixels (2.1)";
    }
}

/// What a record of an older format says of the fields it lacks, where their default is
/// not it: its seam measure and its share of real pixels are unknown, not zero. (Its patch,
/// all zero, is the whole frame: `PatchRect::on_frame`.)
fn absent_fields(rec: &mut PairRecord, groups: usize) {
    if groups < 2 {
        rec.pair.seam = f64::NAN;
    }
    if groups < 3 {
        rec.pair.real_fill_share = f64::NAN;
    }
}

fn ros_type_of<T: Ros1Field>(_: &T) -> String {
    T::ros_type()
}

/// A schema line: type and name, and the comment from column 28.
fn schema_line(ros_type: String, name: &str, doc: &str) -> String {
    let field = format!("{ros_type} {name}");
    if doc.is_empty() {
        format!("{field}\n")
    } else {
        format!("{field:<27} # {doc}\n")
    }
}

/// The groups of format 1.x (no patch: the edited image is the whole frame), and of the
/// current format (all of them).
const GROUPS_1X: usize = 1;

fn layout_schema(header: &str, groups: usize) -> String {
    let mut s = header.to_owned();
    for (_, lines) in layout_lines().into_iter().take(groups) {
        s.extend(lines);
    }
    s
}

/// The record's schema as the current format writes it.
pub fn pair_schema() -> String {
    layout_schema(
        "\
# One verified counterfactual pair (dataset_schema/SPEC.md, \"Pairs\"). Its edit is the patch
# (the /salsa/pairs/patch image) and the mask over it (/salsa/pairs/mask) of the same
# sequence; the original is the frame's image in frames.mcap (same bag and frame index), and
# the edited scene is that image, decoded, with the patch pasted at (patch_x, patch_y).
",
        usize::MAX,
    )
}

/// The record's schema as format 1.x wrote it: no patch, the edited image is the whole frame.
pub fn pair_schema_1x() -> String {
    layout_schema(
        "\
# One verified counterfactual pair (dataset_schema/SPEC.md, \"Pairs\"). Its edited image and
# edit mask are the /salsa/pairs/edited and /salsa/pairs/mask messages of the same sequence;
# the original is the frame's image in frames.mcap (same bag and frame index).
",
        GROUPS_1X,
    )
}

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
    /// The record as the current format stores it, with its patch.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Ros1Writer::with_capacity(512);
        write_layout(self, &mut w, usize::MAX);
        w.into_inner()
    }

    /// The record as format 1.x stored it (`pair_schema_1x`): the pair's image is the frame.
    pub fn encode_1x(&self) -> Vec<u8> {
        let mut w = Ros1Writer::with_capacity(512);
        write_layout(self, &mut w, GROUPS_1X);
        w.into_inner()
    }

    /// A record of any format: one that ends early has the fields it lacks as
    /// `absent_fields` says.
    pub fn decode(data: &[u8]) -> SchemaResult<Self> {
        let mut r = Ros1Reader::new(data, PAIR_SCHEMA_NAME);
        let (mut rec, groups) = read_layout(&mut r)?;
        r.finish()?;
        absent_fields(&mut rec, groups);
        Ok(rec)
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
    /// A pair that failed verification, and why.
    message DroppedPair ("salsa_msgs/DroppedPair", align 28) {
        pair_id: String,
        variant: String,
        /// definitions.rs, DROP_REASONS
        reason: String,
    }

    /// What the workers found in one frame.
    message FramePeople ("salsa_msgs/FramePeople", align 34) {
        @const "uint8 STATUS_PAIRS=0";
        @const "uint8 STATUS_NO_PEOPLE=1";
        @const "uint8 STATUS_NO_RELEVANT_PEOPLE=2";
        @const "uint8 STATUS_ERROR=3";
        bag: String,
        frame_index: u32,
        stamp_ns: i64,
        status: u8,
        reason: String,
        /// every detection with its relevance decision, in detection order
        people: Vec<crate::work::Person>,
        pairs_made: u32,
        pairs_verified: u32,
        /// the pairs that failed verification
        dropped: Vec<crate::pairs::DroppedPair>,
        worker_id: String,
        /// work items sent for this frame (1 unless a worker failed)
        attempts: u32,
    }
}

impl crate::record::Invariants for DroppedPair {
    fn check(&self) -> SchemaResult<()> {
        if crate::definitions::DROP_REASONS.contains(&self.reason.as_str()) {
            Ok(())
        } else {
            Err(crate::SchemaError::BadValue {
                context: "salsa_msgs/DroppedPair",
                field: "reason",
                value: self.reason.clone(),
                expected: "a name of definitions.rs, DROP_REASONS",
            })
        }
    }
}

impl crate::record::Invariants for FramePeople {}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::work::Boxes;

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
        // The last group of the layout is of the current major version or an older one.
        let major = |v: &str| v.split('.').next().and_then(|m| m.parse::<u32>().ok());
        assert!(layout_lines().last().and_then(|(since, _)| major(since)) <= major(crate::FORMAT_VERSION));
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
            people: vec![crate::work::Person { r#box: [1.0, 2.0, 3.0, 4.0], reason: Some("area_small".into()), ..Default::default() }],
            dropped: vec![DroppedPair { pair_id: "x".into(), variant: "object/0".into(), reason: "bystander_changed".into() }],
            attempts: 1,
            ..Default::default()
        };
        assert_eq!(FramePeople::decode(&f.encode()).unwrap(), f);
    }
}
