//! The policy of a build, without I/O: which worker gets which frame, when an item is lost,
//! whose fault a loss is, when a worker is benched, when local workers are restarted, when
//! the build is done or cannot go on. Events go in with the time they happened; actions come
//! out for the adapters (`orchestrator.rs`: zenoh queries, the journal, child processes, the
//! terminal) to carry out. Time is passed in, so tests run it on a simulated clock.
//!
//! An item's lease follows its worker's heartbeats (SPEC.md, "Builds"): it is lost when they
//! stop, not when a fixed time has passed, and only a hard ceiling bounds one item. A frame
//! uses up its attempts only through its own faults (a malformed result, an error reply about
//! it, passing the ceiling); an item whose worker died, was killed or stopped heartbeating goes
//! back to the queue for free, and the frame is given up only when it was the item in progress
//! on `max_worker_deaths` workers that died.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::Duration;

/// The settings of the policy (`[build]` in the config).
#[derive(Debug, Clone, PartialEq)]
pub struct Policy {
    /// Items sent to one worker and not yet answered.
    pub max_in_flight: usize,
    /// The frame's own faults (malformed results, error replies, the ceiling) before it is
    /// given up as failed.
    pub max_attempts: u32,
    /// Workers that died (or stopped heartbeating) while this frame was their item in
    /// progress, before it is given up as failed.
    pub max_worker_deaths: u32,
    /// An in-flight item is lost when its worker has not said it is alive for this long.
    pub heartbeat_timeout: Duration,
    /// The hard limit of one item, heartbeats or not.
    pub item_ceiling: Duration,
    /// An item in flight this long (its worker still heartbeating) is reported as slow.
    pub slow_item: Duration,
    /// Consecutive lost or malformed items that bench a worker.
    pub strikes_to_bench: u32,
    /// The first bench, doubling with each further strike up to `bench_max`.
    pub bench_first: Duration,
    pub bench_max: Duration,
    /// Restarts of one local worker slot after its process exits.
    pub max_restarts: u32,
    /// Local worker slots the orchestrator started (0: workers started by hand).
    pub local_slots: usize,
    /// After an interrupt, how long in-flight items may still finish.
    pub stop_grace: Duration,
    /// How often to say that the build is waiting for workers while none is ready.
    pub wait_notice: Duration,
}

impl Default for Policy {
    fn default() -> Self {
        Self {
            max_in_flight: 2,
            max_attempts: 3,
            max_worker_deaths: 3,
            heartbeat_timeout: Duration::from_secs(20),
            item_ceiling: Duration::from_secs(3600),
            slow_item: Duration::from_secs(120),
            strikes_to_bench: 2,
            bench_first: Duration::from_secs(5),
            bench_max: Duration::from_secs(60),
            max_restarts: 3,
            local_slots: 0,
            stop_grace: Duration::from_secs(30),
            wait_notice: Duration::from_secs(30),
        }
    }
}

/// How a work item came back, as the adapter classified the reply.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// A result for this item that decoded and is not an error.
    Done,
    /// The worker answered about this frame with an error status: the frame's fault.
    Refused(String),
    /// Bytes that do not decode as a result, or a result that does not check out (another
    /// item's, ids not by SPEC.md).
    Malformed(String),
    /// The query ended without a reply before the ceiling: the worker's session went (it
    /// died or was killed), or it dropped the query.
    Unanswered(String),
    /// The worker refused the item because its identity is not the build's: the worker's
    /// fault, not the frame's.
    NotThisBuild(String),
}

#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    WorkerReady(String),
    WorkerGone(String),
    /// Worker W is alive; `item` is the item it is working on, if any.
    Heartbeat {
        worker: String,
        item: Option<usize>,
    },
    Reply {
        worker: String,
        item: usize,
        outcome: Outcome,
    },
    /// A local worker's process exited; `last_error` is the end of its log.
    LocalExited {
        slot: usize,
        last_error: String,
    },
    Tick,
    Interrupt,
}

/// Why an in-flight item came back without a result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum LossCause {
    /// Its worker's liveliness token went, or its query ended unanswered.
    WorkerDied,
    /// Its worker stopped heartbeating for `heartbeat_timeout`.
    HeartbeatStopped,
    /// It ran past `item_ceiling` (its worker may have gone on heartbeating).
    Ceiling,
}

