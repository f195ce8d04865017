//! `pairs.mcap`: the pairs a build made, and the people of every frame sent to the workers.

use crate::patch::PatchRect;
use crate::record::{doc_text, FieldVisitor, FieldVisitorMut, Ros1Field, Stored};
use crate::work::Pair;
use crate::{Ros1Reader, Ros1Writer, SchemaResult};

pub const PAIR_SCHEMA_NAME: &str = "salsa_msgs/PairRecord";
pub const PEOPLE_SCHEMA_NAME: &str = <FramePeople as crate::record::Message>::NAME;

pub const TOPIC_PAIRS: &str = "/salsa/pairs";
pub const TOPIC_PAIR_PATCH: &str = "/salsa/pairs/patch";
/// Format 1.x: the edited image, the whole frame.
pub const TOPIC_PAIR_EDITED: &str = "/salsa/pairs/edited";
pub const TOPIC_PAIR_MASK: &str = "/salsa/pairs/mask";
pub const TOPIC_PEOPLE: &str = "/salsa/people";
pub const BUILD_METADATA_NAME: &str = "salsa.build";

/// The stored layout of `salsa_msgs/PairRecord`, declared once: per format version that
/// added them, its fields in file order, each as its stored name, the value it stores and its
/// schema comment (the type is the value's); then, from the last version named, every other
/// field of `Pair` in the order `Pair` declares them, with `Pair`'s comments, except the
/// fields that are not stored here. A record of an older format ends where the first field it
/// lacks would begin, and reads back with the fields after it unknown (`Stored::unknown`).
/// The schema texts, the encoder, the decoder and the record's JSON (`salsa inspect pairs`,
/// the Python reader's `meta`) are generated from it: a field added at the end of `Pair`'s
/// declaration (`work.rs`) is stored, read and shown with no line here.
macro_rules! pair_record_layout {
    (
        $( since $since:literal { $( $name:ident = $($path:ident).+ $(, $doc:literal)? ; )* } )*
        then $rest_since:literal { every other field of pair except $($apart:ident),* $(,)? }
    ) => {
        /// The fields of `Pair` this record does not store.
        const PAIR_FIELDS_APART: &[&str] = &[$(stringify!($apart)),*];

        /// Where the named groups store a field of `Pair`: the `Pair` fields they name.
        fn pair_fields_named() -> Vec<&'static str> {
            let paths: &[&'static str] = &[$($(stringify!($($path).+),)*)*];
            let mut names = Vec::new();
            for path in paths {
                let mut parts = path.split('.').map(str::trim);
                if parts.next() == Some("pair") {
                    names.extend(parts.next());
                }
            }
            names
        }

        /// Each group's schema lines, in file order; the last is `Pair`'s other fields.
        fn layout_lines() -> Vec<(&'static str, Vec<String>)> {
            let rec = PairRecord::default();
            let mut lines = vec![$( ($since, vec![$( schema_line(ros_type_of(&rec.$($path).+), stringify!($name), concat!($($doc)?)), )*]), )*];
            let mut rest = RestLines(Vec::new());
            rec.pair.visit_fields(&mut rest);
            lines.push(($rest_since, rest.0));
            lines
        }

        /// The first `groups` groups of `rec` (the other fields of `Pair` are the last).
        fn write_layout(rec: &PairRecord, w: &mut Ros1Writer, groups: usize) {
            let mut group = 0;
            $(
                if group < groups {
                    $( Ros1Field::write(&rec.$($path).+, w); )*
                }
                group += 1;
            )*
            if group < groups {
                rec.pair.visit_fields(&mut RestWriter(w));
            }
        }

        /// A record: the first group always, each next one while bytes remain, then each of
        /// `Pair`'s other fields while bytes remain; the fields it lacks are unknown.
        fn read_layout(r: &mut Ros1Reader<'_>) -> SchemaResult<PairRecord> {
            let mut rec = PairRecord::default();
            let mut first = true;
            $(
                if first || r.remaining() > 0 {
                    $( rec.$($path).+ = Ros1Field::read(r, stringify!($name))?; )*
                } else {
                    $( rec.$($path).+ = Stored::unknown(); )*
                }
                first = false;
            )*
            let _ = first;
            rec.pair.visit_fields_mut(&mut RestReader(r))?;
            Ok(rec)
        }

        /// Every stored field under its stored name, as JSON.
        fn layout_json(rec: &PairRecord) -> serde_json::Map<String, serde_json::Value> {
            let mut m = serde_json::Map::new();
            $($( m.insert(stringify!($name).to_owned(), Stored::to_json(&rec.$($path).+)); )*)*
            rec.pair.visit_fields(&mut RestJson(&mut m));
            m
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
    // From 3.0 on (SPEC.md, "Versioning" says which version added which). Only verified pairs
    // are stored, so no drop reason; the images travel on their own channels.
    then "3.0" { every other field of pair except drop_reason, patch_png, mask_png }
}

/// The fields of `Pair` after the named groups, in its declaration order (computed once).
fn pair_fields_rest() -> &'static [&'static str] {
    static REST: std::sync::OnceLock<Vec<&'static str>> = std::sync::OnceLock::new();
    REST.get_or_init(|| {
        let named = pair_fields_named();
        Pair::FIELDS.iter().copied().filter(|f| !named.contains(f) && !PAIR_FIELDS_APART.contains(f)).collect()
    })
}

struct RestLines(Vec<String>);

impl FieldVisitor for RestLines {
    fn field<T: Stored>(&mut self, name: &'static str, doc: &'static [&'static str], _: &T) {
        if pair_fields_rest().contains(&name) {
            self.0.push(schema_line(T::ros_type(), name, &doc_text(doc)));
        }
    }
}

struct RestWriter<'w>(&'w mut Ros1Writer);

impl FieldVisitor for RestWriter<'_> {
    fn field<T: Stored>(&mut self, name: &'static str, _: &'static [&'static str], value: &T) {
        if pair_fields_rest().contains(&name) {
            value.write(self.0);
        }
    }
}

struct RestReader<'r, 'a>(&'r mut Ros1Reader<'a>);

impl FieldVisitorMut for RestReader<'_, '_> {
    fn field<T: Stored>(&mut self, name: &'static str, value: &mut T) -> SchemaResult<()> {
        if pair_fields_rest().contains(&name) {
            *value = if self.0.remaining() > 0 { T::read(self.0, name)? } else { T::unknown() };
        }
        Ok(())
    }
}

struct RestJson<'m>(&'m mut serde_json::Map<String, serde_json::Value>);

