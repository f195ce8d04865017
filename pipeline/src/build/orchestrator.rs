//! The adapters of a build around its scheduler (`scheduler.rs`, where every decision is):
//! zenoh queries and liveliness, the journal, local worker processes, the progress bar and
//! the logs. Each turns what happened into an `Event` and carries out the `Action`s that
//! come back; none decides anything.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use dataset_schema::work::{WorkResult, STATUS_ERROR};
use indicatif::ProgressBar;
use tokio::sync::mpsc;

use super::items::Frames;
use super::journal::Journal;
use super::scheduler::{Action, Event, LossCause, Outcome, Policy, Scheduler};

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
    /// The hard limit of one work item (its lease otherwise follows its worker's heartbeats,
    /// `policy.heartbeat_timeout`); its query's deadline is a little later, so the scheduler's
    /// own ceiling decides.
    pub item_ceiling: Duration,
    pub tick: Duration,
    /// What the scheduler decides by (its `local_slots` is `workers`).
    pub policy: Policy,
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
    /// In-flight items that came back without a result, by cause (`worker_died`,
    /// `heartbeat_stopped`, `ceiling`).
    pub lost: BTreeMap<String, u64>,
    /// Items in flight longer than `build.slow_item_secs` while their worker heartbeated.
    pub slow: u64,
    pub strikes: u64,
    pub workers_seen: BTreeSet<String>,
    /// Per item that was lost or slow, what happened to it, in order.
    pub item_events: BTreeMap<String, Vec<String>>,
}

impl BuildReport {
    pub fn lost_total(&self) -> u64 {
        self.lost.values().sum()
    }

    /// The build metadata's `scheduling` record (SPEC.md, "Builds").
    pub fn scheduling_json(&self) -> serde_json::Value {
        serde_json::json!({"lost": self.lost, "slow": self.slow, "strikes": self.strikes, "items": self.item_events})
    }
}

/// How much later than the item's ceiling its query times out: the scheduler's ceiling, on
/// its clock, ends the item first.
const QUERY_MARGIN: Duration = Duration::from_secs(10);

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

/// What the adapters saw: a work item's query ended (classified before it becomes an
/// event, since its result is held here), or anything else.
enum Happened {
    Completion(Completion),
    Event(Event),
}

/// One JSON line on stderr with `-v`; `t` is seconds since the orchestrator started.
fn log(opts: &BuildOptions, started: Instant, mut event: serde_json::Value) {
    if opts.verbose {
        let t = started.elapsed().as_secs_f64();
        if let Some(m) = event.as_object_mut() {
            m.insert("t".into(), serde_json::json!((t * 1e6).round() / 1e6));
        }
        eprintln!("{event}");
    }
}

/// The local worker processes, one per slot.
struct LocalWorkers {
    children: Vec<Option<tokio::process::Child>>,
    logs: Vec<PathBuf>,
}

impl LocalWorkers {
    fn spawn(&mut self, opts: &BuildOptions, slot: usize, generation: u32) -> anyhow::Result<String> {
        let id = if generation == 0 { format!("{}-w{slot}", opts.job) } else { format!("{}-w{slot}r{generation}", opts.job) };
        let endpoint = opts.listen.first().or(opts.connect.first()).ok_or_else(|| anyhow::anyhow!("no endpoint for local workers"))?;
        let log_path = opts.worker_log_dir.join(format!("{id}.log"));
        let log = std::fs::File::create(&log_path)?;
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
        let child = cmd
            .spawn()
            .map_err(|e| anyhow::anyhow!("starting a worker with {}: {e} (set SALSA_PYTHON, [build] python or run scripts/setup.sh)", opts.python.display()))?;
        if slot >= self.children.len() {
            self.children.resize_with(slot + 1, || None);
            self.logs.resize(slot + 1, PathBuf::new());
        }
        self.children[slot] = Some(child);
        self.logs[slot] = log_path;
        Ok(id)
    }