impl LossCause {
    pub fn name(self) -> &'static str {
        match self {
            LossCause::WorkerDied => "worker_died",
            LossCause::HeartbeatStopped => "heartbeat_stopped",
            LossCause::Ceiling => "ceiling",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    Send {
        worker: String,
        item: usize,
        attempt: u32,
    },
    /// Journal the result the adapter holds for this item (its first good one).
    Journal {
        item: usize,
        attempts: u32,
    },
    /// A result that came after the item was journaled: counted, not written.
    Duplicate {
        worker: String,
        item: usize,
    },
    /// Give the frame up: journal an error result with this reason.
    GiveUp {
        item: usize,
        attempts: u32,
        reason: String,
    },
    /// An in-flight item came back without a result; `charged` says whether it used one
    /// of the frame's attempts or deaths.
    Lost {
        worker: String,
        item: usize,
        cause: LossCause,
        charged: bool,
        reason: String,
    },
    /// An item has been in flight for `seconds` while its worker kept heartbeating.
    Slow {
        worker: String,
        item: usize,
        seconds: f64,
    },
    Requeued {
        item: usize,
        reason: String,
    },
    Benched {
        worker: String,
        strikes: u32,
        seconds: f64,
    },
    Restart {
        slot: usize,
        generation: u32,
    },
    /// No worker is ready and items wait: say so, and where.
    Waiting {
        for_s: f64,
    },
    Stopping {
        in_flight: usize,
    },
    /// Every item is journaled, or the build was interrupted and its in-flight items are done.
    Finish,
    /// The build cannot go on (no local worker can start): the reason, to show the user.
    Fail(String),
}

#[derive(Debug, Default, Clone, PartialEq)]
pub struct Stats {
    pub done: usize,
    pub retries_by_item: BTreeMap<usize, u32>,
    pub duplicates: u64,
    pub malformed: u64,
    /// In-flight items that came back without a result, by cause.
    pub lost: BTreeMap<LossCause, u64>,
    /// Items reported slow.
    pub slow: u64,
    pub strikes: u64,
    pub workers_seen: BTreeSet<String>,
}

impl Stats {
    pub fn lost_total(&self) -> u64 {
        self.lost.values().sum()
    }
}

/// One item on one worker.
#[derive(Debug, Clone)]
struct Lease {
    sent_at: Duration,
    slow_said: bool,
}

pub struct Scheduler {
    policy: Policy,
    /// Work items sent per frame (the journal's count of who did the work).
    sends: Vec<u32>,
    /// The frame's own faults, against `max_attempts`.
    faults: Vec<u32>,
    /// Deaths of workers while this frame was their item in progress.
    deaths: Vec<u32>,
    done: Vec<bool>,
    pending: VecDeque<usize>,
    alive: BTreeSet<String>,
    in_flight: BTreeMap<String, BTreeMap<usize, Lease>>,
    last_beat: BTreeMap<String, Duration>,
    /// The item each worker last said it was working on.
    working_on: BTreeMap<String, usize>,
    /// Workers whose heartbeats stopped: no work until they beat again.
    silent: BTreeSet<String>,
    strikes: BTreeMap<String, u32>,
    benched_until: BTreeMap<String, Duration>,
    failed_on: BTreeMap<usize, String>,
    restarts: Vec<u32>,
    stopping_since: Option<Duration>,
    idle_since: Option<Duration>,
    last_notice: Option<Duration>,
    finished: bool,
    pub stats: Stats,
}

impl Scheduler {
    /// `done[i]`: item i already has a journaled result (a resumed build).
    pub fn new(policy: Policy, done: Vec<bool>) -> Self {
        let pending = (0..done.len()).filter(|&i| !done[i]).collect();
        let stats = Stats { done: done.iter().filter(|d| **d).count(), ..Default::default() };
        let restarts = vec![0; policy.local_slots];
        let n = done.len();
        Self {
            policy,
            sends: vec![0; n],
            faults: vec![0; n],
            deaths: vec![0; n],
            done,
            pending,
            alive: BTreeSet::new(),
            in_flight: BTreeMap::new(),
            last_beat: BTreeMap::new(),
            working_on: BTreeMap::new(),
            silent: BTreeSet::new(),
            strikes: BTreeMap::new(),
            benched_until: BTreeMap::new(),
            failed_on: BTreeMap::new(),
            restarts,
            stopping_since: None,
            idle_since: None,
            last_notice: None,
            finished: false,
            stats,
        }
    }

    pub fn total(&self) -> usize {
        self.done.len()
    }
    pub fn in_flight(&self) -> usize {
        self.in_flight.values().map(BTreeMap::len).sum()
    }
    pub fn alive(&self) -> usize {
        self.alive.len()
    }
    pub fn interrupted(&self) -> bool {
        self.stopping_since.is_some()
    }
    /// Work items sent for this frame so far.
    pub fn attempts(&self, item: usize) -> u32 {
        self.sends[item]
    }
    /// The frame's own faults and the worker deaths charged to it.
    pub fn charges(&self, item: usize) -> (u32, u32) {
        (self.faults[item], self.deaths[item])
    }

    /// Handles one event at time `now` (since the build started) and returns what to do.
    pub fn handle(&mut self, now: Duration, event: Event) -> Vec<Action> {
        let mut out = Vec::new();
        if self.finished {
            return out;
        }
        match event {
            Event::WorkerReady(w) => {
                self.stats.workers_seen.insert(w.clone());
                self.alive.insert(w);
            }
            Event::WorkerGone(w) => {
                self.alive.remove(&w);
                // Its items go back now, not when their heartbeats are missed.
                for item in self.in_flight.get(&w).map(|m| m.keys().copied().collect::<Vec<_>>()).unwrap_or_default() {
                    self.lose(&w, item, LossCause::WorkerDied, format!("worker {w} went away"), &mut out);
                }
                self.working_on.remove(&w);
            }
            Event::Heartbeat { worker, item } => {
                self.last_beat.insert(worker.clone(), now);
                self.silent.remove(&worker);
                match item {
                    Some(i) => self.working_on.insert(worker, i),
                    None => self.working_on.remove(&worker),
                };
            }
            Event::Reply { worker, item, outcome } => self.reply(now, worker, item, outcome, &mut out),
            Event::LocalExited { slot, last_error } => self.local_exited(slot, last_error, &mut out),
            Event::Tick => {}
            Event::Interrupt => {
                if self.stopping_since.is_some() {
                    // A second interrupt: stop at once, leaving in-flight items unjournaled.
                    self.finished = true;
                    out.push(Action::Finish);
                    return out;
                }
                self.stopping_since = Some(now);
                out.push(Action::Stopping { in_flight: self.in_flight() });
            }
        }
        if self.finished {
            return out;
        }
        self.check_leases(now, &mut out);
        self.dispatch(now, &mut out);
        self.check_end(now, &mut out);
        out
    }

