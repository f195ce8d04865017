//! The policy of a build, without I/O: which worker gets which frame, when an item is lost,
//! when a worker is benched, when local workers are restarted, when the build is done or
//! cannot go on. Events go in with the time they happened; actions come out for the
//! adapters (`orchestrator.rs`: zenoh queries, the journal, child processes, the terminal)
//! to carry out. Time is passed in, so tests run it on a simulated clock.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::Duration;

/// The settings of the policy (`[build]` in the config).
#[derive(Debug, Clone, PartialEq)]
pub struct Policy {
    /// Items sent to one worker and not yet answered.
    pub max_in_flight: usize,
    /// Work items sent for one frame before it is given up as failed.
    pub max_attempts: u32,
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
    /// The worker answered, but with an error status or another item's result.
    Refused(String),
    /// Bytes that do not decode as a result, or a result that does not check out.
    Malformed(String),
    /// No reply within the lease, or the query failed.
    Lost(String),
}

#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    WorkerReady(String),
    WorkerGone(String),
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
    pub lost: u64,
    pub workers_seen: BTreeSet<String>,
}

pub struct Scheduler {
    policy: Policy,
    attempts: Vec<u32>,
    done: Vec<bool>,
    pending: VecDeque<usize>,
    alive: BTreeSet<String>,
    in_flight: BTreeMap<String, BTreeSet<usize>>,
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
        Self {
            policy,
            attempts: vec![0; done.len()],
            done,
            pending,
            alive: BTreeSet::new(),
            in_flight: BTreeMap::new(),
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
        self.in_flight.values().map(BTreeSet::len).sum()
    }
    pub fn alive(&self) -> usize {
        self.alive.len()
    }
    pub fn interrupted(&self) -> bool {
        self.stopping_since.is_some()
    }
    pub fn attempts(&self, item: usize) -> u32 {
        self.attempts[item]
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
                // Its items go back now, not when their leases run out.
                for i in self.in_flight.remove(&w).unwrap_or_default() {
                    self.requeue(i, format!("worker {w} went away"), &mut out);
                }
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
        self.dispatch(now, &mut out);
        self.check_end(now, &mut out);
        out
    }

    fn reply(&mut self, now: Duration, worker: String, item: usize, outcome: Outcome, out: &mut Vec<Action>) {
        if let Some(s) = self.in_flight.get_mut(&worker) {
            s.remove(&item);
        }
        match outcome {
            Outcome::Done => {
                self.strikes.insert(worker.clone(), 0);
                self.benched_until.remove(&worker);
                if self.done[item] {
                    self.stats.duplicates += 1;
                    out.push(Action::Duplicate { worker, item });
                } else {
                    self.done[item] = true;
                    self.stats.done += 1;
                    self.pending.retain(|&i| i != item);
                    out.push(Action::Journal { item, attempts: self.attempts[item] });
                }
            }
            Outcome::Refused(why) => self.requeue(item, why, out),
            Outcome::Malformed(why) => {
                self.stats.malformed += 1;
                self.strike(now, &worker, out);
                self.failed_on.insert(item, worker.clone());
                self.requeue(item, format!("malformed result from {worker}: {why}"), out);
            }
            Outcome::Lost(why) => {
                self.stats.lost += 1;
                self.strike(now, &worker, out);
                self.failed_on.insert(item, worker);
                self.requeue(item, why, out);
            }
        }
    }

    /// From `strikes_to_bench` consecutive losses on, a worker gets no work for a while that
    /// doubles with each strike, then one item at a time until one succeeds: a broken worker,
    /// even alone, cannot burn through the items' attempts before a good one joins.
    fn strike(&mut self, now: Duration, worker: &str, out: &mut Vec<Action>) {
        let s = self.strikes.entry(worker.to_owned()).or_default();
        *s += 1;
        if *s >= self.policy.strikes_to_bench {
            let doublings = (*s - self.policy.strikes_to_bench).min(16);
            let bench = self.policy.bench_first.saturating_mul(1 << doublings).min(self.policy.bench_max);
            self.benched_until.insert(worker.to_owned(), now + bench);
            out.push(Action::Benched { worker: worker.to_owned(), strikes: *s, seconds: bench.as_secs_f64() });
        }
    }

