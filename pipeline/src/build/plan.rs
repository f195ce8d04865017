//! What a build does and in which order, decided from its configuration and its results:
//! the passes, the scheduler's policy, what is kept of the journal when the pairs are
//! written, and the build's metadata. Pure functions, so each decision is unit-tested here;
//! `salsa build` (the CLI) only carries them out.

use std::collections::BTreeMap;
use std::time::Duration;

use dataset_schema::definitions::IDENTITY_MISMATCH;
use dataset_schema::work::{WorkResult, STATUS_ERROR};

use super::assemble::BuildCounts;
use super::scheduler::{Outcome, Policy};
use crate::config::Config;

/// A pass over the workers, in the order a build makes them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pass {
    /// `[worker.bank] source = "dataset"`: the person bank is cut from the dataset's own
    /// people first (SPEC.md, "Pairs": the bank rule), since every pair's appearance variants
    /// draw from it and its content is part of the workers' identity.
    Bank,
    /// `[build] calibrate_per_bag`: the people of some frames of each bag, to fit its camera
    /// before any pair is placed with it.
    Calibration,
    /// Every frame, for its pairs.
    Pairs,
}

/// Whether the worker configuration asks for a bank cut from the dataset.
pub fn bank_from_dataset(worker: &toml::Table) -> bool {
    worker.get("bank").and_then(toml::Value::as_table).and_then(|b| b.get("source")).and_then(toml::Value::as_str) == Some("dataset")
}

/// The passes of a build, in order.
pub fn passes(config: &Config) -> Vec<Pass> {
    let mut out = Vec::new();
    if bank_from_dataset(&config.worker) {
        out.push(Pass::Bank);
    }
    if config.build.calibrate_per_bag {
        out.push(Pass::Calibration);
    }
    out.push(Pass::Pairs);
    out
}

/// The scheduler's policy from `[build]`, with `local_workers` processes of this host.
pub fn policy(config: &Config, local_workers: usize) -> Policy {
    let b = &config.build;
    Policy {
        max_in_flight: b.max_in_flight,
        max_attempts: b.max_attempts,
        max_worker_deaths: b.max_worker_deaths,
        heartbeat_timeout: Duration::from_secs_f64(b.heartbeat_timeout_secs),
        item_ceiling: Duration::from_secs_f64(b.item_ceiling_secs),
        slow_item: Duration::from_secs_f64(b.slow_item_secs),
        strikes_to_bench: b.strikes_to_bench,
        bench_first: Duration::from_secs_f64(b.bench_secs),
        bench_max: Duration::from_secs_f64(b.bench_max_secs),
        max_restarts: b.max_restarts,
        local_slots: local_workers,
        // In-flight items finish within their ceiling anyway.
        stop_grace: Duration::from_secs_f64(b.stop_grace_secs.min(b.item_ceiling_secs)),
        wait_notice: Duration::from_secs_f64(b.wait_notice_secs),
    }
}

/// What became of a worker's reply to the item `item_id` (the reply's bytes, or why none came):
/// the outcome the scheduler charges (SPEC.md, "Builds": whose fault a loss is), and the
/// result to journal when it is good. `check` is the frame's own checks of a result (ids,
/// seeds, patches: `Frames::check_result`).
pub fn classify(item_id: &str, reply: Result<&[u8], &str>, check: impl FnOnce(&WorkResult) -> Result<(), String>) -> (Outcome, Option<WorkResult>) {
    match reply {
        Err(why) => (Outcome::Unanswered(why.to_owned()), None),
        Ok(bytes) => match WorkResult::decode(bytes) {
            Err(e) => (Outcome::Malformed(e.to_string()), None),
            Ok(r) if r.item_id != item_id => (Outcome::Refused(format!("result for {} instead of {item_id}", r.item_id)), None),
            // Another build's worker: its strike, not the frame's.
            Ok(r) if r.status == STATUS_ERROR && r.reason.starts_with(IDENTITY_MISMATCH) => (Outcome::NotThisBuild(r.reason), None),
            Ok(r) if r.status == STATUS_ERROR => (Outcome::Refused(r.reason), None),
            Ok(r) => match check(&r) {
                Ok(()) => (Outcome::Done, Some(r)),
                Err(why) => (Outcome::Malformed(why), None),
            },
        },
    }
}