    fn reply(&mut self, now: Duration, worker: String, item: usize, outcome: Outcome, out: &mut Vec<Action>) {
        let malformed = matches!(outcome, Outcome::Malformed(_));
        let why = match outcome {
            Outcome::Done => {
                if let Some(m) = self.in_flight.get_mut(&worker) {
                    m.remove(&item);
                }
                self.strikes.insert(worker.clone(), 0);
                self.benched_until.remove(&worker);
                if self.done[item] {
                    self.stats.duplicates += 1;
                    out.push(Action::Duplicate { worker, item });
                } else {
                    // A good result counts even when it comes after its item was taken back.
                    self.done[item] = true;
                    self.stats.done += 1;
                    self.pending.retain(|&i| i != item);
                    out.push(Action::Journal { item, attempts: self.sends[item] });
                }
                return;
            }
            Outcome::Unanswered(why) => {
                // The worker's session went, or it dropped the query: lost as a death (the
                // strike is moot for a dead worker, and benches one that drops queries).
                if self.in_flight.get(&worker).is_some_and(|m| m.contains_key(&item)) {
                    self.lose(&worker, item, LossCause::WorkerDied, why, out);
                    self.strike(now, &worker, out);
                }
                return;
            }
            Outcome::NotThisBuild(why) => {
                if self.in_flight.get_mut(&worker).and_then(|m| m.remove(&item)).is_some() {
                    self.strike(now, &worker, out);
                    self.failed_on.insert(item, worker.clone());
                    self.requeue(item, format!("{worker} is not of this build: {why}"), false, out);
                }
                return;
            }
            Outcome::Refused(why) | Outcome::Malformed(why) => why,
        };
        if self.in_flight.get_mut(&worker).and_then(|m| m.remove(&item)).is_none() {
            // The item was already taken back (its heartbeats stopped, or the ceiling) and
            // charged then: its query's end says nothing new.
            return;
        }
        self.faults[item] += 1;
        if malformed {
            self.stats.malformed += 1;
            self.strike(now, &worker, out);
            self.failed_on.insert(item, worker.clone());
            self.requeue(item, format!("malformed result from {worker}: {why}"), false, out);
        } else {
            self.requeue(item, why, false, out);
        }
    }

    /// An in-flight item comes back without a result. A death or a stop of heartbeats costs
    /// the frame nothing unless it was the worker's item in progress (then one of its
    /// `max_worker_deaths`); the ceiling is one of its attempts. Heartbeats that stop and
    /// the ceiling are strikes against the worker; a death is moot for it.
    fn lose(&mut self, worker: &str, item: usize, cause: LossCause, reason: String, out: &mut Vec<Action>) {
        if self.in_flight.get_mut(worker).and_then(|m| m.remove(&item)).is_none() {
            return;
        }
        *self.stats.lost.entry(cause).or_default() += 1;
        let in_progress = self.working_on.get(worker) == Some(&item);
        let charged = match cause {
            LossCause::Ceiling => {
                self.faults[item] += 1;
                true
            }
            LossCause::WorkerDied | LossCause::HeartbeatStopped => {
                if in_progress {
                    self.deaths[item] += 1;
                    self.working_on.remove(worker);
                }
                in_progress
            }
        };
        self.failed_on.insert(item, worker.to_owned());
        out.push(Action::Lost { worker: worker.to_owned(), item, cause, charged, reason: reason.clone() });
        // A frame that was in progress when its worker died goes to the back of the queue:
        // if it is what kills workers, the others' frames are done first.
        self.requeue(item, reason, charged && cause != LossCause::Ceiling, out);
    }

    /// From `strikes_to_bench` consecutive losses on, a worker gets no work for a while that
    /// doubles with each strike, then one item at a time until one succeeds: a broken worker,
    /// even alone, cannot burn through the items' attempts before a good one joins.
    fn strike(&mut self, now: Duration, worker: &str, out: &mut Vec<Action>) {
        self.stats.strikes += 1;
        let s = self.strikes.entry(worker.to_owned()).or_default();
        *s += 1;
        if *s >= self.policy.strikes_to_bench {
            let doublings = (*s - self.policy.strikes_to_bench).min(16);
            let bench = self.policy.bench_first.saturating_mul(1 << doublings).min(self.policy.bench_max);
            self.benched_until.insert(worker.to_owned(), now + bench);
            out.push(Action::Benched { worker: worker.to_owned(), strikes: *s, seconds: bench.as_secs_f64() });
        }
    }

