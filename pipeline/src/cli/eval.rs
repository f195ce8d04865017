//! `salsa eval`: a policy's predictions scored on a dataset, next to the recorded baseline.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use salsa::eval::{evaluate, Metrics, Predictions};

/// Score predicted 8-waypoint trajectories (JSONL, metres in the robot frame as in `salsa
/// inspect frames`): `{"bag", "index", "waypoints"}` per frame and `{"pair_id", "original",
/// "edited"}` per object pair. Prints a table with the recorded trajectories as the baseline
/// row and writes the figures as JSON. Without --predictions the recorded trajectories are
/// scored themselves.
#[derive(Debug, Args)]
pub struct EvalArgs {
    #[arg(long)]
    pub dataset: PathBuf,
    #[arg(long)]
    pub predictions: Option<PathBuf>,
    /// Where the JSON goes (default: PREDICTIONS.eval.json, or DATASET/eval-recorded.json).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn row(name: &str, m: &Metrics) -> String {
    let f = |v: Option<f64>, d: usize| v.map_or("-".to_owned(), |v| format!("{v:.d$}"));
    format!(
        "{name:<12} {:>7} {:>8} {:>9} {:>8} {:>9} {:>12} {:>12} {:>6} {:>7} {:>9}",
        m.frames,
        m.nc_count,
        f(m.mean_min_clearance, 3),
        f(m.goal_completion_ratio, 3),
        format!("{}/{}", m.danger_resolved, m.danger_frames),
        format!("{}/{}", m.new_nc_on_safe, m.safe_frames),
        f(m.danger_resolved_rate, 3),
        m.pairs,
        f(m.cf_acc, 3),
        f(m.diff_clearance, 3)
    )
}

pub fn run(a: EvalArgs) -> anyhow::Result<ExitCode> {
    let predictions = match &a.predictions {
        Some(p) => Predictions::read(p)?,
        None => {
            let ds = salsa::dataset::Dataset::open(&a.dataset)?;
            let pair_frames = ds
                .pairs()
                .iter()
                .map(|p| &p.record)
                .filter(|r| r.pair.kind == "object")
                .map(|r| (r.pair.pair_id.clone(), (r.bag.clone(), r.frame_index)))
                .collect();
            Predictions::recorded(&ds.frames_in_time_order(), &pair_frames)
        }
    };
    let e = evaluate(&a.dataset, &predictions)?;
    println!("near-collision: clearance < {} m; danger/safe frames split by the recorded future minimum clearance", e.near_collision_m);
    println!(
        "{:<12} {:>7} {:>8} {:>9} {:>8} {:>9} {:>12} {:>12} {:>6} {:>7} {:>9}",
        "", "frames", "nc_count", "min_clear", "goal", "danger ok", "new nc safe", "danger rate", "pairs", "cf_acc", "diff_clr"
    );
    println!("{}", row("recorded", &e.baseline));
    if a.predictions.is_some() {
        println!("{}", row("predictions", &e.predictions));
    }
    if e.frames_without_scan > 0 || e.pairs_without_people > 0 {
        println!("not scored: {} frames without a scan, {} pairs without the replaced people's ground points", e.frames_without_scan, e.pairs_without_people);
    }
    let out = a.out.clone().unwrap_or_else(|| match &a.predictions {
        Some(p) => p.with_extension("eval.json"),
        None => a.dataset.join("eval-recorded.json"),
    });
    std::fs::write(&out, serde_json::to_string_pretty(&e)? + "\n").with_context(|| format!("writing {}", out.display()))?;
    println!("figures: {}", out.display());
    Ok(ExitCode::SUCCESS)
}