    /// Slots whose process has exited since the last look, with the end of its log.
    fn exited(&mut self) -> Vec<(usize, String)> {
        let mut out = Vec::new();
        for (slot, child) in self.children.iter_mut().enumerate() {
            if child.as_mut().is_some_and(|c| c.try_wait().ok().flatten().is_some()) {
                *child = None;
                out.push((slot, last_lines(&self.logs[slot], 6)));
            }
        }
        out
    }

    async fn stop(&mut self) {
        for c in self.children.iter_mut().flatten() {
            // Already gone is fine: the point is that none outlives the build.
            if c.start_kill().is_ok() {
                let _ = c.wait().await;
            }
        }
    }
}

fn last_lines(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let tail = lines[lines.len().saturating_sub(n)..].join("\n");
    if tail.is_empty() {
        format!("(nothing in {})", path.display())
    } else {
        format!("{tail}\n(whole log: {})", path.display())
    }
}

/// What became of a reply (`plan::classify`), with the frame's own checks.
fn classify(frames: &Frames, c: &Completion, dataset_seed: u64) -> (Outcome, Option<WorkResult>) {
    let reply = c.outcome.as_ref().map(Vec::as_slice).map_err(String::as_str);
    super::plan::classify(&frames.items[c.item].item_id(), reply, |r| frames.check_result(c.item, r, dataset_seed))
}

