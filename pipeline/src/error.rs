//! The one error type of the pipeline library. Every variant says which bag and where.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum SalsaError {
    #[error("{bag}: cannot read: {source}")]
    Io { bag: PathBuf, source: std::io::Error },
    #[error("{bag}: not a ROS1 bag 2.0 (first bytes {found:?}, expected \"#ROSBAG V2.0\")")]
    NotABag { bag: PathBuf, found: String },
    #[error("{bag}: empty bag: {what}")]
    EmptyBag { bag: PathBuf, what: String },
    #[error("{bag}: truncated at byte {offset}: {what} (file is {file_len} bytes)")]
    Truncated { bag: PathBuf, offset: u64, file_len: u64, what: String },
    #[error("{bag}: malformed {record} record at byte {offset}: {what}")]
    BadRecord { bag: PathBuf, offset: u64, record: &'static str, what: String },
    #[error("{bag}: chunk at byte {offset} uses compression {compression:?}, expected none, bz2 or lz4")]
    UnknownCompression { bag: PathBuf, offset: u64, compression: String },
    #[error("{bag}: corrupt chunk at byte {offset} ({compression}): {what}")]
    CorruptChunk { bag: PathBuf, offset: u64, compression: String, what: String },
    #[error("{bag}: malformed {msg_type} message on {topic} at record time {stamp_ns} ns (chunk at byte {chunk_offset}): {what}")]
    BadMessage { bag: PathBuf, topic: String, msg_type: String, stamp_ns: i64, chunk_offset: u64, what: String },
    #[error("{bag}: missing topic: none of {expected:?} ({what}); the bag has {present:?} (`salsa inspect bag` shows the settings that would label it)")]
    MissingTopic { bag: PathBuf, what: &'static str, expected: Vec<String>, present: Vec<String> },
    #[error(
        "{bag}: cannot tell the robot: no known odometry topic (jackal: /jackal_velocity_controller/odom, spot: /odom); the bag has {present:?}; pass --robot (`salsa inspect bag` shows the settings that would label it)"
    )]
    UnknownRobot { bag: PathBuf, present: Vec<String> },
    #[error("{bag}: topic {topic} has type {found}, expected {expected}")]
    WrongType { bag: PathBuf, topic: String, expected: String, found: String },
    #[error("{bag}: odometry on {topic} is not monotonic: message at record time {stamp_ns} ns has header stamp {header_ns} ns, before the previous message's {previous_header_ns} ns")]
    OdometryNotMonotonic { bag: PathBuf, topic: String, stamp_ns: i64, header_ns: i64, previous_header_ns: i64 },
    #[error("config: {0}")]
    Config(String),
    #[error("dataset {path}: {what}")]
    Dataset { path: PathBuf, what: String },
    #[error("the workers' identity (`{python} -m salsa_workers.identity`): {what}")]
    WorkerIdentity { python: PathBuf, what: String },
    #[error(transparent)]
    Schema(#[from] dataset_schema::SchemaError),
}

pub type SalsaResult<T> = Result<T, SalsaError>;
