//! `salsa build`: label the bags, send the frames to model workers over zenoh, write the
//! pairs. Interrupted or failed builds resume where they stopped when run again.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use dataset_schema::work::Funnel;
use indicatif::{ProgressBar, ProgressStyle};
use salsa::build::assemble::{assemble, BuildCounts, PAIRS_FILE};
use salsa::build::items::Frames;
use salsa::build::journal::Journal;
use salsa::build::plan::{self, CleanUp, Pass};
use salsa::build::{calibration, orchestrator, resume, BuildOptions};
use salsa::dataset::{Dataset, FRAMES_FILE};

use super::label::{label_bags, print_summary, RobotChoice};

/// Build a dataset: label the bags, then make person-object, appearance and contrast pairs
/// with model workers over zenoh, into DATASET/pairs.mcap.
///
/// With --workers N (default 2) salsa listens on a loopback endpoint and starts N local
/// worker processes; with --workers 0 it waits for workers started by hand
/// (`python -m salsa_workers worker --connect ENDPOINT`) on this or other hosts. Run the same
/// command again after an interruption to carry on where it stopped.
#[derive(Debug, Args)]
pub struct BuildArgs {
    #[arg(required = true)]
    pub bags: Vec<PathBuf>,
    #[arg(long)]
    pub out: PathBuf,
    /// Local worker processes to start.
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    /// TOML: [label], [robot.*], [build] (seed, job, listen, connect, mode, zenoh_config, heartbeat_timeout_secs, item_ceiling_secs, max_in_flight, ...), [worker.*].
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Zenoh endpoint to listen on (default: a free port on 127.0.0.1).
    #[arg(long)]
    pub listen: Option<String>,
    /// Zenoh endpoint to connect to, e.g. a zenohd router's.
    #[arg(long)]
    pub connect: Option<String>,
    #[arg(long, value_enum, default_value = "auto")]
    pub robot: RobotChoice,
    /// Structured logs (JSON lines on stderr).
    #[arg(short, long)]
    pub verbose: bool,
    /// Throw away the results journaled by earlier runs and build the pairs from scratch
    /// (without it, only a changed build identity does, and says what changed).
    #[arg(long)]
    pub restart: bool,
}

/// `[worker.bank] source = "dataset"` (SPEC.md, "Pairs": the bank rule): the person bank is cut
/// from this dataset's own people before any pair is made (`python -m salsa_workers.bank`,
/// with the workers' detector and segmenter), once per build (it is kept in the build's
/// folder, so a resumed build uses the same one), and the workers read it as a folder bank.
/// Workers on other hosts need a copy of that folder at the same path. Returns the bank's
/// manifest, which the dataset's build metadata keeps.
fn dataset_bank(config: &mut salsa::config::Config, dataset: &Path, build_dir: &Path) -> anyhow::Result<Option<String>> {
    let python = super::python(config);
    let mut without_bank = config.worker.clone();
    without_bank.remove("bank");
    let Some(bank) = config.worker.get_mut("bank").and_then(toml::Value::as_table_mut) else { return Ok(None) };
    let dir = std::path::absolute(build_dir.join("bank"))?;
    if !dir.join("manifest.toml").exists() {
        let partial = build_dir.join("bank.partial");
        let _ = std::fs::remove_dir_all(&partial);
        let models = build_dir.join("bank-models.toml");
        std::fs::write(&models, toml::to_string(&without_bank)?)?;
        eprintln!("bank: cutting the person bank from {}'s own people", dataset.display());
        let status = std::process::Command::new(&python)
            .args(["-m", "salsa_workers.bank"])
            .arg(dataset)
            .arg("--out")
            .arg(&partial)
            .arg("--config")
            .arg(&models)
            .status()
            .with_context(|| format!("running {} -m salsa_workers.bank (set SALSA_PYTHON to a Python with salsa_workers)", python.display()))?;
        anyhow::ensure!(status.success(), "the person bank pass failed ({status}); see its message above");
        std::fs::rename(&partial, &dir).with_context(|| format!("moving the bank into {}", dir.display()))?;
    }
    bank.insert("source".into(), "folder".into());
    bank.insert("path".into(), dir.display().to_string().into());
    Ok(Some(std::fs::read_to_string(dir.join("manifest.toml")).with_context(|| format!("reading {}", dir.join("manifest.toml").display()))?))
}

fn free_loopback_endpoint() -> anyhow::Result<String> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(format!("tcp/127.0.0.1:{}", l.local_addr()?.port()))
}