pub async fn run(frames: &Frames, journal: &Journal, opts: &BuildOptions, progress: &ProgressBar) -> anyhow::Result<BuildReport> {
    let total = frames.items.len();
    let done: Vec<bool> = frames.items.iter().map(|it| journal.has(&it.bag, it.index)).collect();
    let mut sched = Scheduler::new(Policy { local_slots: opts.workers, ..opts.policy.clone() }, done);
    let mut report = BuildReport { total, already_done: sched.stats.done, done: sched.stats.done, ..Default::default() };
    progress.set_length(total as u64);
    progress.set_position(report.done as u64);
    if report.done == total {
        return Ok(report);
    }

    let started = Instant::now();
    log(opts, started, serde_json::json!({"event": "start", "frames": total, "to_do": total - report.done, "workers": opts.workers}));
    let config = crate::net::zenoh_config(&opts.mode, &opts.listen, &opts.connect, opts.zenoh_config.as_deref())?;
    let session = zenoh::open(config).await.map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
    let alive_key = format!("salsa/{}/alive/*", opts.job);
    let liveliness =
        session.liveliness().declare_subscriber(&alive_key).history(true).await.map_err(|e| anyhow::anyhow!("liveliness subscriber on {alive_key}: {e}"))?;
    let progress_key = format!("salsa/{}/progress/*", opts.job);
    let heartbeats = session.declare_subscriber(&progress_key).await.map_err(|e| anyhow::anyhow!("heartbeat subscriber on {progress_key}: {e}"))?;
    let nearby_key = format!("salsa/{}/nearby", opts.job);
    let nearby_queries = session.declare_queryable(&nearby_key).await.map_err(|e| anyhow::anyhow!("nearby frames queryable on {nearby_key}: {e}"))?;
    let item_index: std::collections::HashMap<String, usize> = frames.items.iter().enumerate().map(|(i, it)| (it.item_id(), i)).collect();
    let mut local = LocalWorkers { children: Vec::new(), logs: Vec::new() };
    for slot in 0..opts.workers {
        local.spawn(opts, slot, 0)?;
    }

    let (tx, mut rx) = mpsc::unbounded_channel::<Completion>();
    let mut ticker = tokio::time::interval(opts.tick);
    let mut interrupts = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    let mut pairs_written: u64 = 0;
    let mut sent: u64 = 0;
    // Workers that refused items as not of this build, said once each.
    let mut refusing = BTreeSet::new();
    // Workers whose heartbeats stopped, said once each.
    let mut silenced = BTreeSet::new();
    let mut next = vec![Happened::Event(Event::Tick)];
    let outcome = 'run: loop {
        for happened in std::mem::take(&mut next) {
            // The result a good reply brought, held until the scheduler says what to do with it.
            let mut held: Option<(WorkResult, serde_json::Value)> = None;
            let event = match happened {
                Happened::Completion(c) => {
                    let (worker, item) = (c.worker.clone(), c.item);
                    let (outcome, result) = classify(frames, &c, opts.dataset_seed);
                    report.duplicates += c.extra_replies as u64;
                    let it = &frames.items[c.item];
                    match &outcome {
                        Outcome::Done => {}
                        Outcome::NotThisBuild(why) => {
                            log(opts, started, serde_json::json!({"event": "not_this_build", "worker": worker, "item": it.item_id(), "reason": why}));
                            if refusing.insert(worker.clone()) {
                                progress.suspend(|| eprintln!("worker {worker} refuses this build's items: {why}"));
                            }
                        }
                        Outcome::Refused(why) => {
                            log(opts, started, serde_json::json!({"event": "error", "worker": worker, "item": it.item_id(), "reason": why}))
                        }
                        Outcome::Malformed(why) => {
                            log(opts, started, serde_json::json!({"event": "malformed", "worker": worker, "item": it.item_id(), "reason": why}))
                        }
                        // Whether it counts, and against whom, is the scheduler's `Lost` action.
                        Outcome::Unanswered(why) => {
                            log(opts, started, serde_json::json!({"event": "unanswered", "worker": worker, "item": it.item_id(), "reason": why}))
                        }
                    }
                    held = result.map(|r| {
                        let handle = serde_json::from_str::<serde_json::Value>(&r.timings_json).ok().and_then(|t| t.get("handle")?.as_f64());
                        let bytes = c.outcome.as_ref().map_or(0, Vec::len);
                        let timing = serde_json::json!({"bytes_sent": c.sent_bytes, "bytes_received": bytes, "encode_s": c.encode.as_secs_f64(),
                            "round_trip_s": c.round_trip.as_secs_f64(), "worker_handle_s": handle});
                        (r, timing)
                    });
                    Event::Reply { worker, item, outcome }
                }
                Happened::Event(e) => e,
            };
            for action in sched.handle(started.elapsed(), event) {
                match action {
                    Action::Send { worker, item, attempt } => {
                        let encode_started = Instant::now();
                        let payload = frames.work_item(item, opts.dataset_seed, &opts.options_json)?;
                        let encode = encode_started.elapsed();
                        log(opts, started, serde_json::json!({"event": "send", "worker": worker, "item": frames.items[item].item_id(), "attempt": attempt}));
                        send(&session, opts, tx.clone(), worker, item, payload, encode);
                        sent += 1;
                        // Each item reads its image from the map once: a build's memory should
                        // not grow with the images it sent.
                        frames.release_resident_after(sent);
                    }
                    Action::Journal { item, attempts } => {
                        let it = &frames.items[item];
                        let (r, timing) = held.take().expect("the scheduler journals only a held result");
                        let decode_write = Instant::now();
                        journal.put(&it.bag, it.index, attempts, &r)?;
                        pairs_written += r.pairs.iter().filter(|p| p.verified).count() as u64;
                        let mut line = serde_json::json!({"event": "result", "worker": r.worker_id, "item": it.item_id(), "status": r.status,
                            "pairs": r.pairs.iter().filter(|p| p.verified).count(), "decode_write_s": decode_write.elapsed().as_secs_f64()});
                        if let (Some(l), Some(t)) = (line.as_object_mut(), timing.as_object()) {
                            l.extend(t.clone());
                        }
                        log(opts, started, line);
                    }
                    Action::Duplicate { worker, item } => {
                        report.duplicates += 1;
                        log(opts, started, serde_json::json!({"event": "duplicate", "worker": worker, "item": frames.items[item].item_id()}));
                    }
                    Action::GiveUp { item, attempts, reason } => {
                        let it = &frames.items[item];
                        let r = WorkResult {
                            item_id: it.item_id(),
                            status: STATUS_ERROR,
                            reason,
                            backends_json: "{}".into(),
                            timings_json: "{}".into(),
                            ..Default::default()
                        };
                        journal.put(&it.bag, it.index, attempts, &r)?;
                        log(opts, started, serde_json::json!({"event": "gave_up", "item": it.item_id(), "reason": r.reason}));
                    }
                    Action::Lost { worker, item, cause, charged, reason } => {
                        let id = frames.items[item].item_id();
                        if cause == LossCause::HeartbeatStopped && silenced.insert(worker.clone()) {
                            progress.suspend(|| {
                                eprintln!(
                                    "worker {worker}: {reason}; its items go to other workers and it gets none until it beats again (its heartbeats on salsa/{}/progress/{worker} must reach this orchestrator: a router's access control must allow them)",
                                    opts.job
                                )
                            });
                        }
                        let charge = if charged { "charged to the frame" } else { "not charged" };
                        report.item_events.entry(id.clone()).or_default().push(format!("lost on {worker}: {} ({charge}): {reason}", cause.name()));
                        log(
                            opts,
                            started,
                            serde_json::json!({"event": "lost", "worker": worker, "item": id, "cause": cause.name(), "charged": charged, "reason": reason}),
                        )
                    }
                    Action::Slow { worker, item, seconds } => {
                        let id = frames.items[item].item_id();
                        report.item_events.entry(id.clone()).or_default().push(format!("slow on {worker}: {seconds:.0} s in flight, still heartbeating"));
                        log(opts, started, serde_json::json!({"event": "slow", "worker": worker, "item": id, "seconds": seconds}))
                    }
                    Action::Requeued { item, reason } => log(opts, started, serde_json::json!({"event": "requeue", "item": frames.items[item].item_id(), "reason": reason})),
                    Action::Benched { worker, strikes, seconds } => log(opts, started, serde_json::json!({"event": "worker_benched", "worker": worker, "strikes": strikes, "seconds": seconds})),
                    Action::Restart { slot, generation } => {
                        let id = local.spawn(opts, slot, generation)?;
                        log(opts, started, serde_json::json!({"event": "worker_restart", "slot": slot, "worker": id}));
                    }
                    Action::Waiting { for_s } => progress.suspend(|| {
                        let endpoint = opts.listen.first().or(opts.connect.first()).map_or("ENDPOINT", String::as_str);
                        eprintln!("no worker ready after {for_s:.0} s; waiting on {endpoint} for job {}: python -m salsa_workers worker --connect {endpoint} --job {}", opts.job, opts.job);
                    }),
                    Action::Stopping { in_flight } => progress.suspend(|| eprintln!("interrupted: letting {in_flight} in-flight items finish (Ctrl-C again to stop at once)")),
                    Action::Finish => break 'run Ok(()),
                    Action::Fail(why) => break 'run Err(anyhow::anyhow!(
                        "{why}\nThe workers run `{} -m salsa_workers`: run `bash scripts/setup.sh` to install salsa_workers into the project's .venv, or point SALSA_PYTHON or [build] python at a Python that has it",
                        opts.python.display()
                    )),
                }
            }
        }
        report.done = sched.stats.done;
        progress.set_position(report.done as u64);
        progress.set_message(format!("pairs {pairs_written}, workers alive {}, retries {}", sched.alive(), sched.stats.retries_by_item.values().sum::<u32>()));

        tokio::select! {
            Some(c) = rx.recv() => next.push(Happened::Completion(c)),
            Ok(sample) = liveliness.recv_async() => {
                let w = sample.key_expr().as_str().rsplit('/').next().unwrap_or_default().to_owned();
                match sample.kind() {
                    zenoh::sample::SampleKind::Put => {
                        log(opts, started, serde_json::json!({"event": "worker_ready", "worker": w}));
                        next.push(Happened::Event(Event::WorkerReady(w)));
                    }
                    zenoh::sample::SampleKind::Delete => {
                        log(opts, started, serde_json::json!({"event": "worker_gone", "worker": w}));
                        next.push(Happened::Event(Event::WorkerGone(w)));
                    }
                }
            }
            Ok(sample) = heartbeats.recv_async() => {
                let worker = sample.key_expr().as_str().rsplit('/').next().unwrap_or_default().to_owned();
                // The payload names the item in progress (empty between items); an item of
                // another pass or build is no item of this one.
                let named = String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned();
                next.push(Happened::Event(Event::Heartbeat { worker, item: item_index.get(&named).copied() }));
            }
            Ok(query) = nearby_queries.recv_async() => {
                // A worker removing someone asks for the item's nearby frames one by one.
                let request = query.payload().map(|p| String::from_utf8_lossy(&p.to_bytes()).into_owned()).unwrap_or_default();
                let replied = match frames.nearby_image(&request) {
                    Ok(image) => query.reply(query.key_expr().clone(), image.to_vec()).await,
                    Err(why) => {
                        log(opts, started, serde_json::json!({"event": "nearby_refused", "request": request, "reason": why}));
                        query.reply_err(why).await
                    }
                };
                if let Err(e) = replied {
                    log(opts, started, serde_json::json!({"event": "nearby_reply_failed", "request": request, "reason": e.to_string()}));
                }
            }
            _ = interrupts.recv() => next.push(Happened::Event(Event::Interrupt)),
            _ = ticker.tick() => {
                for (slot, last_error) in local.exited() {
                    log(opts, started, serde_json::json!({"event": "worker_exited", "slot": slot}));
                    next.push(Happened::Event(Event::LocalExited { slot, last_error }));
                }
                next.push(Happened::Event(Event::Tick));
            }
        }
    };
    drop(liveliness);
    drop(heartbeats);
    drop(nearby_queries);
    if let Err(e) = session.close().await {
        log(opts, started, serde_json::json!({"event": "session_close_failed", "reason": e.to_string()}));
    }
    local.stop().await;
    outcome?;
    report.done = sched.stats.done;
    report.interrupted = sched.interrupted();
    report.malformed = sched.stats.malformed;
    report.lost = sched.stats.lost.iter().map(|(cause, n)| (cause.name().to_owned(), *n)).collect();
    report.slow = sched.stats.slow;
    report.strikes = sched.stats.strikes;
    report.workers_seen = sched.stats.workers_seen.clone();
    for (item, n) in &sched.stats.retries_by_item {
        *report.retries.entry(frames.items[*item].bag.clone()).or_default() += n;
    }
    Ok(report)
}

