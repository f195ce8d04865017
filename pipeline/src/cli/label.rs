//! `salsa label`: SCAND bags to a labelled MCAP dataset (no models).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use dataset_schema::{BagRecord, DatasetMetadata, FailedBag, FORMAT_VERSION};
use indicatif::{ProgressBar, ProgressStyle};
use salsa::bag::Bag;
use salsa::config::Config;
use salsa::dataset::DatasetWriter;
use salsa::label::{detect_robot, BagSummary, Labeller};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RobotChoice {
    /// Pick from the bag's topics.
    Auto,
    Jackal,
    Spot,
}

/// Label SCAND bags: frames, trajectories and hindsight safety labels into DATASET/frames.mcap.
///
/// Each bag is labelled independently. A bag that cannot be read is reported (which bag,
/// where, what was expected) and recorded in the dataset's metadata; the others are still
/// labelled, and the exit status is 1.
#[derive(Debug, Args)]
pub struct LabelArgs {
    /// ROS1 bags (format 2.0; chunks uncompressed, bz2 or lz4).
    #[arg(required = true)]
    pub bags: Vec<PathBuf>,
    /// The dataset folder to write (frames.mcap inside it).
    #[arg(long)]
    pub out: PathBuf,
    /// Frames and waypoints per second [default: 3, or label.rate_hz of --config].
    #[arg(long)]
    pub rate: Option<f64>,
    #[arg(long, value_enum, default_value = "auto")]
    pub robot: RobotChoice,
    /// TOML file overriding any constant of the semantics or the robot profiles.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

pub fn run(a: LabelArgs) -> anyhow::Result<ExitCode> {
    let mut config = super::load_config(a.config.as_deref())?;
    if let Some(r) = a.rate {
        config.label.rate_hz = r;
    }
    config.validate()?;
    let outcome = label_bags(&a.bags, &config, a.robot, &a.out)?;
    print_summary(&outcome.summaries, &outcome.failed, &outcome.file);
    Ok(if outcome.failed.is_empty() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

pub struct LabelOutcome {
    pub summaries: Vec<(String, BagSummary)>,
    pub failed: Vec<FailedBag>,
    pub file: PathBuf,
}

/// Labels the bags into `out/frames.mcap` (the whole of `salsa label`, less the printing).
pub fn label_bags(bags: &[PathBuf], config: &Config, robot: RobotChoice, out: &Path) -> anyhow::Result<LabelOutcome> {
    // Same bags in any order give the same dataset.
    let mut bags = bags.to_vec();
    bags.sort_by(|x, y| (x.file_name(), x).cmp(&(y.file_name(), y)));
    bags.dedup();
    for w in bags.windows(2) {
        if w[0].file_name() == w[1].file_name() {
            bail!("two bags share the file name {:?} ({} and {}): frames are keyed by bag file name", w[0].file_name().unwrap_or_default(), w[0].display(), w[1].display());
        }
    }

    // Hidden by indicatif when stderr is not a terminal.
    let progress = ProgressBar::new(0);
    progress.set_style(
        ProgressStyle::with_template("[{elapsed_precise}] {bar:30} frame {pos}/{len} {per_sec} {msg}")
            .expect("valid template"),
    );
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
                progress.suspend(|| eprintln!("error: {e:#}"));
                failed.push(FailedBag { name, size: std::fs::metadata(path).ok().map(|m| m.len()), error: format!("{e:#}") });
            }
        }
    }
    progress.finish_and_clear();

    let meta = DatasetMetadata {
        format_version: FORMAT_VERSION.into(),
        tool_version: salsa::TOOL_VERSION.into(),
        status: if failed.is_empty() { "complete" } else { "partial" }.into(),
        config: serde_json::to_value(config).context("config as JSON")?,
        bags: records,
        failed_bags: failed.clone(),
    };
    let file = writer.finish(&meta)?;
    Ok(LabelOutcome { summaries, failed, file })
}

fn label_one(
    path: &Path,
    config: &Config,
    robot: RobotChoice,
    writer: &mut DatasetWriter,
    progress: &ProgressBar,
) -> anyhow::Result<(BagRecord, BagSummary)> {
    let bag = Bag::open(path)?;
    let profile = match robot {
        RobotChoice::Auto => detect_robot(&bag, config)?,
        RobotChoice::Jackal => &config.robot.jackal,
        RobotChoice::Spot => &config.robot.spot,
    };
    let mut spool = writer.spool(config.label.obstacle_radius_m, config.label.obstacle_grid_m)?;
    // The content hash runs on the other core while this one labels.
    let (hash, result) = std::thread::scope(|s| {
        let hasher = s.spawn(|| bag.content_hash());
        let planned = |n: usize| {
            progress.set_length(n as u64);
            progress.set_position(0);
        };
        let result = Labeller::new(&bag, profile, &config.label).run_with_plan(planned, |f| {
            spool.push(&f)?;
            progress.inc(1);
            Ok(())
        });
        (hasher.join().expect("hash thread"), result)
    });
    match result.map_err(anyhow::Error::from).and_then(|s| Ok((s, hash?))) {
        Ok((summary, hash)) => {
            writer.commit(spool)?;
            let rec = BagRecord {
                name: bag.name.clone(),
                size: bag.file_len(),
                blake3: hash,
                robot: summary.robot.clone(),
                frames: summary.frames,
                skipped: summary.skipped.clone(),
                warnings: summary.warnings.clone(),
            };
            Ok((rec, summary))
        }
        Err(e) => {
            writer.discard(spool);
            Err(e)
        }
    }
}

pub fn print_summary(summaries: &[(String, BagSummary)], failed: &[FailedBag], file: &Path) {
    let mut tiers: BTreeMap<&str, u64> = BTreeMap::new();
    let (mut frames, mut nc) = (0, 0);
    for (name, s) in summaries {
        frames += s.frames;
        nc += s.near_collisions;
        let t = |k: &str| s.tiers.get(k).copied().unwrap_or(0);
        println!(
            "{name}: labelled ({}) frames {}: NORMAL {} SLOW_AVOID {} STOP {} unlabelled {}, near-collisions {}",
            s.robot,
            s.frames,
            t("NORMAL"),
            t("SLOW_AVOID"),
            t("STOP"),
            s.skipped.get("frame_without_tier").copied().unwrap_or(0),
            s.near_collisions
        );
        for (k, v) in &s.tiers {
            *tiers.entry(k.as_str()).or_default() += v;
        }
        let skipped: Vec<String> = s.skipped.iter().map(|(k, v)| format!("{k} {v}")).collect();
        if !skipped.is_empty() {
            println!("  skipped: {}", skipped.join(", "));
        }
        for w in &s.warnings {
            println!("  warning: {w}");
        }
    }
    for f in failed {
        println!("{}: FAILED: {}", f.name, f.error);
    }
    let t = |k: &str| tiers.get(k).copied().unwrap_or(0);
    println!(
        "total: {} bags labelled, {} failed; {frames} frames: NORMAL {} SLOW_AVOID {} STOP {}; near-collisions {nc}",
        summaries.len(),
        failed.len(),
        t("NORMAL"),
        t("SLOW_AVOID"),
        t("STOP")
    );
    println!("dataset: {}{}", file.display(), if failed.is_empty() { "" } else { " (partial: see failed bags above)" });
}
