//! `salsa label`: SCAND bags to a labelled MCAP dataset (no models).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Args;
use dataset_schema::FailedBag;
use salsa::label::BagSummary;
pub use salsa::labelling::{label_bags, RobotChoice};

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
