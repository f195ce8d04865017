//! `salsa inspect`: what a dataset holds.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand};
use salsa::dataset::Dataset;

/// Show what a dataset holds.
#[derive(Debug, Args)]
pub struct InspectArgs {
    #[command(subcommand)]
    pub what: What,
}

#[derive(Debug, Subcommand)]
pub enum What {
    /// Every frame in time order (one JSON object a line with --json).
    Frames {
        dataset: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Every pair of a built dataset (one JSON object a line with --json).
    Pairs {
        dataset: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// The metadata: format and tool versions, config, source bags and failed bags.
    Meta {
        dataset: PathBuf,
        #[arg(long)]
        json: bool,
    },
}

pub fn run(a: InspectArgs) -> anyhow::Result<ExitCode> {
    use std::io::Write;
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    match a.what {
        What::Frames { dataset, json } => {
            let ds = Dataset::open(&dataset)?;
            for f in ds.frames_in_time_order() {
                if json {
                    let mut j = f.to_json();
                    // Detections and their relevance decisions, once the dataset is built.
                    let p = ds.people(ds.frame(&f.bag, f.index).expect("a frame of the dataset"))?;
                    j["people"] = match p {
                        Some(p) => serde_json::from_str(&p.people_json).unwrap_or(serde_json::Value::Null),
                        None => serde_json::Value::Null,
                    };
                    writeln!(out, "{j}")?;
                } else {
                    let fmt = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.3}"));
                    writeln!(
                        out,
                        "{} #{:<5} t={} clearance={} future={} tier={} oracle={}",
                        f.bag,
                        f.index,
                        f.stamp_ns,
                        fmt(f.clearance),
                        fmt(f.future_min_clearance),
                        f.tier.map_or("-", |t| t.as_str()),
                        f.oracle_index.map_or("-".to_owned(), |o| o.to_string())
                    )?;
                }
            }
        }
        What::Pairs { dataset, json } => {
            let ds = Dataset::open(&dataset)?;
            if !ds.is_built() {
                anyhow::bail!("{}: no pairs.mcap (run `salsa build` first)", dataset.display());
            }
            for rec in ds.pairs().iter().map(|p| &p.record) {
                if json {
                    writeln!(out, "{}", rec.to_json())?;
                } else {
                    let pr = &rec.pair;
                    writeln!(
                        out,
                        "{} {} #{:<4} {:<10} {:<22} {}",
                        pr.pair_id,
                        rec.bag,
                        rec.frame_index,
                        pr.kind,
                        pr.variant,
                        if pr.category.is_empty() { pr.attributes.join(",") } else { pr.category.clone() }
                    )?;
                }
            }
        }
        What::Meta { dataset, json } => {
            let ds = Dataset::open(&dataset)?;
            let m = ds.metadata();
            if json {
                writeln!(out, "{}", serde_json::to_string_pretty(m)?)?;
            } else {
                writeln!(out, "dataset: {}", ds.frames_path().display())?;
                writeln!(out, "format {} written by {}; status {}", m.format_version, m.tool_version, m.status)?;
                for b in &m.bags {
                    writeln!(out, "bag {} ({}, {} bytes, blake3 {}): {} frames", b.name, b.robot, b.size, b.blake3, b.frames)?;
                }
                for f in &m.failed_bags {
                    writeln!(out, "failed bag {}: {}", f.name, f.error)?;
                }
            }
        }
    }
    out.flush()?;
    Ok(ExitCode::SUCCESS)
}
