//! Datasets written by salsa's own writer from real JPEGs, for the build modules' tests.

// Helpers of a test crate unwrap like its tests (clippy.toml allows it in #[test] only).
#![allow(clippy::unwrap_used, dead_code)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use dataset_schema::metadata::CameraInfo;
use dataset_schema::{BagRecord, DatasetMetadata, FrameRecord, Waypoint, FORMAT_VERSION};
use salsa::config::Config;
use salsa::dataset::DatasetWriter;
use salsa::label::LabelledFrame;

pub const BAG: &str = "a.bag";
pub const CAMERA_TOPIC: &str = "/camera/rgb/image_raw/compressed";

pub fn jpeg(w: u32, h: u32) -> Vec<u8> {
    let mut out = Vec::new();
    image::RgbImage::from_pixel(w, h, image::Rgb([90, 120, 150])).write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Jpeg).unwrap();
    out
}

/// Frame `index` of [`BAG`], labelled, with an image of `size`.
pub fn frame(index: u32, size: (u32, u32)) -> LabelledFrame {
    let record = FrameRecord {
        bag: BAG.into(),
        index,
        camera_topic: CAMERA_TOPIC.into(),
        stamp_ns: 1_000_000_000 + i64::from(index) * 100_000_000,
        waypoints: std::array::from_fn(|i| Waypoint::new(0.4 * i as f64, 0.0, 0.0)),
        ..Default::default()
    };
    LabelledFrame { record, image_format: "jpeg".into(), image: jpeg(size.0, size.1), obstacles: None }
}

/// The metadata of a complete dataset of [`BAG`] (a jackal bag) with `frames` frames.
pub fn metadata(frames: u64, camera_info: Option<CameraInfo>) -> DatasetMetadata {
    let bag =
        BagRecord { name: BAG.into(), size: 1, blake3: "0".into(), robot: "jackal".into(), frames, skipped: BTreeMap::new(), warnings: vec![], camera_info };
    DatasetMetadata {
        format_version: FORMAT_VERSION.into(),
        tool_version: salsa::TOOL_VERSION.into(),
        status: "complete".into(),
        config: serde_json::to_value(Config::default()).unwrap(),
        bags: vec![bag],
        failed_bags: vec![],
    }
}

/// A fresh folder for one test.
pub fn fresh_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("salsa-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A labelled dataset of one jackal bag whose `frames` frames have `size` images.
pub fn dataset(name: &str, frames: u32, size: (u32, u32), camera_info: Option<CameraInfo>) -> PathBuf {
    let dir = fresh_dir(name);
    let config = Config::default();
    let mut writer = DatasetWriter::create(&dir).unwrap();
    let mut spool = writer.spool(config.label.obstacle_radius_m, config.label.obstacle_grid_m).unwrap();
    for index in 0..frames {
        spool.push(&frame(index, size)).unwrap();
    }
    writer.commit(spool).unwrap();
    writer.finish(&metadata(u64::from(frames), camera_info)).unwrap();
    dir
}
