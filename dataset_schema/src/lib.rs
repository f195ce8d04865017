//! The salsa dataset format: the record types, their ros1msg encoding, and the metadata.
//! `SPEC.md` beside this crate is the normative description; this crate implements it.

pub mod bundle;
pub mod codec;
pub mod dataset;
pub mod definitions;
pub mod frame;
pub mod image;
pub mod index;
pub mod metadata;
pub mod names;
pub mod obstacles;
pub mod pairs;
pub mod patch;
pub mod people;
pub mod reader;
pub mod record;
pub mod work;

pub use codec::{Ros1Reader, Ros1Writer};
pub use dataset::Dataset;
pub use frame::{FrameRecord, Tier, Waypoint, WAYPOINTS};
pub use image::CompressedImage;
pub use metadata::{BagRecord, DatasetMetadata, FailedBag, FORMAT_VERSION};

/// The robot profiles (SPEC.md, "Robot profiles") as TOML: the defaults of salsa's config and
/// of the Python workers' camera models, from one file.
pub const ROBOT_PROFILES_TOML: &str = include_str!("../robots.toml");

/// Name of the MCAP metadata record that describes the dataset (SPEC.md, "Metadata").
pub const METADATA_NAME: &str = "salsa.dataset";

/// Channel topics inside `frames.mcap`.
pub const TOPIC_CAMERA: &str = "/salsa/camera/compressed";
pub const TOPIC_FRAMES: &str = "/salsa/frames";
pub const TOPIC_OBSTACLES: &str = "/salsa/obstacles";

#[derive(Debug, thiserror::Error)]
pub enum SchemaError {
    #[error("{context}: field `{field}` at byte {offset} needs {needed} bytes, {available} left")]
    Truncated { context: &'static str, field: &'static str, offset: usize, needed: usize, available: usize },
    #[error("{context}: field `{field}` at byte {offset} is not UTF-8")]
    BadUtf8 { context: &'static str, field: &'static str, offset: usize },
    #[error("{context}: {extra} bytes left over after the last field")]
    TrailingBytes { context: &'static str, extra: usize },
    #[error("{context}: field `{field}` has {found} elements, expected {expected}")]
    BadLength { context: &'static str, field: &'static str, expected: usize, found: usize },
    #[error("{context}: field `{field}` has value {value}, expected {expected}")]
    BadValue { context: &'static str, field: &'static str, value: String, expected: &'static str },
    #[error("{frame}: field `{field}` does not parse: {why}")]
    BadJson { frame: String, field: &'static str, why: String },
    #[error("{what} {value:?} is not a {what}: expected {expected}")]
    BadName { what: &'static str, value: String, expected: &'static str },
    #[error("{path}: {source}")]
    Io { path: std::path::PathBuf, source: std::io::Error },
    #[error("{path}: {why}")]
    NotADataset { path: std::path::PathBuf, why: &'static str },
    #[error("{file}: format version {found:?}: this reader reads formats 1.x to {known} and refuses another major version")]
    UnknownVersion { file: std::path::PathBuf, found: String, known: &'static str },
    #[error("{file}: byte {offset}: {what}")]
    BadIndex { file: std::path::PathBuf, offset: usize, what: String },
    #[error("{file}: {what}")]
    Inconsistent { file: std::path::PathBuf, what: String },
    #[error("{file}: byte {offset}: the {what}'s CRC32 is {found:#010x} where the file records {expected:#010x}: its bytes are damaged")]
    BadChecksum { file: std::path::PathBuf, offset: usize, what: &'static str, expected: u32, found: u32 },
    #[error("{file}: {source}")]
    InFile { file: std::path::PathBuf, source: Box<SchemaError> },
}

pub type SchemaResult<T> = Result<T, SchemaError>;

/// Every schema of the format, by name: the text written into the MCAP files and on the wire
/// (and the 1.x pair record and 1.x/2.x people, which a 1.1 build still writes).
pub fn schemas() -> [(&'static str, std::borrow::Cow<'static, str>); 11] {
    use record::Message;
    use std::borrow::Cow::{Borrowed, Owned};
    [
        (frame::FRAME_SCHEMA_NAME, Owned(frame::FrameRecord::schema())),
        (image::IMAGE_SCHEMA_NAME, Borrowed(image::IMAGE_SCHEMA)),
        (obstacles::OBSTACLES_SCHEMA_NAME, Owned(obstacles::Obstacles::schema())),
        (pairs::PAIR_SCHEMA_NAME, Owned(pairs::pair_schema())),
        ("salsa_msgs/PairRecord (1.x)", Owned(pairs::pair_schema_1x())),
        (pairs::PEOPLE_SCHEMA_NAME, Owned(pairs::FramePeople::schema())),
        ("salsa_msgs/FramePeople (1.x, 2.x)", Owned(people::people_schema(people::PeopleLayout::Json))),
        (work::WORK_ITEM_SCHEMA_NAME, Owned(work::WorkItem::schema())),
        (work::WORK_RESULT_SCHEMA_NAME, Owned(work::WorkResult::schema())),
        (bundle::PAIR_BUNDLE_SCHEMA_NAME, Owned(bundle::PairBundle::schema())),
        (bundle::FRAME_BUNDLE_SCHEMA_NAME, Owned(bundle::FrameBundle::schema())),
    ]
}

#[cfg(test)]
mod spec_tests {
    /// SPEC.md's appendix holds each schema as a ```msg NAME block: the spec and the code
    /// must say the same, byte for byte.
    #[test]
    fn spec_md_has_every_schema_as_the_code_writes_it() {
        let spec = include_str!("../SPEC.md");
        let mut wrong = Vec::new();
        for (name, text) in super::schemas() {
            let open = format!("```msg {name}\n");
            let found = spec.split_once(&open).and_then(|(_, rest)| rest.split_once("```\n")).map(|(block, _)| block);
            if found != Some(&*text) {
                wrong.push(format!("{open}{text}```\n"));
            }
        }
        assert!(wrong.is_empty(), "SPEC.md, \"Schemas\", differs from the code; the code says:\n\n{}", wrong.join("\n"));
    }
}
