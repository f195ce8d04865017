//! `salsa label` as a library call: bags to `DATASET/frames.mcap`, each bag labelled on its
//! own, failed bags recorded rather than fatal. The CLI prints; this does the work.

use std::path::{Path, PathBuf};

use clap::ValueEnum;
use dataset_schema::{BagRecord, DatasetMetadata, FailedBag, FORMAT_VERSION};
use indicatif::{ProgressBar, ProgressStyle};

use crate::bag::Bag;
use crate::config::Config;
use crate::dataset::DatasetWriter;
use crate::error::{SalsaError, SalsaResult};
use crate::label::{detect_robot, BagSummary, Labeller};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RobotChoice {
    /// Pick from the bag's topics.
    Auto,
    Jackal,
    Spot,
}

pub struct LabelOutcome {
    pub summaries: Vec<(String, BagSummary)>,
    pub failed: Vec<FailedBag>,
    pub file: PathBuf,
}

/// Labels the bags into `out/frames.mcap` (the whole of `salsa label`, less the printing).
pub fn label_bags(bags: &[PathBuf], config: &Config, robot: RobotChoice, out: &Path) -> SalsaResult<LabelOutcome> {
    // Same bags in any order give the same dataset.
    let mut bags = bags.to_vec();
    bags.sort_by(|x, y| (x.file_name(), x).cmp(&(y.file_name(), y)));
    bags.dedup();
    for w in bags.windows(2) {
        if w[0].file_name() == w[1].file_name() {
            return Err(SalsaError::Config(format!(
                "two bags share the file name {:?} ({} and {}): frames are keyed by bag file name",
                w[0].file_name().unwrap_or_default(),
                w[0].display(),
                w[1].display()
            )));
        }
    }

    // Hidden by indicatif when stderr is not a terminal.
    let progress = ProgressBar::new(0);
    progress.set_style(ProgressStyle::with_template("[{elapsed_precise}] {bar:30} frame {pos}/{len} {per_sec} {msg}").expect("valid template"));
    let mut writer = DatasetWriter::create(out)?;
    let mut records = Vec::new();
    let mut failed = Vec::new();
    let mut summaries = Vec::new();
    for (i, path) in bags.iter().enumerate() {
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        progress.set_message(format!("bag {}/{}: {name}", i + 1, bags.len()));
        match label_one(path, config, robot, &mut writer, &progress) {
            Ok((rec, summary)) => {
                records.push(rec);
                summaries.push((name, summary));
            }
            Err(e) => {
                progress.suspend(|| eprintln!("error: {e}"));
                failed.push(FailedBag { name, size: std::fs::metadata(path).ok().map(|m| m.len()), error: e.to_string() });
            }
        }
    }
    progress.finish_and_clear();

    let meta = DatasetMetadata {
        format_version: FORMAT_VERSION.into(),
        tool_version: crate::TOOL_VERSION.into(),
        status: if failed.is_empty() { "complete" } else { "partial" }.into(),
        config: serde_json::to_value(config).map_err(|e| SalsaError::Config(format!("config as JSON: {e}")))?,
        bags: records,
        failed_bags: failed.clone(),
    };
    let file = writer.finish(&meta)?;
    Ok(LabelOutcome { summaries, failed, file })
}

fn label_one(path: &Path, config: &Config, robot: RobotChoice, writer: &mut DatasetWriter, progress: &ProgressBar) -> SalsaResult<(BagRecord, BagSummary)> {
    let bag = Bag::open(path)?;
    let profile = match robot {
        RobotChoice::Auto => detect_robot(&bag, config)?,
        RobotChoice::Jackal => &config.robot.jackal,
        RobotChoice::Spot => &config.robot.spot,
    };
    let mut spool = writer.spool(config.label.obstacle_radius_m, config.label.obstacle_grid_m)?;
    let planned = |n: usize| {
        progress.set_length(n as u64);
        progress.set_position(0);
    };
    let result = Labeller::new(&bag, profile, &config.label).run_with_plan(planned, |f| {
        spool.push(&f)?;
        progress.inc(1);
        Ok(())
    });
    match result {
        Ok(summary) => {
            writer.commit(spool)?;
            let rec = BagRecord {
                name: bag.name.clone(),
                size: bag.file_len(),
                blake3: summary.blake3.clone(),
                robot: summary.robot.clone(),
                frames: summary.frames,
                skipped: summary.skipped.clone(),
                warnings: summary.warnings.clone(),
                camera_info: summary.camera_info.clone(),
            };
            Ok((rec, summary))
        }
        Err(e) => {
            writer.discard(spool);
            Err(e)
        }
    }
}
