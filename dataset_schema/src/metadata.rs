//! The `salsa.dataset` metadata record: what built the dataset, from which bags, and which
//! bags failed.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Major.minor of the dataset format (SPEC.md, "Versioning"): bump the major on any change
/// a reader of the previous version would misread.
pub const FORMAT_VERSION: &str = "3.1";

/// The major of a `MAJOR.MINOR` format version; none when it is not one.
pub fn major_version(version: &str) -> Option<u32> {
    version.split('.').next().and_then(|m| m.parse().ok())
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BagRecord {
    pub name: String,
    pub size: u64,
    /// BLAKE3 of the whole file, hex.
    pub blake3: String,
    pub robot: String,
    pub frames: u64,
    /// Why frames or points were skipped (reason -> count).
    pub skipped: BTreeMap<String, u64>,
    pub warnings: Vec<String>,
    /// The camera's intrinsics as the bag records them (`sensor_msgs/CameraInfo`), which a
    /// build prefers over the robot profile's; none where the bag has no such topic.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_info: Option<CameraInfo>,
}

/// A `sensor_msgs/CameraInfo`'s image size, pinhole model (from K) and distortion, and the
/// topic it came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub topic: String,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion_model: String,
    pub d: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailedBag {
    pub name: String,
    pub size: Option<u64>,
    pub error: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMetadata {
    pub format_version: String,
    pub tool_version: String,
    /// "complete" when every source bag was labelled, "partial" when some failed.
    pub status: String,
    /// The effective configuration, as JSON.
    pub config: serde_json::Value,
    pub bags: Vec<BagRecord>,
    pub failed_bags: Vec<FailedBag>,
}

impl DatasetMetadata {
    /// The MCAP metadata record's string map. Values are JSON where they are structured.
    pub fn to_map(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("format_version".into(), self.format_version.clone());
        m.insert("tool_version".into(), self.tool_version.clone());
        m.insert("status".into(), self.status.clone());
        m.insert("config".into(), self.config.to_string());
        m.insert("bags".into(), serde_json::to_string(&self.bags).expect("serializable"));
        m.insert("failed_bags".into(), serde_json::to_string(&self.failed_bags).expect("serializable"));
        m
    }

    pub fn from_map(m: &BTreeMap<String, String>) -> Result<Self, String> {
        let get = |k: &str| m.get(k).ok_or_else(|| format!("metadata key `{k}` missing"));
        let json = |k: &str| -> Result<serde_json::Value, String> { serde_json::from_str(get(k)?).map_err(|e| format!("metadata key `{k}`: {e}")) };
        Ok(Self {
            format_version: get("format_version")?.clone(),
            tool_version: get("tool_version")?.clone(),
            status: get("status")?.clone(),
            config: json("config")?,
            bags: serde_json::from_value(json("bags")?).map_err(|e| format!("metadata key `bags`: {e}"))?,
            failed_bags: serde_json::from_value(json("failed_bags")?).map_err(|e| format!("metadata key `failed_bags`: {e}"))?,
        })
    }
}