impl FieldVisitor for RestJson<'_> {
    fn field<T: Stored>(&mut self, name: &'static str, _: &'static [&'static str], value: &T) {
        if pair_fields_rest().contains(&name) {
            self.0.insert(name.to_owned(), value.to_json());
        }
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
        let rec = read_layout(&mut r)?;
        r.finish()?;
        Ok(rec)
    }

    /// The `salsa inspect pairs --json` object: every stored field under its stored name,
    /// except for these shapes: `backends` (the parsed `backends_json`), `saliency` (person and
    /// edited), `patch` (its rectangle, null for the whole frame) and null for an empty
    /// category, contrast or prompt.
    pub fn to_json(&self) -> serde_json::Value {
        use serde_json::Value;
        let mut m = layout_json(self);
        let mut take = |k: &str| m.remove(k).unwrap_or(Value::Null);
        let backends = match take("backends_json") {
            Value::String(s) => serde_json::from_str(&s).unwrap_or(Value::Null),
            _ => Value::Null,
        };
        let saliency = serde_json::json!({"person": take("saliency_person"), "edited": take("saliency_edited")});
        let rect: Vec<Value> = ["patch_x", "patch_y", "patch_width", "patch_height"].iter().map(|k| take(k)).collect();
        let patch = if self.pair.patch == PatchRect::default() {
            Value::Null
        } else {
            serde_json::json!({"x": rect[0], "y": rect[1], "width": rect[2], "height": rect[3]})
        };
        for k in ["category", "contrast", "prompt_id", "prompt_version"] {
            if m.get(k).is_some_and(|v| v.as_str() == Some("")) {
                m.insert(k.to_owned(), Value::Null);
            }
        }
        m.insert("backends".into(), backends);
        m.insert("saliency".into(), saliency);
        m.insert("patch".into(), patch);
        Value::Object(m)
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

    /// The stored names of a schema's fields, in file order.
    fn field_names(schema: &str) -> Vec<String> {
        schema.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()).filter_map(|l| l.split_whitespace().nth(1)).map(str::to_owned).collect()
    }

    #[test]
    fn the_layout_only_grows_at_its_end_and_stores_every_pair_field_but_those_apart() {
        // Format 3.0's fields, as its files hold them: every later format starts with them.
        let v3_0 = "pair_id bag frame_index stamp_ns variant kind category attributes contrast boxes path_distance \
                    saliency_person saliency_edited prompt_id prompt_version seed psnr_outside_mask verified backends_json \
                    worker_id patch_x patch_y patch_width patch_height seam real_fill_share off_surface_share";
        let v3_0: Vec<&str> = v3_0.split_whitespace().collect();
        let now = field_names(&pair_schema());
        assert_eq!(&now[..v3_0.len()], &v3_0[..], "a field of a released format moved: add new fields at the end of Pair");
        assert_eq!(field_names(&pair_schema_1x()), &v3_0[..20]);
        // Each field of Pair is stored (under its own name, or its parts' names) or kept apart.
        for field in Pair::FIELDS {
            let stored = now.iter().any(|n| n == field || n.starts_with(&format!("{field}_")));
            assert!(stored != PAIR_FIELDS_APART.contains(field), "{field}: stored and apart, or neither");
        }
        assert!(PAIR_FIELDS_APART.iter().all(|f| Pair::FIELDS.contains(f)));
    }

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
                off_surface_share: 0.125,
                cloned_share: 0.0625,
                ..Default::default()
            },
        };
        assert_eq!(PairRecord::decode(&p.encode()).unwrap(), p);
        // The last group of the layout is of the current major version or an older one.
        let major = crate::metadata::major_version;
        assert!(layout_lines().last().and_then(|(since, _)| major(since)) <= major(crate::FORMAT_VERSION));
        // A 3.0 record ends at the off-surface share, a 2.1 record at the share of real pixels,
        // a 2.0 record at the seam: the fields after read back as unknown.
        let bytes = p.encode();
        let v30 = PairRecord::decode(&bytes[..bytes.len() - 8]).unwrap();
        assert!(v30.pair.cloned_share.is_nan() && v30.pair.off_surface_share == 0.125);
        let v21 = PairRecord::decode(&bytes[..bytes.len() - 16]).unwrap();
        assert!(v21.pair.off_surface_share.is_nan() && v21.pair.real_fill_share == 0.75);
        let v2 = PairRecord::decode(&bytes[..bytes.len() - 24]).unwrap();
        assert!(v2.pair.real_fill_share.is_nan() && v2.pair.seam == 1.25 && v2.pair.patch == p.pair.patch);
        // A 1.x record has no patch: it reads back with none, the rest the same.
        let v1 = PairRecord::decode(&p.encode_1x()).unwrap();
        assert!(v1.pair.seam.is_nan());
        let mut expected = p.clone();
        expected.pair.patch = PatchRect::default();
        expected.pair.seam = v1.pair.seam;
        expected.pair.real_fill_share = v1.pair.real_fill_share;
        expected.pair.off_surface_share = v1.pair.off_surface_share;
        expected.pair.cloned_share = v1.pair.cloned_share;
        assert_eq!(format!("{v1:?}"), format!("{expected:?}"));
        assert_eq!(p.encode().len(), p.encode_1x().len() + 48);
        // The JSON every reader shows: each stored field, the reshaped ones as SPEC.md says.
        let want = serde_json::json!({
            "pair_id": "x", "kind": "object", "bag": "a.bag", "frame_index": 4, "stamp_ns": 9, "variant": "",
            "category": "trash_can", "attributes": [], "contrast": null, "boxes": [[1.0, 2.0, 3.0, 4.0]], "path_distance": [0.3],
            "saliency": {"person": 0.0, "edited": 0.0}, "prompt_id": null, "prompt_version": null, "backends": {}, "seed": 7,
            "psnr_outside_mask": 0.0, "seam": 1.25, "real_fill_share": 0.75, "off_surface_share": 0.125, "cloned_share": 0.0625, "patch": {"x": 3, "y": 4, "width": 5, "height": 6},
            "verified": true, "worker_id": "w",
        });
        assert_eq!(p.to_json(), want);
        let old = PairRecord::decode(&p.encode_1x()).unwrap().to_json();
        assert_eq!((&old["seam"], &old["real_fill_share"], &old["patch"]), (&serde_json::Value::Null, &serde_json::Value::Null, &serde_json::Value::Null));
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