pub fn run(a: BuildArgs) -> anyhow::Result<ExitCode> {
    let mut config = super::load_config(a.config.as_deref())?;
    if let Some(l) = &a.listen {
        config.build.listen = vec![l.clone()];
    }
    if let Some(c) = &a.connect {
        config.build.connect = vec![c.clone()];
    }
    config.validate()?;
    // The workers' configuration is checked (and its identity computed) before any work.
    let python = super::python(&config);
    let workers = resume::worker_identity(&python, &config.worker)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;

    match resume::frames_state(&a.out, &a.bags, &config)? {
        resume::FramesState::UpToDate => eprintln!("frames: {} is up to date", a.out.join(FRAMES_FILE).display()),
        state => {
            if let resume::FramesState::Stale(changes) = &state {
                // Other frames: the pairs and the journal are of those, and go.
                eprintln!("frames: labelled from other bags or settings ({}); labelling again and starting the pairs over", changes.join("; "));
                resume::start_over(&a.out)?;
            }
            let outcome = label_bags(&a.bags, &config, a.robot, &a.out)?;
            print_summary(&outcome.summaries, &outcome.failed, &outcome.file);
        }
    }
    // Results of an earlier run count only under the same identity; anything else would mix
    // two builds in one dataset.
    let identity = resume::identity(&config, &resume::bag_sizes(&a.bags)?, &workers.record);
    if !a.restart && resume::pairs_up_to_date(&a.out, &identity)? {
        eprintln!("pairs: {} is up to date", a.out.join(PAIRS_FILE).display());
        return Ok(ExitCode::SUCCESS);
    }
    match resume::keep_or_start_over(&a.out, &identity, a.restart)? {
        resume::Resumed::Fresh => {}
        resume::Resumed::Kept => eprintln!("resuming: the journal in {} is of this build's identity", resume::build_dir(&a.out).display()),
        resume::Resumed::StartedOver(changes) => eprintln!("starting the pairs over: {}", changes.join("; ")),
    }
    let mut frames = Frames::open(Dataset::open(&a.out)?, &config)?;

    let build_dir = resume::build_dir(&a.out);
    let logs = build_dir.join("logs");
    std::fs::create_dir_all(&logs)?;
    let worker_config_json = serde_json::to_string(&config.worker)?;
    let passes = plan::passes(&config);
    let bank_manifest = if passes.contains(&Pass::Bank) { dataset_bank(&mut config, &a.out, &build_dir)? } else { None };
    // The workers read a cut bank as a folder: their identity is that folder's content.
    let workers = if bank_manifest.is_some() { resume::worker_identity(&python, &config.worker)? } else { workers };
    frames.worker_identity = Some(workers.digest.clone());
    let mut options = serde_json::json!({"identity": workers.record});
    if config.build.whole_frame_patches() {
        options["whole_frame_patches"] = true.into();
    }
    let worker_config = if config.worker.is_empty() {
        None
    } else {
        let p = build_dir.join("worker.toml");
        std::fs::write(&p, toml::to_string(&config.worker)?)?;
        Some(p)
    };
    let mut listen = config.build.listen.clone();
    if listen.is_empty() && config.build.connect.is_empty() {
        listen.push(free_loopback_endpoint()?);
    }
    let opts = BuildOptions {
        job: config.build.job.clone(),
        listen: listen.clone(),
        connect: config.build.connect.clone(),
        mode: config.build.mode.clone(),
        zenoh_config: (!config.build.zenoh_config.is_empty()).then(|| config.build.zenoh_config.clone().into()),
        workers: a.workers,
        python: super::python(&config),
        worker_config,
        worker_log_dir: logs,
        dataset_seed: config.build.seed,
        options_json: options.to_string(),
        item_ceiling: Duration::from_secs_f64(config.build.item_ceiling_secs),
        tick: Duration::from_millis(config.build.tick_ms),
        policy: plan::policy(&config, a.workers),
        verbose: a.verbose,
    };
    if a.workers == 0 {
        eprintln!(
            "waiting for workers: python -m salsa_workers worker --connect {} --job {}",
            listen.first().or(config.build.connect.first()).map(String::as_str).unwrap_or("ENDPOINT"),
            opts.job
        );
    }
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let calibration = if passes.contains(&Pass::Calibration) {
        let mut first = Frames::open(Dataset::open(&a.out)?, &config)?;
        first.worker_identity = frames.worker_identity.clone();
        calibration::select_frames(&mut first, config.build.calibration_frames);
        let first_journal = Journal::open_dir(&calibration::journal_dir(&a.out))?;
        let first_opts = BuildOptions { options_json: calibration::people_only(&options), ..opts.clone() };
        let progress = progress_bar(first.items.len(), "calibration frames");
        let report = runtime.block_on(orchestrator::run(&first, &first_journal, &first_opts, &progress))?;
        progress.finish_and_clear();
        if report.interrupted && report.done < report.total {
            eprintln!("interrupted in the calibration pass: run the same command to carry on");
            return Ok(ExitCode::from(130));
        }
        let fits = calibration::calibrate_bags(&first, &first_journal, &config, &mut frames)?;
        for (bag, c) in &fits {
            match (c.applied, c.pitch_rad, c.mount_z_m) {
                (true, Some(p), Some(z)) => eprintln!(
                    "calibration: {bag}: pitch {:+.2} deg, roll {:+.2} deg, camera height {z:.3} m from {} of {} people",
                    p.to_degrees(),
                    c.roll_rad.unwrap_or(0.0).to_degrees(),
                    c.used,
                    c.people
                ),
                _ => eprintln!(
                    "calibration: {bag}: the profile's camera ({} people used of {}, fewer than build.calibration_min_people {})",
                    c.used, c.people, config.build.calibration_min_people
                ),
            }
        }
        Some(fits)
    } else {
        None
    };
    let journal = Journal::open(&a.out)?;
    let progress = progress_bar(frames.items.len(), "frames");
    let report = runtime.block_on(orchestrator::run(&frames, &journal, &opts, &progress))?;
    progress.finish_and_clear();
    if report.interrupted && report.done < report.total {
        eprintln!("interrupted: {} of {} frames done and kept in {}; run the same command to carry on", report.done, report.total, build_dir.display());
        return Ok(ExitCode::from(130));
    }

    let build_meta = plan::BuildRecord {
        job: &opts.job,
        seed: opts.dataset_seed,
        worker_config_json,
        bank_manifest,
        identity: &identity,
        worker_identity: &workers.digest,
        scheduling: report.scheduling_json(),
        calibration: calibration.as_ref().map(serde_json::to_string).transpose()?,
    }
    .metadata();
    let (file, counts) = assemble(&a.out, &frames, &journal, &build_meta)?;
    let failed = plan::failed_frames(&counts);
    match plan::clean_up(&counts) {
        CleanUp::RemoveAll => {
            journal.remove_all()?;
            if calibration.is_some() {
                Journal::open_dir(&calibration::journal_dir(&a.out))?.remove_all()?;
            }
        }
        // The frames that made it stay journaled; the next run retries only the others.
        CleanUp::RemoveFailed => {
            journal.remove_failed()?;
        }
    }
    print_build_summary(&counts, &report, &file);
    Ok(if failed == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn progress_bar(len: usize, what: &str) -> ProgressBar {
    let progress = ProgressBar::new(len as u64);
    let template = format!("[{{elapsed_precise}}] {{bar:30}} {what} {{pos}}/{{len}} {{per_sec}} eta {{eta}} {{wide_msg}}");
    progress.set_style(ProgressStyle::with_template(&template).expect("valid template"));
    progress
}

fn print_build_summary(counts: &BTreeMap<String, BuildCounts>, report: &orchestrator::BuildReport, file: &Path) {
    let fmt =
        |m: &BTreeMap<String, u64>| if m.is_empty() { "none".to_owned() } else { m.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ") };
    let mut total = Funnel::default();
    for (bag, c) in counts {
        let f = &c.funnel;
        println!(
            "{bag}: frames {} (with people {}, relevant {}, failed {}); pairs {} verified of {}: {}; dropped: {}; frames without pairs: {}; retries {}",
            f.frames,
            f.frames_with_people,
            f.relevant_frames,
            f.failed_frames,
            f.pairs_verified,
            f.pairs_generated,
            fmt(&c.pairs_by_kind),
            fmt(&c.dropped),
            fmt(&c.no_pair_reasons),
            c.retries
        );
        total.add(f);
    }
    println!(
        "total: frames {} (relevant {}, failed {}), pairs {} verified of {}; workers seen {}, items lost {} ({}), slow items {}, strikes {}, malformed results {}, duplicate replies {}",
        total.frames,
        total.relevant_frames,
        total.failed_frames,
        total.pairs_verified,
        total.pairs_generated,
        report.workers_seen.len(),
        report.lost_total(),
        if report.lost.is_empty() { "none".to_owned() } else { fmt(&report.lost) },
        report.slow,
        report.strikes,
        report.malformed,
        report.duplicates
    );
    println!("pairs: {}{}", file.display(), if total.failed_frames > 0 { " (partial: some frames failed)" } else { "" });
}