    fn requeue(&mut self, item: usize, reason: String, to_back: bool, out: &mut Vec<Action>) {
        if self.done[item] {
            return;
        }
        let (faults, deaths) = (self.faults[item], self.deaths[item]);
        if faults >= self.policy.max_attempts || deaths >= self.policy.max_worker_deaths {
            self.done[item] = true;
            self.stats.done += 1;
            let why = if faults >= self.policy.max_attempts {
                format!("gave up after {faults} faults of the frame in {} work items: {reason}", self.sends[item])
            } else {
                format!("gave up after {deaths} workers died while working on it ({} work items): {reason}", self.sends[item])
            };
            out.push(Action::GiveUp { item, attempts: self.sends[item], reason: why });
        } else if !self.pending.contains(&item) {
            *self.stats.retries_by_item.entry(item).or_default() += 1;
            if to_back {
                self.pending.push_back(item);
            } else {
                self.pending.push_front(item);
            }
            out.push(Action::Requeued { item, reason });
        }
    }

    /// Items whose worker has been silent for `heartbeat_timeout` (counted from the later of
    /// its last heartbeat and the item's sending) are lost, and the worker gets no more work
    /// until it beats again; items past the ceiling are lost whatever their worker says.
    fn check_leases(&mut self, now: Duration, out: &mut Vec<Action>) {
        let mut lost = Vec::new();
        for (w, items) in &mut self.in_flight {
            let beat = self.last_beat.get(w).copied();
            for (&item, lease) in items.iter_mut() {
                let heard = beat.map_or(lease.sent_at, |b| b.max(lease.sent_at));
                if now >= lease.sent_at + self.policy.item_ceiling {
                    lost.push((
                        w.clone(),
                        item,
                        LossCause::Ceiling,
                        format!("no result within the ceiling of {} s (build.item_ceiling_secs)", self.policy.item_ceiling.as_secs_f64()),
                    ));
                } else if now >= heard + self.policy.heartbeat_timeout {
                    let silent_for = (now - heard).as_secs_f64();
                    lost.push((
                        w.clone(),
                        item,
                        LossCause::HeartbeatStopped,
                        format!("no heartbeat from {w} for {silent_for:.1} s (build.heartbeat_timeout_secs)"),
                    ));
                } else if !lease.slow_said && now >= lease.sent_at + self.policy.slow_item {
                    lease.slow_said = true;
                    self.stats.slow += 1;
                    out.push(Action::Slow { worker: w.clone(), item, seconds: (now - lease.sent_at).as_secs_f64() });
                }
            }
        }
        let mut struck = BTreeSet::new();
        for (w, item, cause, reason) in lost {
            if cause == LossCause::HeartbeatStopped {
                self.silent.insert(w.clone());
            }
            self.lose(&w, item, cause, reason, out);
            // One strike per worker per silence, however many items it held.
            if struck.insert(w.clone()) {
                self.strike(now, &w, out);
            }
        }
    }

    fn local_exited(&mut self, slot: usize, last_error: String, out: &mut Vec<Action>) {
        if self.stopping_since.is_some() || slot >= self.restarts.len() {
            return;
        }
        if self.restarts[slot] < self.policy.max_restarts {
            self.restarts[slot] += 1;
            out.push(Action::Restart { slot, generation: self.restarts[slot] });
            return;
        }
        self.restarts[slot] = u32::MAX;
        let all_gone = self.restarts.iter().all(|r| *r == u32::MAX);
        if all_gone && self.alive.is_empty() && !self.pending.is_empty() {
            self.finished = true;
            let tries = self.policy.max_restarts + 1;
            out.push(Action::Fail(format!(
                "no local worker could start: each of the {} exited {tries} times; the last one said:\n{last_error}",
                self.restarts.len()
            )));
        }
    }

    /// Each live worker gets items up to its in-flight bound; a slow worker answers later
    /// and so gets fewer.
    fn dispatch(&mut self, now: Duration, out: &mut Vec<Action>) {
        if self.stopping_since.is_some() {
            return;
        }
        let usable: Vec<String> =
            self.alive.iter().filter(|w| self.benched_until.get(*w).is_none_or(|t| *t <= now) && !self.silent.contains(*w)).cloned().collect();
        for w in &usable {
            let on_probation = self.strikes.get(w).copied().unwrap_or(0) >= self.policy.strikes_to_bench;
            // Near the end a second item queued behind a worker's current one would keep
            // another worker idle: then one at a time.
            let bound = if on_probation || self.pending.len() <= self.alive.len() { 1 } else { self.policy.max_in_flight };
            let slots = self.in_flight.entry(w.clone()).or_default();
            while slots.len() < bound {
                // An item goes back to the worker it failed on only when no other can take it.
                let pick = self.pending.iter().position(|i| self.failed_on.get(i) != Some(w) || usable.len() == 1);
                let Some(item) = pick.and_then(|k| self.pending.remove(k)) else { break };
                self.sends[item] += 1;
                slots.insert(item, Lease { sent_at: now, slow_said: false });
                out.push(Action::Send { worker: w.clone(), item, attempt: self.sends[item] });
            }
        }
    }

