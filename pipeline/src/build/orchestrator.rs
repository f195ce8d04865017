//! The scheduler: which worker gets which frame, when an item is lost, when the build is done.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use dataset_schema::work::{WorkResult, STATUS_ERROR};
use indicatif::ProgressBar;
use tokio::sync::mpsc;

use super::items::Frames;
use super::journal::Journal;

#[derive(Debug, Clone)]
pub struct BuildOptions {
    /// Key space `salsa/<job>/...`.
    pub job: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// Zenoh mode of the session (peer or client) and a zenoh JSON5 file (TLS...), also
    /// given to the local workers.
    pub mode: String,
    pub zenoh_config: Option<PathBuf>,
    /// Local worker processes to start (0: wait for workers started by hand).
    pub workers: usize,
    pub python: PathBuf,
    pub worker_config: Option<PathBuf>,
    pub worker_log_dir: PathBuf,
    pub dataset_seed: u64,
    pub options_json: String,
    /// A work item's lease: the deadline of its query.
    pub lease: Duration,
    /// Items sent to one worker and not yet answered.
    pub max_in_flight: usize,
    /// Work items sent for one frame before it is given up as failed.
    pub max_attempts: u32,
    /// Restarts of one local worker slot after it dies.
    pub max_restarts: u32,
    pub verbose: bool,
}

#[derive(Debug, Default, Clone)]
pub struct BuildReport {
    pub total: usize,
    pub already_done: usize,
    pub done: usize,
    pub interrupted: bool,
    /// Work items sent again, per bag.
    pub retries: BTreeMap<String, u32>,
    pub duplicates: u64,
    pub malformed: u64,
    pub lost: u64,
    pub workers_seen: BTreeSet<String>,
}

struct Completion {
    worker: String,
    item: usize,
    outcome: Result<Vec<u8>, String>,
    extra_replies: u32,
    /// Encoding the work item, and from sending the query to its first reply.
    encode: Duration,
    round_trip: Duration,
    sent_bytes: usize,
}

static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();

/// One JSON line on stderr with `-v`; `t` is seconds since the orchestrator started.
fn log(opts: &BuildOptions, mut event: serde_json::Value) {
    if opts.verbose {
        let t = START.get_or_init(Instant::now).elapsed().as_secs_f64();
        if let Some(m) = event.as_object_mut() {
            m.insert("t".into(), serde_json::json!((t * 1e6).round() / 1e6));
        }
        eprintln!("{event}");
    }
}

fn zenoh_config(opts: &BuildOptions) -> anyhow::Result<zenoh::Config> {
    crate::net::zenoh_config(&opts.mode, &opts.listen, &opts.connect, opts.zenoh_config.as_deref())
}

struct LocalWorkers {
    slots: Vec<(String, Option<tokio::process::Child>, u32)>,
}

impl LocalWorkers {
    fn spawn_one(opts: &BuildOptions, slot: usize, generation: u32) -> anyhow::Result<(String, tokio::process::Child)> {
        let id = if generation == 0 { format!("{}-w{slot}", opts.job) } else { format!("{}-w{slot}r{generation}", opts.job) };
        let endpoint = opts.listen.first().or(opts.connect.first()).ok_or_else(|| anyhow::anyhow!("no endpoint for local workers"))?;
        let log = std::fs::File::create(opts.worker_log_dir.join(format!("{id}.log")))?;
        let mut cmd = tokio::process::Command::new(&opts.python);
        cmd.args(["-m", "salsa_workers", "worker", "--connect", endpoint, "--job", &opts.job, "--id", &id, "--exit-with-parent"]);
        if let Some(c) = &opts.worker_config {
            cmd.arg("--config").arg(c);
        }
        if let Some(z) = &opts.zenoh_config {
            cmd.arg("--zenoh-config").arg(z);
        }
        // The local workers share this machine's cores.
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        cmd.arg("--threads").arg((cores / opts.workers.max(1)).max(1).to_string());
        cmd.stdout(log.try_clone()?).stderr(log).stdin(std::process::Stdio::null()).kill_on_drop(true);
        let child = cmd.spawn().map_err(|e| anyhow::anyhow!("starting a worker with {}: {e} (set SALSA_PYTHON or --python)", opts.python.display()))?;
        Ok((id, child))
    }
}