/// What is kept of the journal once `pairs.mcap` is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CleanUp {
    /// Every frame made it into the file: the journals (the pairs pass's and the calibration
    /// pass's) have nothing left to give and go.
    RemoveAll,
    /// Some frames failed: the results of the others stay, so that the next run sends only
    /// the failed frames again; the failed frames' entries go, so that it does send them.
    RemoveFailed,
}

pub fn clean_up(counts: &BTreeMap<String, BuildCounts>) -> CleanUp {
    if failed_frames(counts) == 0 {
        CleanUp::RemoveAll
    } else {
        CleanUp::RemoveFailed
    }
}

pub fn failed_frames(counts: &BTreeMap<String, BuildCounts>) -> u64 {
    counts.values().map(|c| c.funnel.failed_frames).sum()
}

/// What `pairs.mcap`'s `salsa.build` metadata records (SPEC.md, "Metadata").
pub struct BuildRecord<'a> {
    pub job: &'a str,
    pub seed: u64,
    pub worker_config_json: String,
    pub bank_manifest: Option<String>,
    pub identity: &'a serde_json::Value,
    pub worker_identity: &'a str,
    pub scheduling: serde_json::Value,
    /// The calibration pass's fits, as JSON.
    pub calibration: Option<String>,
}

impl BuildRecord<'_> {
    pub fn metadata(self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("job".into(), self.job.to_owned());
        m.insert("seed".into(), self.seed.to_string());
        m.insert("worker_config".into(), self.worker_config_json);
        if let Some(manifest) = self.bank_manifest {
            // The build folder goes when the build completes: the dataset keeps where its
            // appearance variants' people came from.
            m.insert("bank_manifest".into(), manifest);
        }
        m.insert("tool_version".into(), crate::TOOL_VERSION.into());
        m.insert("identity".into(), self.identity.to_string());
        m.insert("scheduling".into(), self.scheduling.to_string());
        m.insert("worker_identity".into(), self.worker_identity.to_owned());
        if let Some(c) = self.calibration {
            m.insert("calibration".into(), c);
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reply(item_id: &str, status: u8, reason: &str) -> Vec<u8> {
        WorkResult { item_id: item_id.into(), status, reason: reason.into(), ..Default::default() }.encode()
    }

    #[test]
    fn each_reply_is_charged_to_whom_it_is_due() {
        let fine = |_: &WorkResult| Ok(());
        let good = reply("a.bag/3", 0, "");
        let (o, r) = classify("a.bag/3", Ok(&good), fine);
        assert!(matches!(o, Outcome::Done) && r.is_some_and(|r| r.item_id == "a.bag/3"));
        assert!(matches!(classify("a.bag/3", Err("timed out"), fine), (Outcome::Unanswered(w), None) if w == "timed out"));
        assert!(matches!(classify("a.bag/3", Ok(&good[..good.len() - 1]), fine), (Outcome::Malformed(_), None)));
        let other = reply("a.bag/4", 0, "");
        assert!(matches!(classify("a.bag/3", Ok(&other), fine), (Outcome::Refused(w), None) if w.contains("a.bag/4 instead of a.bag/3")));
        let mismatch = reply("a.bag/3", STATUS_ERROR, &format!("{IDENTITY_MISMATCH}: other pixels"));
        assert!(matches!(classify("a.bag/3", Ok(&mismatch), fine), (Outcome::NotThisBuild(_), None)));
        let failed = reply("a.bag/3", STATUS_ERROR, "a.bag frame 3: the image does not decode");
        assert!(matches!(classify("a.bag/3", Ok(&failed), fine), (Outcome::Refused(w), None) if w.contains("does not decode")));
        // A result the frame's checks refuse (a wrong pair id, say) is malformed, not done.
        let (o, r) = classify("a.bag/3", Ok(&good), |_| Err("pair id is not the SPEC's".into()));
        assert!(matches!(o, Outcome::Malformed(w) if w.contains("SPEC")) && r.is_none());
    }

    #[test]
    fn the_bank_comes_before_the_calibration_and_both_before_the_pairs() {
        let mut config = Config::default();
        assert_eq!(passes(&config), [Pass::Pairs]);
        config.build.calibrate_per_bag = true;
        assert_eq!(passes(&config), [Pass::Calibration, Pass::Pairs]);
        let bank: toml::Table = toml::from_str("[bank]\nsource = \"dataset\"\n").unwrap();
        config.worker = bank;
        assert_eq!(passes(&config), [Pass::Bank, Pass::Calibration, Pass::Pairs]);
        // A folder or a video bank is no pass of the build.
        config.worker = toml::from_str("[bank]\nsource = \"folder\"\npath = \"/b\"\n").unwrap();
        config.build.calibrate_per_bag = false;
        assert_eq!(passes(&config), [Pass::Pairs]);
    }

    #[test]
    fn the_policy_is_the_configuration_s_and_the_grace_never_outlasts_the_ceiling() {
        let mut config = Config::default();
        config.build.heartbeat_timeout_secs = 12.5;
        config.build.item_ceiling_secs = 30.0;
        config.build.stop_grace_secs = 45.0;
        let p = policy(&config, 3);
        assert_eq!((p.heartbeat_timeout, p.item_ceiling, p.stop_grace), (Duration::from_millis(12_500), Duration::from_secs(30), Duration::from_secs(30)));
        assert_eq!((p.local_slots, p.max_attempts, p.max_worker_deaths), (3, config.build.max_attempts, config.build.max_worker_deaths));
        config.build.stop_grace_secs = 5.0;
        assert_eq!(policy(&config, 0).stop_grace, Duration::from_secs(5));
    }

    #[test]
    fn a_build_with_a_failed_frame_keeps_the_journal_of_the_others() {
        let ok = BuildCounts { funnel: dataset_schema::work::Funnel { frames: 10, ..Default::default() }, ..Default::default() };
        let mut counts: BTreeMap<String, BuildCounts> = [("a.bag".to_owned(), ok.clone()), ("b.bag".to_owned(), ok)].into();
        assert_eq!(clean_up(&counts), CleanUp::RemoveAll);
        counts.get_mut("b.bag").unwrap().funnel.failed_frames = 1;
        assert_eq!((clean_up(&counts), failed_frames(&counts)), (CleanUp::RemoveFailed, 1));
    }

    #[test]
    fn the_build_record_has_every_key_and_the_optional_ones_only_when_there() {
        let identity = serde_json::json!({"build": {"seed": 7}});
        let record = |bank: Option<String>, calibration: Option<String>| BuildRecord {
            job: "salsa",
            seed: 7,
            worker_config_json: "{}".into(),
            bank_manifest: bank,
            identity: &identity,
            worker_identity: "abc",
            scheduling: serde_json::json!({"lost": []}),
            calibration,
        };
        let m = record(None, None).metadata();
        assert_eq!(
            m.keys().map(String::as_str).collect::<Vec<_>>(),
            ["identity", "job", "scheduling", "seed", "tool_version", "worker_config", "worker_identity"]
        );
        assert_eq!((m["seed"].as_str(), m["identity"].as_str()), ("7", r#"{"build":{"seed":7}}"#));
        let m = record(Some("[[cutout]]".into()), Some(r#"{"a.bag":{"applied":true}}"#.into())).metadata();
        assert_eq!((m["bank_manifest"].as_str(), m["calibration"].as_str()), ("[[cutout]]", r#"{"a.bag":{"applied":true}}"#));
    }
}
