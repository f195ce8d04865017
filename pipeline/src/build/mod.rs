//! `salsa build`: frames of a labelled dataset sent to model workers over zenoh, results
//! journaled as they come, `pairs.mcap` assembled from the journal (dataset_schema/SPEC.md,
//! "Work protocol" and "Builds").
//!
//! Fault tolerance comes from three rules. Every result is written once, atomically, to the
//! journal (`DATASET/.build/results/`), keyed by its frame: a duplicate is ignored, a rerun
//! skips what is there. Every work item has a lease that its worker's heartbeats renew: an
//! item whose worker dies, hangs or answers garbage goes back to the queue, and only the
//! frame's own faults count against it (`scheduler.rs`). The
//! final file is assembled from the journal in (bag, frame) order: whatever the number of
//! workers and the order of replies, the same inputs give the same pairs.

pub mod assemble;
pub mod calibration;
pub mod items;
pub mod journal;
pub mod orchestrator;
pub mod plan;
pub mod resume;
pub mod scheduler;

pub use orchestrator::{BuildOptions, BuildReport};

/// An empty folder of one test's own, under the system's temporary folder.
#[cfg(test)]
pub(crate) fn scratch_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("salsa-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
