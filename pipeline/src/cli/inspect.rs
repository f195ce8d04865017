//! `salsa inspect`: what a dataset holds.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand};
use salsa::dataset::DatasetReader;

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
            let r = DatasetReader::open(&dataset)?;
            for f in r.frames()? {
                if json {
                    writeln!(out, "{}", f.to_json())?;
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
        What::Meta { dataset, json } => {
            let r = DatasetReader::open(&dataset)?;
            let m = r.metadata()?;
            if json {
                writeln!(out, "{}", serde_json::to_string_pretty(&m)?)?;
            } else {
                writeln!(out, "dataset: {}", r.path.display())?;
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