pub async fn run(frames: &Frames, journal: &Journal, opts: &BuildOptions, progress: &ProgressBar) -> anyhow::Result<BuildReport> {
    let total = frames.items.len();
    let mut report = BuildReport { total, ..Default::default() };
    let mut pending: VecDeque<usize> = VecDeque::new();
    for (i, it) in frames.items.iter().enumerate() {
        if journal.has(&it.bag, it.index) {
            report.already_done += 1;
        } else {
            pending.push_back(i);
        }
    }
    report.done = report.already_done;
    progress.set_length(total as u64);
    progress.set_position(report.done as u64);
    if pending.is_empty() {
        return Ok(report);
    }

    START.get_or_init(Instant::now);
    log(opts, serde_json::json!({"event": "start", "frames": total, "to_do": pending.len(), "workers": opts.workers}));
    let session = zenoh::open(zenoh_config(opts)?).await.map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
    let alive_key = format!("salsa/{}/alive/*", opts.job);
    let liveliness = session
        .liveliness()
        .declare_subscriber(&alive_key)
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("liveliness subscriber on {alive_key}: {e}"))?;

    let mut local = LocalWorkers { slots: Vec::new() };
    for slot in 0..opts.workers {
        let (id, child) = LocalWorkers::spawn_one(opts, slot, 0)?;
        local.slots.push((id, Some(child), 0));
    }

    let (tx, mut rx) = mpsc::unbounded_channel::<Completion>();
    let mut attempts = vec![0u32; total];
    let mut alive: BTreeSet<String> = BTreeSet::new();
    let mut in_flight: BTreeMap<String, BTreeSet<usize>> = BTreeMap::new();
    let mut stopping = false;
    let mut stop_deadline: Option<Instant> = None;
    let mut ticker = tokio::time::interval(Duration::from_millis(500));
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    let mut pairs_written: u64 = 0;
    let mut failed: BTreeSet<usize> = BTreeSet::new();
    // Consecutive lost or malformed items per worker. From STRIKES_TO_BENCH on, a worker is
    // benched (no work) for a while that doubles with each strike, then gets one item at a
    // time until one succeeds: a broken worker, even alone, cannot burn through the items'
    // attempts before a good one joins.
    let mut strikes: BTreeMap<String, u32> = BTreeMap::new();
    let mut benched_until: BTreeMap<String, Instant> = BTreeMap::new();
    let mut failed_on: BTreeMap<usize, String> = BTreeMap::new();
    const STRIKES_TO_BENCH: u32 = 2;
    let strike = |w: &str, strikes: &mut BTreeMap<String, u32>, benched_until: &mut BTreeMap<String, Instant>| {
        let s = strikes.entry(w.to_owned()).or_default();
        *s += 1;
        if *s >= STRIKES_TO_BENCH {
            let secs = (5u64 << (*s - STRIKES_TO_BENCH).min(4)).min(60);
            benched_until.insert(w.to_owned(), Instant::now() + Duration::from_secs(secs));
            log(opts, serde_json::json!({"event": "worker_benched", "worker": w, "strikes": *s, "seconds": secs}));
        }
    };

    let requeue = |i: usize, why: &str, attempts: &Vec<u32>, pending: &mut VecDeque<usize>, report: &mut BuildReport, failed: &mut BTreeSet<usize>| {
        let it = &frames.items[i];
        if journal.has(&it.bag, it.index) {
            return;
        }
        if attempts[i] >= opts.max_attempts {
            failed.insert(i);
            let r = WorkResult {
                item_id: it.item_id(),
                worker_id: String::new(),
                status: STATUS_ERROR,
                reason: format!("gave up after {} work items: {why}", attempts[i]),
                people_json: "[]".into(),
                backends_json: "{}".into(),
                timings_json: "{}".into(),
                pairs: vec![],
            };
            let _ = journal.put(&it.bag, it.index, attempts[i], &r);
            report.done += 1;
        } else {
            *report.retries.entry(it.bag.clone()).or_default() += 1;
            pending.push_front(i);
        }
    };

    loop {
        // Dispatch: each live worker gets items up to its in-flight bound; a slow worker
        // answers later and so gets fewer.
        if !stopping {
            let now = Instant::now();
            let usable: Vec<&String> = alive.iter().filter(|w| benched_until.get(*w).is_none_or(|t| *t <= now)).collect();
            for &w in &usable {
                let on_probation = strikes.get(w).copied().unwrap_or(0) >= STRIKES_TO_BENCH;
                // Near the end a second item queued behind a worker's current one would keep
                // another worker idle: then one at a time.
                let bound = if on_probation || pending.len() <= alive.len() { 1 } else { opts.max_in_flight };
                let slots = in_flight.entry(w.clone()).or_default();
                while slots.len() < bound {
                    // An item goes back to the worker it failed on only when no other can take it.
                    let pick = pending.iter().position(|i| failed_on.get(i) != Some(w) || usable.len() == 1);
                    let Some(i) = pick.and_then(|k| pending.remove(k)) else { break };
                    attempts[i] += 1;
                    slots.insert(i);
                    let encode_started = Instant::now();
                    let payload = frames.work_item(i, opts.dataset_seed, &opts.options_json)?;
                    let encode = encode_started.elapsed();
                    let sent_bytes = payload.len();
                    let key = format!("salsa/{}/worker/{w}/work", opts.job);
                    log(opts, serde_json::json!({"event": "send", "worker": w, "item": frames.items[i].item_id(), "attempt": attempts[i]}));
                    let (tx, session, worker, lease) = (tx.clone(), session.clone(), w.clone(), opts.lease);
                    tokio::spawn(async move {
                        let mut first: Option<Result<Vec<u8>, String>> = None;
                        let mut extra = 0u32;
                        let sent = Instant::now();
                        let mut round_trip = Duration::ZERO;
                        match session.get(&key).payload(payload).timeout(lease).consolidation(zenoh::query::ConsolidationMode::None).await {
                            Err(e) => first = Some(Err(format!("query failed: {e}"))),
                            Ok(replies) => {
                                while let Ok(reply) = replies.recv_async().await {
                                    let got = match reply.result() {
                                        Ok(s) => Ok(s.payload().to_bytes().into_owned()),
                                        Err(e) => Err(format!("error reply: {}", String::from_utf8_lossy(&e.payload().to_bytes()))),
                                    };
                                    if first.is_none() {
                                        round_trip = sent.elapsed();
                                        first = Some(got);
                                    } else {
                                        extra += 1;
                                    }
                                }
                            }
                        }
                        let outcome = first.unwrap_or_else(|| Err(format!("no reply within the lease of {} s", lease.as_secs_f64())));
                        let _ = tx.send(Completion { worker, item: i, outcome, extra_replies: extra, encode, round_trip, sent_bytes });
                    });
                }
            }
        }
        let busy: usize = in_flight.values().map(|s| s.len()).sum();
        if (pending.is_empty() || stopping) && busy == 0 {
            break;
        }
        if stop_deadline.is_some_and(|d| Instant::now() > d) {
            break;
        }

        tokio::select! {
            Some(c) = rx.recv() => {
                let it = &frames.items[c.item];
                if let Some(s) = in_flight.get_mut(&c.worker) {
                    s.remove(&c.item);
                }
                report.duplicates += c.extra_replies as u64;
                match c.outcome {
                    Ok(bytes) => match (Instant::now(), WorkResult::decode(&bytes)) {
                        (decode_started, Ok(r)) if r.item_id == it.item_id() && r.status != STATUS_ERROR => {
                            let made = r.pairs.iter().filter(|p| p.verified).count() as u64;
                            strikes.insert(c.worker.clone(), 0);
                            benched_until.remove(&c.worker);
                            if journal.put(&it.bag, it.index, attempts[c.item], &r)? {
                                let decode_write = decode_started.elapsed();
                                report.done += 1;
                                pairs_written += made;
                                failed.remove(&c.item);
                                let handle = serde_json::from_str::<serde_json::Value>(&r.timings_json).ok().and_then(|t| t.get("handle")?.as_f64());
                                log(opts, serde_json::json!({
                                    "event": "result", "worker": c.worker, "item": it.item_id(), "status": r.status, "pairs": made,
                                    "bytes_sent": c.sent_bytes, "bytes_received": bytes.len(),
                                    "encode_s": c.encode.as_secs_f64(), "round_trip_s": c.round_trip.as_secs_f64(),
                                    "worker_handle_s": handle, "decode_write_s": decode_write.as_secs_f64(),
                                }));
                            } else {
                                report.duplicates += 1;
                                log(opts, serde_json::json!({"event": "duplicate", "worker": c.worker, "item": it.item_id()}));
                            }
                        }
                        (_, Ok(r)) => {
                            let why = if r.item_id != it.item_id() { format!("result for {} instead of {}", r.item_id, it.item_id()) } else { r.reason.clone() };
                            log(opts, serde_json::json!({"event": "error", "worker": c.worker, "item": it.item_id(), "reason": why}));
                            requeue(c.item, &why, &attempts, &mut pending, &mut report, &mut failed);
                        }
                        (_, Err(e)) => {
                            report.malformed += 1;
                            strike(&c.worker, &mut strikes, &mut benched_until);
                            failed_on.insert(c.item, c.worker.clone());
                            let why = format!("malformed result from {}: {e}", c.worker);
                            log(opts, serde_json::json!({"event": "malformed", "worker": c.worker, "item": it.item_id(), "reason": why}));
                            requeue(c.item, &why, &attempts, &mut pending, &mut report, &mut failed);
                        }
                    },
                    Err(why) => {
                        report.lost += 1;
                        strike(&c.worker, &mut strikes, &mut benched_until);
                        failed_on.insert(c.item, c.worker.clone());
                        log(opts, serde_json::json!({"event": "lost", "worker": c.worker, "item": it.item_id(), "reason": why}));
                        requeue(c.item, &why, &attempts, &mut pending, &mut report, &mut failed);
                    }
                }
                progress.set_position(report.done as u64);
            }
            Ok(sample) = liveliness.recv_async() => {
                let w = sample.key_expr().as_str().rsplit('/').next().unwrap_or_default().to_owned();
                match sample.kind() {
                    zenoh::sample::SampleKind::Put => {
                        log(opts, serde_json::json!({"event": "worker_ready", "worker": w}));
                        report.workers_seen.insert(w.clone());
                        alive.insert(w);
                    }
                    zenoh::sample::SampleKind::Delete => {
                        log(opts, serde_json::json!({"event": "worker_gone", "worker": w}));
                        alive.remove(&w);
                        // Its items go back now, not when their leases run out.
                        for i in in_flight.remove(&w).unwrap_or_default() {
                            requeue(i, &format!("worker {w} went away"), &attempts, &mut pending, &mut report, &mut failed);
                        }
                    }
                }
            }
            _ = &mut ctrl_c, if !stopping => {
                stopping = true;
                report.interrupted = true;
                stop_deadline = Some(Instant::now() + opts.lease.min(Duration::from_secs(30)));
                progress.suspend(|| eprintln!("interrupted: letting {} in-flight items finish (Ctrl-C again to stop at once)", in_flight.values().map(|s| s.len()).sum::<usize>()));
            }
            _ = ticker.tick() => {
                // Local workers that died are started again, with a new id.
                if !stopping {
                    for (slot, entry) in local.slots.iter_mut().enumerate() {
                        let exited = match entry.1.as_mut() {
                            Some(child) => child.try_wait().ok().flatten().is_some(),
                            None => false,
                        };
                        if exited && entry.2 < opts.max_restarts {
                            entry.2 += 1;
                            let (id, child) = LocalWorkers::spawn_one(opts, slot, entry.2)?;
                            log(opts, serde_json::json!({"event": "worker_restart", "slot": slot, "worker": id}));
                            *entry = (id, Some(child), entry.2);
                        }
                    }
                }
            }
        }
        progress.set_message(format!("pairs {pairs_written}, workers alive {}, retries {}", alive.len(), report.retries.values().sum::<u32>()));
    }
    drop(liveliness);
    let _ = session.close().await;
    for (_, child, _) in local.slots.iter_mut() {
        if let Some(c) = child.as_mut() {
            let _ = c.start_kill();
            let _ = c.wait().await;
        }
    }
    Ok(report)
}