    fn check_end(&mut self, now: Duration, out: &mut Vec<Action>) {
        let busy = self.in_flight();
        let past_grace = self.stopping_since.is_some_and(|t| now >= t + self.policy.stop_grace);
        if ((self.pending.is_empty() || self.stopping_since.is_some()) && busy == 0) || past_grace {
            self.finished = true;
            out.push(Action::Finish);
            return;
        }
        // Nobody to work: say so now and then, so a build waiting for remote workers is
        // not silent.
        if self.alive.is_empty() && !self.pending.is_empty() && self.stopping_since.is_none() {
            let since = *self.idle_since.get_or_insert(now);
            let due = self.last_notice.map_or(now >= since + self.policy.wait_notice, |t| now >= t + self.policy.wait_notice);
            if due {
                self.last_notice = Some(now);
                out.push(Action::Waiting { for_s: (now - since).as_secs_f64() });
            }
        } else {
            self.idle_since = None;
            self.last_notice = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(t: f64) -> Duration {
        Duration::from_secs_f64(t)
    }

    fn sends(actions: &[Action]) -> Vec<(String, usize)> {
        actions.iter().filter_map(|a| if let Action::Send { worker, item, .. } = a { Some((worker.clone(), *item)) } else { None }).collect()
    }

    fn policy() -> Policy {
        Policy { max_in_flight: 1, ..Default::default() }
    }

    #[test]
    fn every_item_once_then_finish() {
        let mut sch = Scheduler::new(Policy::default(), vec![false, true, false]);
        let a = sch.handle(s(0.0), Event::WorkerReady("a".into()));
        assert_eq!(sends(&a), vec![("a".into(), 0), ("a".into(), 2)]);
        let a = sch.handle(s(1.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Done });
        assert_eq!(a, vec![Action::Journal { item: 0, attempts: 1 }]);
        let a = sch.handle(s(2.0), Event::Reply { worker: "a".into(), item: 2, outcome: Outcome::Done });
        assert_eq!(a, vec![Action::Journal { item: 2, attempts: 1 }, Action::Finish]);
        assert_eq!(sch.stats.done, 3);
    }

    #[test]
    fn a_reply_after_its_lease_is_a_duplicate_once_another_worker_delivered() {
        let mut sch = Scheduler::new(policy(), vec![false]);
        let a = sch.handle(s(0.0), Event::WorkerReady("a".into()));
        assert_eq!(sends(&a), vec![("a".into(), 0)]);
        assert!(sends(&sch.handle(s(0.0), Event::WorkerReady("b".into()))).is_empty());
        // a says nothing for the heartbeat timeout: the item goes to b, not back to a.
        sch.handle(s(0.0), Event::Heartbeat { worker: "b".into(), item: None });
        assert!(sends(&sch.handle(s(19.9), Event::Heartbeat { worker: "b".into(), item: None })).is_empty());
        let a = sch.handle(s(20.0), Event::Tick);
        assert_eq!(sends(&a), vec![("b".into(), 0)]);
        let a = sch.handle(s(21.0), Event::Reply { worker: "b".into(), item: 0, outcome: Outcome::Done });
        assert_eq!(a, vec![Action::Journal { item: 0, attempts: 2 }, Action::Finish]);
        // a's reply shows up after all: nothing more happens, the build is finished.
        assert!(sch.handle(s(22.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Done }).is_empty());
        assert_eq!(sch.stats.lost[&LossCause::HeartbeatStopped], 1);
    }

    #[test]
    fn a_late_reply_before_the_retry_answers_wins_and_the_retry_is_a_duplicate() {
        let mut sch = Scheduler::new(policy(), vec![false, false]);
        sch.handle(s(0.0), Event::WorkerReady("a".into()));
        sch.handle(s(0.0), Event::WorkerReady("b".into()));
        sch.handle(s(19.0), Event::Heartbeat { worker: "b".into(), item: Some(1) });
        let a = sch.handle(s(20.0), Event::Tick);
        // Item 0's worker fell silent and b can take it, so it waits for b (busy with item 1).
        assert!(matches!(&a[0], Action::Lost { worker, item: 0, cause: LossCause::HeartbeatStopped, charged: false, .. } if worker == "a"), "{a:?}");
        assert!(sends(&a).is_empty());
        let a = sch.handle(s(20.5), Event::Reply { worker: "b".into(), item: 1, outcome: Outcome::Done });
        assert_eq!(sends(&a), vec![("b".into(), 0)]);
        let a = sch.handle(s(21.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Done });
        assert_eq!(a, vec![Action::Journal { item: 0, attempts: 2 }]);
        let a = sch.handle(s(22.0), Event::Reply { worker: "b".into(), item: 0, outcome: Outcome::Done });
        assert_eq!(a, vec![Action::Duplicate { worker: "b".into(), item: 0 }, Action::Finish]);
        assert_eq!(sch.stats.duplicates, 1);
    }

    #[test]
    fn two_workers_failing_the_same_item_exhaust_its_attempts_and_it_is_given_up() {
        let mut sch = Scheduler::new(Policy { max_attempts: 3, ..policy() }, vec![false]);
        sch.handle(s(0.0), Event::WorkerReady("a".into()));
        sch.handle(s(0.0), Event::WorkerReady("b".into()));
        let a = sch.handle(s(1.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Malformed("garbage".into()) });
        assert_eq!(sends(&a), vec![("b".into(), 0)], "not back to the worker it failed on");
        let a = sch.handle(s(2.0), Event::Reply { worker: "b".into(), item: 0, outcome: Outcome::Malformed("garbage".into()) });
        assert_eq!(sends(&a), vec![("a".into(), 0)]);
        let a = sch.handle(s(3.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Refused("image does not decode".into()) });
        assert!(
            matches!(&a[0], Action::GiveUp { item: 0, attempts: 3, reason } if reason.starts_with("gave up after 3 faults of the frame in 3 work items")),
            "{a:?}"
        );
        assert_eq!(a.last(), Some(&Action::Finish));
        assert_eq!((sch.stats.malformed, sch.stats.lost_total(), sch.stats.retries_by_item[&0]), (2, 0, 2));
    }

    #[test]
    fn a_benched_worker_gets_nothing_until_its_bench_ends_then_one_at_a_time() {
        let mut sch = Scheduler::new(Policy { max_attempts: 9, ..Policy::default() }, vec![false; 6]);
        sch.handle(s(0.0), Event::WorkerReady("a".into()));
        sch.handle(s(1.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Malformed("x".into()) });
        let a = sch.handle(s(2.0), Event::Reply { worker: "a".into(), item: 1, outcome: Outcome::Malformed("x".into()) });
        assert!(matches!(&a[0], Action::Benched { seconds, .. } if *seconds == 5.0), "{a:?}");
        assert!(sends(&a).is_empty());
        assert!(sends(&sch.handle(s(6.9), Event::Tick)).is_empty());
        // Gone while benched, back later: still benched until its time, and its items are not lost.
        sch.handle(s(6.95), Event::WorkerGone("a".into()));
        assert!(sends(&sch.handle(s(6.99), Event::WorkerReady("a".into()))).is_empty());
        let a = sch.handle(s(7.0), Event::Tick);
        assert_eq!(sends(&a).len(), 1, "on probation: one at a time");
        let (_, item) = sends(&a)[0].clone();
        let a = sch.handle(s(8.0), Event::Reply { worker: "a".into(), item, outcome: Outcome::Done });
        assert_eq!(sends(&a).len(), 2, "a success ends probation");
    }

    #[test]
    fn a_worker_gone_with_items_in_flight_gives_them_back_at_once() {
        let mut sch = Scheduler::new(Policy::default(), vec![false; 3]);
        sch.handle(s(0.0), Event::WorkerReady("a".into()));
        let a = sch.handle(s(1.0), Event::WorkerGone("a".into()));
        assert_eq!(a.iter().filter(|x| matches!(x, Action::Requeued { .. })).count(), 2);
        let a = sch.handle(s(2.0), Event::WorkerReady("b".into()));
        assert_eq!(sends(&a), vec![("b".into(), 1), ("b".into(), 0)]);
        assert_eq!((sch.stats.lost[&LossCause::WorkerDied], sch.stats.strikes), (2, 0));
        assert_eq!(sch.charges(0), (0, 0), "a death costs a frame that was only queued nothing");
    }

    #[test]
    fn an_interrupt_in_the_tail_sends_nothing_more_and_waits_for_the_in_flight_items() {
        let mut sch = Scheduler::new(Policy::default(), vec![false; 4]);
        sch.handle(s(0.0), Event::WorkerReady("a".into()));
        let a = sch.handle(s(1.0), Event::Interrupt);
        assert_eq!(a, vec![Action::Stopping { in_flight: 2 }]);
        let a = sch.handle(s(2.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Done });
        assert_eq!(a, vec![Action::Journal { item: 0, attempts: 1 }]);
        let a = sch.handle(s(3.0), Event::Reply { worker: "a".into(), item: 1, outcome: Outcome::Done });
        assert_eq!(a, vec![Action::Journal { item: 1, attempts: 1 }, Action::Finish]);
        assert!(sch.interrupted() && sch.stats.done == 2);
    }

    #[test]
    fn an_interrupt_gives_in_flight_items_the_grace_and_a_second_one_stops_at_once() {
        let mut sch = Scheduler::new(Policy { heartbeat_timeout: s(100.0), ..Policy::default() }, vec![false; 4]);
        sch.handle(s(0.0), Event::WorkerReady("a".into()));
        sch.handle(s(1.0), Event::Interrupt);
        assert!(sch.handle(s(30.9), Event::Tick).is_empty());
        assert_eq!(sch.handle(s(31.0), Event::Tick), vec![Action::Finish]);
        let mut sch = Scheduler::new(Policy::default(), vec![false; 4]);
        sch.handle(s(0.0), Event::WorkerReady("a".into()));
        sch.handle(s(1.0), Event::Interrupt);
        assert_eq!(sch.handle(s(1.5), Event::Interrupt), vec![Action::Finish]);
    }

    #[test]
    fn local_workers_that_cannot_start_fail_the_build_with_their_error() {
        let mut sch = Scheduler::new(Policy { local_slots: 2, max_restarts: 1, ..Policy::default() }, vec![false; 2]);
        let err = "ModuleNotFoundError: No module named 'salsa_workers'".to_owned();
        for slot in [0, 1] {
            let a = sch.handle(s(0.5), Event::LocalExited { slot, last_error: err.clone() });
            assert_eq!(a, vec![Action::Restart { slot, generation: 1 }]);
        }
        assert!(sch.handle(s(1.0), Event::LocalExited { slot: 0, last_error: err.clone() }).is_empty());
        let a = sch.handle(s(1.0), Event::LocalExited { slot: 1, last_error: err.clone() });
        assert!(matches!(&a[..], [Action::Fail(why)] if why.contains("No module named 'salsa_workers'") && why.contains("exited 2 times")), "{a:?}");
        assert!(sch.handle(s(2.0), Event::Tick).is_empty(), "nothing after the end");
    }

    #[test]
    fn a_dead_local_worker_is_fine_while_another_works() {
        let mut sch = Scheduler::new(Policy { local_slots: 2, max_restarts: 0, ..Policy::default() }, vec![false; 2]);
        sch.handle(s(0.0), Event::WorkerReady("w1".into()));
        let a = sch.handle(s(1.0), Event::LocalExited { slot: 0, last_error: "killed".into() });
        assert!(!a.iter().any(|x| matches!(x, Action::Fail(_))), "{a:?}");
    }

    #[test]
    fn waiting_for_workers_is_said_every_wait_notice() {
        let mut sch = Scheduler::new(Policy { wait_notice: s(30.0), ..Policy::default() }, vec![false]);
        assert!(sch.handle(s(0.0), Event::Tick).is_empty());
        assert!(sch.handle(s(29.0), Event::Tick).is_empty());
        assert_eq!(sch.handle(s(30.0), Event::Tick), vec![Action::Waiting { for_s: 30.0 }]);
        assert!(sch.handle(s(45.0), Event::Tick).is_empty());
        assert_eq!(sch.handle(s(60.0), Event::Tick), vec![Action::Waiting { for_s: 60.0 }]);
        let a = sch.handle(s(61.0), Event::WorkerReady("a".into()));
        assert_eq!(sends(&a), vec![("a".into(), 0)]);
    }

    /// Runs the clock from `from` to `to` in steps of `every`: at each step the events
    /// `at(t)` gives, then a tick. Returns each step's time and actions.
    fn run(sch: &mut Scheduler, from: f64, to: f64, every: f64, at: impl Fn(f64) -> Vec<Event>) -> Vec<(f64, Action)> {
        let mut out = Vec::new();
        let mut t = from;
        while t <= to + 1e-9 {
            for e in at(t).into_iter().chain([Event::Tick]) {
                out.extend(sch.handle(s(t), e).into_iter().map(|a| (t, a)));
            }
            t += every;
        }
        out
    }

    fn beat(w: &str, item: Option<usize>) -> Event {
        Event::Heartbeat { worker: w.into(), item }
    }

    #[test]
    fn a_slow_item_is_kept_while_its_worker_heartbeats_and_said_to_be_slow() {
        let p = Policy { heartbeat_timeout: s(20.0), slow_item: s(60.0), ..policy() };
        let mut sch = Scheduler::new(p, vec![false]);
        sch.handle(s(0.0), Event::WorkerReady("a".into()));
        sch.handle(s(0.0), Event::WorkerReady("b".into()));
        // 15 times the heartbeat timeout on one item, b idle beside it the whole time.
        let during = run(&mut sch, 0.0, 300.0, 2.0, |_| vec![beat("a", Some(0)), beat("b", None)]);
        assert!(!during.iter().any(|(_, x)| matches!(x, Action::Lost { .. } | Action::Benched { .. } | Action::Send { .. })), "{during:?}");
        let slow: Vec<f64> = during.iter().filter(|(_, x)| matches!(x, Action::Slow { item: 0, .. })).map(|(t, _)| *t).collect();
        assert_eq!(slow, vec![60.0]);
        let a = sch.handle(s(301.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Done });
        assert_eq!(a, vec![Action::Journal { item: 0, attempts: 1 }, Action::Finish]);
        assert_eq!((sch.stats.lost_total(), sch.stats.strikes, sch.stats.slow), (0, 0, 1));
    }

    #[test]
    fn a_worker_whose_heartbeats_stop_loses_its_items_within_the_timeout_and_gets_no_more_until_it_beats() {
        let p = Policy { heartbeat_timeout: s(20.0), max_in_flight: 2, ..Policy::default() };
        let mut sch = Scheduler::new(p, vec![false; 6]);
        let first = sch.handle(s(0.0), Event::WorkerReady("a".into()));
        assert_eq!(sends(&first), vec![("a".into(), 0), ("a".into(), 1)]);
        sch.handle(s(0.0), Event::WorkerReady("b".into()));
        // a works on item 0 (item 1 queued behind it) and freezes after t=10; b works on.
        let steps = run(&mut sch, 0.0, 40.0, 1.0, |t| if t <= 10.0 { vec![beat("a", Some(0)), beat("b", Some(2))] } else { vec![beat("b", Some(2))] });
        let lost: Vec<(f64, usize, bool)> = steps
            .iter()
            .filter_map(
                |(t, x)| if let Action::Lost { item, cause: LossCause::HeartbeatStopped, charged, .. } = x { Some((*t, *item, *charged)) } else { None },
            )
            .collect();
        assert_eq!(lost, vec![(30.0, 0, true), (30.0, 1, false)], "the item in progress is charged a death, the queued one nothing");
        assert_eq!(sch.stats.strikes, 1, "one strike for one silence");
        assert_eq!((sch.charges(0), sch.charges(1)), ((0, 1), (0, 0)));
        assert!(!steps.iter().any(|(t, x)| *t > 30.0 && matches!(x, Action::Send { worker, .. } if worker == "a")), "a is silent: no work");
        // a beats again (its bench is over): it works again.
        let a = sch.handle(s(41.0), beat("a", None));
        let b_done = sch.handle(s(41.5), Event::Reply { worker: "b".into(), item: 2, outcome: Outcome::Done });
        assert!(sends(&a).iter().chain(sends(&b_done).iter()).any(|(w, _)| w == "a"), "{a:?} {b_done:?}");
    }

    #[test]
    fn a_worker_whose_heartbeats_lie_about_an_item_it_never_answers_loses_it_at_the_ceiling() {
        let p = Policy { heartbeat_timeout: s(20.0), item_ceiling: s(100.0), ..policy() };
        let mut sch = Scheduler::new(p, vec![false]);
        assert_eq!(sends(&sch.handle(s(0.0), Event::WorkerReady("liar".into()))), vec![("liar".into(), 0)]);
        sch.handle(s(0.0), Event::WorkerReady("b".into()));
        let steps = run(&mut sch, 0.0, 100.0, 1.0, |_| vec![beat("liar", Some(0)), beat("b", None)]);
        let lost: Vec<(f64, LossCause, bool)> =
            steps.iter().filter_map(|(t, x)| if let Action::Lost { cause, charged, .. } = x { Some((*t, *cause, *charged)) } else { None }).collect();
        assert_eq!(lost, vec![(100.0, LossCause::Ceiling, true)]);
        assert!(steps.iter().any(|(t, x)| *t == 100.0 && matches!(x, Action::Send { worker, item: 0, .. } if worker == "b")), "{steps:?}");
        assert_eq!(sch.charges(0), (1, 0), "the ceiling is one of the frame's attempts");
        assert_eq!(sch.stats.strikes, 1);
    }

    #[test]
    fn killed_workers_cost_a_queued_frame_nothing_and_one_in_progress_a_death_each() {
        // One attempt: any fault of the frame would give it up at once.
        let p = Policy { max_attempts: 1, max_worker_deaths: 3, max_in_flight: 2, ..Policy::default() };
        let mut sch = Scheduler::new(p, vec![false; 2]);
        // Six workers die in turn, each saying it works on item 0 (item 1 queued behind it,
        // then alone): item 0 is given up after the third, item 1 never.
        let mut given_up = Vec::new();
        for k in 0..6 {
            let w = format!("w{k}");
            let t = k as f64 * 10.0;
            let held = sends(&sch.handle(s(t), Event::WorkerReady(w.clone())));
            assert!(!held.is_empty(), "round {k}");
            sch.handle(s(t + 1.0), Event::Heartbeat { worker: w.clone(), item: Some(0) });
            // The query ends unanswered first, then the liveliness token goes.
            let mut a = sch.handle(s(t + 2.0), Event::Reply { worker: w.clone(), item: held[0].1, outcome: Outcome::Unanswered("no reply".into()) });
            a.extend(sch.handle(s(t + 2.1), Event::WorkerGone(w.clone())));
            given_up.extend(a.iter().filter_map(|x| if let Action::GiveUp { item, reason, .. } = x { Some((*item, reason.clone())) } else { None }));
        }
        assert_eq!(given_up.len(), 1, "{given_up:?}");
        assert_eq!(given_up[0].0, 0);
        assert!(given_up[0].1.starts_with("gave up after 3 workers died while working on it"), "{given_up:?}");
        assert_eq!(sch.charges(1), (0, 0));
        assert!(sch.attempts(1) >= 6, "sent to each of the six workers");
        assert_eq!(sch.stats.done, 1, "only the frame that was in progress at three deaths is ended");
    }

    #[test]
    fn a_frame_that_was_in_progress_at_a_death_goes_to_the_back_of_the_queue() {
        let mut sch = Scheduler::new(Policy { max_in_flight: 1, ..Policy::default() }, vec![false; 4]);
        sch.handle(s(0.0), Event::WorkerReady("a".into()));
        sch.handle(s(0.5), beat("a", Some(0)));
        sch.handle(s(1.0), Event::WorkerGone("a".into()));
        let mut order = Vec::new();
        let mut next = sends(&sch.handle(s(2.0), Event::WorkerReady("b".into())));
        let mut now = 2.0;
        while let Some((w, item)) = next.pop() {
            order.push(item);
            now += 1.0;
            next.extend(sends(&sch.handle(s(now), Event::Reply { worker: w, item, outcome: Outcome::Done })));
        }
        assert_eq!(order, vec![1, 2, 3, 0]);
    }
}
