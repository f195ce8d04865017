//! `salsa report`: the QA report of a dataset, as a static HTML page and JSON.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;

/// Write DIR/index.html (plots drawn here as SVG, sample images in DIR/img/, nothing fetched
/// from a network) and DIR/report.json (every figure on the page). Failed checks are listed
/// at the top of the page and make the exit status 1.
#[derive(Debug, Args)]
pub struct ReportArgs {
    pub dataset: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    /// A result of `python -m salsa_workers.detectability DATASET --json FILE`: its held-out
    /// AUCs go on the page, its easiest pairs among those shown for review.
    #[arg(long)]
    pub classifier: Option<PathBuf>,
    /// A run of `python -m salsa_workers.train DATASET --out RUN`: its loss terms per epoch,
    /// its held-out metrics (`salsa eval` of RUN/predictions.jsonl) and its layer-wise probe
    /// (RUN/probe.json) go on the page.
    #[arg(long)]
    pub run: Option<PathBuf>,
}

pub fn run(a: ReportArgs) -> anyhow::Result<ExitCode> {
    let mut report = salsa::report::figures(&a.dataset)?;
    if let Some(file) = &a.classifier {
        salsa::report::classifier::add(&mut report, &a.dataset, file)?;
    }
    if let Some(run) = &a.run {
        salsa::report::run::add(&mut report, &a.dataset, run)?;
    }
    let index = salsa::report::html::write(&a.dataset, &report, &a.out)?;
    let failed: Vec<&salsa::report::Check> = report.checks.iter().filter(|c| !c.ok).collect();
    let f = &report.funnel;
    println!(
        "frames {} -> with people {} -> relevant {} -> pairs generated {} -> verified {}",
        f.frames, f.frames_with_people, f.relevant_frames, f.pairs_generated, f.pairs_verified
    );
    for c in &failed {
        println!("check failed: {}: {}", c.name, c.detail);
    }
    println!("report: {} (and report.json)", index.display());
    Ok(if failed.is_empty() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