/// Sends one work item as a zenoh query whose timeout is a little past the item's ceiling;
/// the first reply (or its absence) comes back on `tx`, later ones are counted.
fn send(session: &zenoh::Session, opts: &BuildOptions, tx: mpsc::UnboundedSender<Completion>, worker: String, item: usize, payload: Vec<u8>, encode: Duration) {
    let key = format!("salsa/{}/worker/{worker}/work", opts.job);
    let (session, lease, sent_bytes) = (session.clone(), opts.item_ceiling + QUERY_MARGIN, payload.len());
    tokio::spawn(async move {
        let mut first: Option<Result<Vec<u8>, String>> = None;
        let mut extra_replies = 0u32;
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
                        extra_replies += 1;
                    }
                }
            }
        }
        let outcome = first.unwrap_or_else(|| Err(format!("the query ended without a reply after {:.1} s", sent.elapsed().as_secs_f64())));
        // The receiver is gone only once the build has ended; this late reply is moot then.
        let _ = tx.send(Completion { worker, item, outcome, extra_replies, encode, round_trip, sent_bytes });
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use zenoh::Wait;

    fn options(job: &str) -> BuildOptions {
        BuildOptions {
            job: job.to_owned(),
            listen: Vec::new(),
            connect: Vec::new(),
            mode: "peer".to_owned(),
            zenoh_config: None,
            workers: 0,
            python: PathBuf::from("python3"),
            worker_config: None,
            worker_log_dir: std::env::temp_dir(),
            dataset_seed: 7,
            options_json: "{}".to_owned(),
            item_ceiling: Duration::from_secs(5),
            tick: Duration::from_millis(100),
            policy: Policy::default(),
            verbose: false,
        }
    }

    fn free_endpoint() -> String {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        format!("tcp/127.0.0.1:{}", l.local_addr().unwrap().port())
    }

    /// The orchestrator's session and a worker's, joined over loopback TCP; the worker answers
    /// `.../worker/<name>/work` as `answer` says: each entry a reply, or an error reply.
    async fn joined(
        job: &str,
        answers: &[(&str, Vec<Result<&'static str, &'static str>>)],
    ) -> (zenoh::Session, zenoh::Session, Vec<zenoh::query::Queryable<()>>) {
        let at = free_endpoint();
        let orchestrator = zenoh::open(crate::net::zenoh_config("peer", std::slice::from_ref(&at), &[], None).unwrap()).await.unwrap();
        let worker = zenoh::open(crate::net::zenoh_config("peer", &[], &[at], None).unwrap()).await.unwrap();
        let mut queryables = Vec::new();
        for (name, replies) in answers {
            let replies = replies.clone();
            let q = worker
                .declare_queryable(format!("salsa/{job}/worker/{name}/work"))
                .callback(move |query| {
                    let asked = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
                    for r in &replies {
                        match r {
                            Ok(text) => query.reply(query.key_expr().clone(), [asked.as_slice(), text.as_bytes()].concat()).wait().unwrap(),
                            Err(why) => query.reply_err(*why).wait().unwrap(),
                        }
                    }
                })
                .await
                .unwrap();
            queryables.push(q);
        }
        // Until the worker's queryables are known here, a query finds nobody.
        let key = format!("salsa/{job}/worker/{}/work", answers[0].0);
        for _ in 0..100 {
            let replies = orchestrator.get(&key).timeout(Duration::from_secs(2)).await.unwrap();
            if replies.recv_async().await.is_ok() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        (orchestrator, worker, queryables)
    }

    fn runtime() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
    }

    #[test]
    fn a_work_query_brings_back_the_first_reply_and_counts_the_others() {
        runtime().block_on(async {
            let job = "adapter-replies";
            let answers = [("w1", vec![Ok(":first"), Ok(":second"), Ok(":third")]), ("w2", vec![Err("no model at /weights/sam2.pt")])];
            let (orchestrator, _worker, _q) = joined(job, &answers).await;
            let opts = options(job);
            let (tx, mut rx) = mpsc::unbounded_channel();
            send(&orchestrator, &opts, tx.clone(), "w1".into(), 3, b"item".to_vec(), Duration::from_millis(2));
            let c = rx.recv().await.unwrap();
            assert_eq!((c.worker.as_str(), c.item, c.sent_bytes, c.extra_replies), ("w1", 3, 4, 2));
            assert_eq!(c.outcome.unwrap(), b"item:first");
            assert_eq!(c.encode, Duration::from_millis(2));
            // A worker's error reply is the item's outcome, with what it said.
            send(&orchestrator, &opts, tx, "w2".into(), 4, b"x".to_vec(), Duration::ZERO);
            let c = rx.recv().await.unwrap();
            assert_eq!((c.item, c.extra_replies), (4, 0));
            assert_eq!(c.outcome.unwrap_err(), "error reply: no model at /weights/sam2.pt");
        });
    }

    #[test]
    fn a_work_query_nobody_answers_ends_as_an_error_not_a_hang() {
        runtime().block_on(async {
            let job = "adapter-silence";
            let (orchestrator, _worker, _q) = joined(job, &[("w1", vec![Ok("")])]).await;
            let (tx, mut rx) = mpsc::unbounded_channel();
            send(&orchestrator, &options(job), tx, "gone".into(), 0, Vec::new(), Duration::ZERO);
            let c = tokio::time::timeout(Duration::from_secs(30), rx.recv()).await.expect("an outcome within the query's lease").unwrap();
            let why = c.outcome.unwrap_err();
            assert!(why.starts_with("the query ended without a reply after "), "{why}");
        });
    }

    #[test]
    fn a_worker_log_s_tail_is_its_last_lines_and_says_where_the_rest_is() {
        let dir = std::env::temp_dir().join(format!("salsa-last-lines-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("worker-0.log");
        std::fs::write(&log, "one\n\ntwo\nthree\n  \nfour\n").unwrap();
        assert_eq!(last_lines(&log, 2), format!("three\nfour\n(whole log: {})", log.display()));
        assert_eq!(last_lines(&log, 10), format!("one\ntwo\nthree\nfour\n(whole log: {})", log.display()));
        let missing = dir.join("never-written.log");
        assert_eq!(last_lines(&missing, 3), format!("(nothing in {})", missing.display()));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
