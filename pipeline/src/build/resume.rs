//! When a build carries on from an earlier run, and when it starts over: `frames.mcap` is
//! reused when it was labelled from the same bags with the same label and robot settings;
//! journaled results count only when they came from the same job, seed, worker settings and
//! tool (SPEC.md, "Builds").

use std::path::{Path, PathBuf};

use dataset_schema::dataset::{Dataset, PAIRS_FILE};

use crate::config::Config;
use crate::error::{SalsaError, SalsaResult};

/// The build's folder of journal, inputs and logs.
pub fn build_dir(dataset: &Path) -> PathBuf {
    dataset.join(".build")
}

/// Whether `frames.mcap` is complete and labelled from these bags (names and sizes) with
/// these label and robot settings.
pub fn frames_up_to_date(dataset: &Path, bags: &[PathBuf], config: &Config) -> bool {
    let Ok(ds) = Dataset::open(dataset) else { return false };
    let meta = ds.metadata();
    if meta.status != "complete" {
        return false;
    }
    let want = serde_json::json!({"label": config.label, "robot": config.robot});
    let have = serde_json::json!({"label": meta.config.get("label"), "robot": meta.config.get("robot")});
    if want != have {
        return false;
    }
    let mut given: Vec<(String, u64)> =
        bags.iter().filter_map(|b| Some((b.file_name()?.to_string_lossy().into_owned(), std::fs::metadata(b).ok()?.len()))).collect();
    given.sort();
    let mut labelled: Vec<(String, u64)> = meta.bags.iter().map(|b| (b.name.clone(), b.size)).collect();
    labelled.sort();
    given == labelled
}

/// What the results depend on besides the frames, as the JSON kept in `.build/inputs.json`
/// and in `pairs.mcap`'s metadata.
pub fn inputs(config: &Config) -> String {
    let b = &config.build;
    let mut inputs = serde_json::json!({"job": b.job, "seed": b.seed, "worker": config.worker, "tool_version": crate::TOOL_VERSION});
    if b.calibrate_per_bag {
        inputs["calibration"] = serde_json::json!({"frames": b.calibration_frames, "min_people": b.calibration_min_people});
    }
    if b.whole_frame_patches() {
        inputs["pair_format"] = serde_json::json!(b.pair_format);
    }
    inputs.to_string()
}

/// Whether `pairs.mcap` is a complete build of these inputs.
pub fn pairs_up_to_date(dataset: &Path, inputs: &str) -> bool {
    Dataset::open(dataset)
        .ok()
        .and_then(|ds| ds.build_metadata().cloned())
        .is_some_and(|m| m.get("status").map(String::as_str) == Some("complete") && m.get("inputs").map(String::as_str) == Some(inputs))
}

fn remove(path: &Path, dir: bool) -> SalsaResult<()> {
    let r = if dir { std::fs::remove_dir_all(path) } else { std::fs::remove_file(path) };
    match r {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(SalsaError::Dataset { path: path.to_owned(), what: format!("cannot remove it: {e}") }),
        _ => Ok(()),
    }
}

/// Throws away the pairs and the journal: they belong to other frames or other inputs.
pub fn start_over(dataset: &Path) -> SalsaResult<()> {
    remove(&build_dir(dataset), true)?;
    remove(&dataset.join(PAIRS_FILE), false)
}

/// Keeps the journal of an earlier run of the same inputs, or starts over; then records the
/// inputs for the next run.
pub fn keep_or_start_over(dataset: &Path, inputs: &str) -> SalsaResult<()> {
    let file = build_dir(dataset).join("inputs.json");
    if std::fs::read_to_string(&file).ok().as_deref() != Some(inputs) {
        start_over(dataset)?;
    }
    let io = |e: std::io::Error| SalsaError::Dataset { path: file.clone(), what: e.to_string() };
    std::fs::create_dir_all(build_dir(dataset)).map_err(io)?;
    std::fs::write(&file, inputs).map_err(io)
}
