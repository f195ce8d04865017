//! `salsa inspect`: what a dataset or a bag holds.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand};
use salsa::bag::info::{utc, BagInfo};
use salsa::dataset::Dataset;

/// Show what a dataset or a bag holds.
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
    /// What ROS1 bags hold, from their index (as `rosbag info`), and which robot profile each
    /// fits; for a bag that fits none, the `--robot` and `[robot.*]` settings that would label
    /// it. A bag that cannot be read is reported where it breaks, and the exit status is 1.
    Bag {
        #[arg(required = true)]
        bags: Vec<PathBuf>,
        /// One JSON object a bag.
        #[arg(long)]
        json: bool,
        /// Also decompress every chunk and check every message record against the index
        /// (what `salsa label` reads), reporting the first damage found.
        #[arg(long)]
        check: bool,
        /// TOML file overriding the robot profiles (as `salsa label --config`).
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

pub fn run(a: InspectArgs) -> anyhow::Result<ExitCode> {
    use std::io::Write;
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    match a.what {
        What::Bag { bags, json, check, config } => {
            let config = super::load_config(config.as_deref())?;
            let mut failed = 0;
            for path in &bags {
                let info = salsa::bag::Bag::open(path).and_then(|bag| {
                    if check {
                        bag.check_messages()?;
                    }
                    Ok(BagInfo::of(&bag, &config))
                });
                match info {
                    Ok(info) if json => writeln!(out, "{}", serde_json::to_string(&info)?)?,
                    Ok(info) => print_bag(&mut out, &info)?,
                    Err(e) => {
                        failed += 1;
                        if json {
                            writeln!(out, "{}", serde_json::json!({"path": path.display().to_string(), "error": e.to_string()}))?;
                        } else {
                            writeln!(out, "path:        {}\nerror:       {e}\n", path.display())?;
                        }
                    }
                }
            }
            out.flush()?;
            return Ok(if failed == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) });
        }
        What::Frames { dataset, json } => {
            let ds = Dataset::open(&dataset)?;
            for f in ds.frames_in_time_order() {
                if json {
                    let mut j = f.to_json();
                    // Detections and their relevance decisions, once the dataset is built.
                    let p = ds.people(ds.frame(&f.bag, f.index).expect("a frame of the dataset"))?;
                    j["people"] = match p {
                        Some(p) => serde_json::to_value(&p.people)?,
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

fn print_bag(out: &mut impl std::io::Write, b: &BagInfo) -> std::io::Result<()> {
    let secs = |ns: i64| format!("{}.{:09}", ns.div_euclid(1_000_000_000), ns.rem_euclid(1_000_000_000));
    writeln!(out, "path:        {}", b.path)?;
    writeln!(out, "version:     {}", b.version)?;
    writeln!(out, "duration:    {:.3} s", b.duration_s)?;
    writeln!(out, "start:       {} UTC ({})", utc(b.start_ns), secs(b.start_ns))?;
    writeln!(out, "end:         {} UTC ({})", utc(b.end_ns), secs(b.end_ns))?;
    writeln!(out, "size:        {:.1} MB ({} bytes)", b.size_bytes as f64 / 1e6, b.size_bytes)?;
    writeln!(out, "messages:    {}", b.messages)?;
    let by: Vec<String> = b.chunks.by_compression.iter().map(|(k, v)| format!("{k} {v}")).collect();
    writeln!(out, "chunks:      {} ({})", b.chunks.count, by.join(", "))?;
    if b.chunks.overlapping + b.chunks.out_of_order > 0 {
        writeln!(
            out,
            "             {} overlap the chunk before, {} start before it (read in time order through the index)",
            b.chunks.overlapping, b.chunks.out_of_order
        )?;
    }
    writeln!(out, "topics:")?;
    let width = b.topics.iter().map(|t| t.topic.len()).max().unwrap_or(0);
    for t in &b.topics {
        let rate = t.mean_rate_hz.map_or("-".to_owned(), |r| format!("{r:.2} Hz"));
        let conns = if t.connections > 1 { format!(" ({} connections)", t.connections) } else { String::new() };
        writeln!(out, "  {:<width$} {:>7} msgs @ {:>10} : {} [{}]{conns}", t.topic, t.messages, rate, t.msg_type, t.md5sum)?;
    }
    let r = &b.robot;
    match &r.matches {
        Some(m) => {
            let fit = r.profiles.iter().find(|p| &p.robot == m).expect("a matching profile");
            let lidar = fit.lidar.as_deref().unwrap_or("none: frames without labels");
            writeln!(
                out,
                "robot:       {m} (camera {}, odometry {}, LiDAR {lidar})",
                fit.camera.as_deref().unwrap_or("-"),
                fit.odometry.as_deref().unwrap_or("-")
            )?;
        }
        None => {
            writeln!(out, "robot:       no profile fits{}", r.detected.as_ref().map_or(String::new(), |d| format!(" (detected {d})")))?;
            for p in &r.profiles {
                for problem in &p.problems {
                    writeln!(out, "  {}: {problem}", p.robot)?;
                }
            }
            for l in &r.lacking {
                writeln!(out, "  {l}")?;
            }
            for s in &r.suggestions {
                writeln!(out, "  to label it as a {}: salsa label BAG {} --config FILE, with FILE:", s.robot, s.args)?;
                for line in s.config.lines() {
                    writeln!(out, "      {line}")?;
                }
            }
        }
    }
    writeln!(out)
}