    fn requeue(&mut self, item: usize, reason: String, out: &mut Vec<Action>) {
        if self.done[item] {
            return;
        }
        if self.attempts[item] >= self.policy.max_attempts {
            self.done[item] = true;
            self.stats.done += 1;
            out.push(Action::GiveUp { item, attempts: self.attempts[item], reason: format!("gave up after {} work items: {reason}", self.attempts[item]) });
        } else {
            *self.stats.retries_by_item.entry(item).or_default() += 1;
            self.pending.push_front(item);
            out.push(Action::Requeued { item, reason });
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
        let usable: Vec<String> = self.alive.iter().filter(|w| self.benched_until.get(*w).is_none_or(|t| *t <= now)).cloned().collect();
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
                self.attempts[item] += 1;
                slots.insert(item);
                out.push(Action::Send { worker: w.clone(), item, attempt: self.attempts[item] });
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
        // a's lease runs out: the item goes to b, not back to a.
        let a = sch.handle(s(300.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Lost("no reply within the lease".into()) });
        assert_eq!(sends(&a), vec![("b".into(), 0)]);
        let a = sch.handle(s(301.0), Event::Reply { worker: "b".into(), item: 0, outcome: Outcome::Done });
        assert_eq!(a, vec![Action::Journal { item: 0, attempts: 2 }, Action::Finish]);
        // a's reply shows up after all: nothing more happens, the build is finished.
        assert!(sch.handle(s(302.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Done }).is_empty());
        assert_eq!(sch.stats.lost, 1);
    }

    #[test]
    fn a_late_reply_before_the_retry_answers_wins_and_the_retry_is_a_duplicate() {
        let mut sch = Scheduler::new(policy(), vec![false, false]);
        sch.handle(s(0.0), Event::WorkerReady("a".into()));
        sch.handle(s(0.0), Event::WorkerReady("b".into()));
        let a = sch.handle(s(300.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Lost("lease".into()) });
        // Item 0 failed on a and b can take it, so it waits for b (busy with item 1).
        assert!(sends(&a).is_empty());
        let a = sch.handle(s(300.5), Event::Reply { worker: "b".into(), item: 1, outcome: Outcome::Done });
        assert_eq!(sends(&a), vec![("b".into(), 0)]);
        let a = sch.handle(s(301.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Done });
        assert_eq!(a, vec![Action::Journal { item: 0, attempts: 2 }]);
        let a = sch.handle(s(302.0), Event::Reply { worker: "b".into(), item: 0, outcome: Outcome::Done });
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
        let a = sch.handle(s(3.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Lost("lease".into()) });
        assert!(matches!(&a[0], Action::Benched { worker, strikes: 2, .. } if worker == "a"), "{a:?}");
        assert!(matches!(&a[1], Action::GiveUp { item: 0, attempts: 3, reason } if reason.starts_with("gave up after 3 work items")), "{a:?}");
        assert_eq!(a.last(), Some(&Action::Finish));
        assert_eq!((sch.stats.malformed, sch.stats.lost, sch.stats.retries_by_item[&0]), (2, 1, 2));
    }

    #[test]
    fn a_benched_worker_gets_nothing_until_its_bench_ends_then_one_at_a_time() {
        let mut sch = Scheduler::new(Policy { max_attempts: 9, ..Policy::default() }, vec![false; 6]);
        sch.handle(s(0.0), Event::WorkerReady("a".into()));
        sch.handle(s(1.0), Event::Reply { worker: "a".into(), item: 0, outcome: Outcome::Lost("x".into()) });
        let a = sch.handle(s(2.0), Event::Reply { worker: "a".into(), item: 1, outcome: Outcome::Lost("x".into()) });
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
        assert_eq!(sch.stats.lost, 0);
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
        let mut sch = Scheduler::new(Policy::default(), vec![false; 4]);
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
}
