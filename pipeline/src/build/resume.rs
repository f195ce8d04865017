//! When a build carries on from an earlier run, and when it starts over (SPEC.md, "Builds").
//! `frames.mcap` is reused when it was labelled from the same bags with the same label and
//! robot settings; journaled results count only under the same build identity: the fully
//! resolved settings that decide the results, the tool's version and the workers' identity
//! (`python -m salsa_workers.identity`: their effective configuration, package versions and
//! the digests of their files, prompts and Python source).
//!
//! Nothing here deletes results because something could not be read: an unreadable dataset,
//! journal or identity record is an error that names the file. Results are discarded only by
//! `salsa build --restart` or a changed identity, and then the caller says what changed.

use std::path::{Path, PathBuf};

use dataset_schema::dataset::{Dataset, FRAMES_FILE, PAIRS_FILE};

use crate::config::Config;
use crate::error::{SalsaError, SalsaResult};

/// The build's folder of journal, inputs and logs.
pub fn build_dir(dataset: &Path) -> PathBuf {
    dataset.join(".build")
}

/// The file that records the identity of the results journaled in `.build/`.
pub fn identity_file(dataset: &Path) -> PathBuf {
    build_dir(dataset).join("identity.json")
}

/// What `frames.mcap` is to this build.
#[derive(Debug, Clone, PartialEq)]
pub enum FramesState {
    /// Labelled from these bags with these settings, complete.
    UpToDate,
    /// No `frames.mcap` yet.
    Missing,
    /// Labelled from other bags or settings, or partial: what differs.
    Stale(Vec<String>),
}

fn unreadable(path: &Path, e: impl std::fmt::Display) -> SalsaError {
    SalsaError::Dataset {
        path: path.to_owned(),
        what: format!("cannot read it to resume the build: {e}; nothing was removed (fix or move the file, or `salsa build --restart` to start over)"),
    }
}

/// Whether `frames.mcap` is complete and labelled from these bags (names and sizes) with
/// these label and robot settings. A dataset that is there but cannot be read is an error,
/// not a reason to start over.
pub fn frames_state(dataset: &Path, bags: &[PathBuf], config: &Config) -> SalsaResult<FramesState> {
    let frames = dataset.join(FRAMES_FILE);
    if !frames.exists() {
        return Ok(FramesState::Missing);
    }
    let (meta, _) = Dataset::metadata_of(dataset).map_err(|e| unreadable(&frames, e))?;
    let mut changes = Vec::new();
    if meta.status != "complete" {
        changes.push(format!("frames.mcap is {}, not complete", meta.status));
    }
    let want = serde_json::json!({"label": config.label, "robot": config.robot});
    let have = serde_json::json!({"label": meta.config.get("label"), "robot": meta.config.get("robot")});
    changes.extend(differences(&have, &want, ""));
    let given = bag_sizes(bags)?;
    let mut labelled: Vec<(String, u64)> = meta.bags.iter().map(|b| (b.name.clone(), b.size)).collect();
    labelled.sort();
    if given != labelled {
        changes.push(format!("bags: {labelled:?} labelled, {given:?} given"));
    }
    Ok(if changes.is_empty() { FramesState::UpToDate } else { FramesState::Stale(changes) })
}

/// The bags' names and sizes, sorted by name.
pub fn bag_sizes(bags: &[PathBuf]) -> SalsaResult<Vec<(String, u64)>> {
    let mut out = Vec::with_capacity(bags.len());
    for b in bags {
        let size = std::fs::metadata(b).map_err(|e| SalsaError::Io { bag: b.clone(), source: e })?.len();
        out.push((b.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(), size));
    }
    out.sort();
    Ok(out)
}

/// The build identity: everything besides the frames that decides the results, with every
/// default filled in (SPEC.md, "Builds"). `workers` is the workers' identity record.
pub fn identity(config: &Config, bags: &[(String, u64)], workers: &serde_json::Value) -> serde_json::Value {
    let b = &config.build;
    let mut build = serde_json::json!({"seed": b.seed, "pair_format": b.pair_format, "calibrate_per_bag": b.calibrate_per_bag});
    if b.calibrate_per_bag {
        build["calibration_frames"] = serde_json::json!(b.calibration_frames);
        build["calibration_min_people"] = serde_json::json!(b.calibration_min_people);
    }
    let bags: Vec<serde_json::Value> = bags.iter().map(|(name, size)| serde_json::json!({"name": name, "size": size})).collect();
    serde_json::json!({"bags": bags, "label": config.label, "robot": config.robot, "build": build, "tool_version": crate::TOOL_VERSION, "workers": workers})
}

/// The workers' identity record and its digest, as `salsa_workers.identity` computes them.
#[derive(Debug, Clone, PartialEq)]
pub struct WorkerIdentity {
    pub record: serde_json::Value,
    pub digest: String,
    /// The workers' configuration with every default filled in, paths as given.
    pub effective: serde_json::Value,
}

/// The identity of workers of this worker configuration, computed by `python` (the local
/// workers' interpreter: what it has installed is what they would use). Loads no model.
pub fn worker_identity(python: &Path, worker: &toml::Table) -> SalsaResult<WorkerIdentity> {
    use std::io::Write;
    let fail = |what: String| SalsaError::WorkerIdentity { python: python.to_owned(), what };
    let text = toml::to_string(worker).map_err(|e| fail(format!("the [worker] table does not serialize: {e}")))?;
    let mut child = std::process::Command::new(python)
        .args(["-m", "salsa_workers.identity", "--config", "-"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| fail(format!("cannot start it: {e} (set SALSA_PYTHON or [build] python, or run scripts/setup.sh)")))?;
    child.stdin.take().ok_or_else(|| fail("no standard input".into()))?.write_all(text.as_bytes()).map_err(|e| fail(e.to_string()))?;
    let out = child.wait_with_output().map_err(|e| fail(e.to_string()))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = err.lines().rev().take(6).collect();
        let mut what = format!("{}: {}", out.status, tail.into_iter().rev().collect::<Vec<_>>().join("\n"));
        if err.contains("No module named") {
            what.push_str("\nThe workers run this Python: run `bash scripts/setup.sh` to install salsa_workers into the project's .venv, or point SALSA_PYTHON or [build] python at a Python that has it");
        }
        return Err(fail(what));
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).map_err(|e| fail(format!("its output is not JSON: {e}")))?;
    let digest = v.get("digest").and_then(|d| d.as_str()).ok_or_else(|| fail("its output has no digest".into()))?.to_owned();
    let record = v.get("identity").cloned().ok_or_else(|| fail("its output has no identity".into()))?;
    let effective = v.get("effective").cloned().unwrap_or(serde_json::Value::Null);
    Ok(WorkerIdentity { record, digest, effective })
}

/// The keys (dotted) whose values differ from `old` to `new`, each with both values.
pub fn differences(old: &serde_json::Value, new: &serde_json::Value, at: &str) -> Vec<String> {
    use serde_json::Value;
    match (old, new) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            keys.into_iter()
                .flat_map(|k| {
                    let key = if at.is_empty() { k.clone() } else { format!("{at}.{k}") };
                    differences(a.get(k).unwrap_or(&Value::Null), b.get(k).unwrap_or(&Value::Null), &key)
                })
                .collect()
        }
        _ if old == new => Vec::new(),
        _ => vec![format!("{}: {old} -> {new}", if at.is_empty() { "(the record)" } else { at })],
    }
}

/// Whether `pairs.mcap` is a complete build of this identity.
pub fn pairs_up_to_date(dataset: &Path, identity: &serde_json::Value) -> SalsaResult<bool> {
    if !dataset.join(PAIRS_FILE).exists() {
        return Ok(false);
    }
    let (_, build) = Dataset::metadata_of(dataset).map_err(|e| unreadable(&dataset.join(PAIRS_FILE), e))?;
    let Some(m) = build else { return Ok(false) };
    let stored = m.get("identity").and_then(|s| serde_json::from_str::<serde_json::Value>(s).ok());
    Ok(m.get("status").map(String::as_str) == Some("complete") && stored.as_ref() == Some(identity))
}

fn remove(path: &Path, dir: bool) -> SalsaResult<()> {
    let r = if dir { std::fs::remove_dir_all(path) } else { std::fs::remove_file(path) };
    match r {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(SalsaError::Dataset { path: path.to_owned(), what: format!("cannot remove it: {e}") }),
        _ => Ok(()),
    }
}

/// Throws away the pairs and the journal: they belong to other frames or another identity.
/// Only `--restart` and a changed identity (which the caller reports) come here.
pub fn start_over(dataset: &Path) -> SalsaResult<()> {
    remove(&build_dir(dataset), true)?;
    remove(&dataset.join(PAIRS_FILE), false)
}

/// What became of the journal.
#[derive(Debug, Clone, PartialEq)]
pub enum Resumed {
    /// No journal was there.
    Fresh,
    /// The journal is of this identity: its results count.
    Kept,
    /// Thrown away: `--restart`, or what changed in the identity.
    StartedOver(Vec<String>),
}

/// Keeps the journal of an earlier run of the same identity, or (with `restart`, or when
/// the identity changed) starts over; then records the identity for the next run.
pub fn keep_or_start_over(dataset: &Path, identity: &serde_json::Value, restart: bool) -> SalsaResult<Resumed> {
    let file = identity_file(dataset);
    let results = build_dir(dataset).join("results");
    let outcome = if restart {
        start_over(dataset)?;
        Resumed::StartedOver(vec!["--restart".into()])
    } else {
        match std::fs::read_to_string(&file) {
            Ok(text) => {
                let stored: serde_json::Value = serde_json::from_str(&text).map_err(|e| unreadable(&file, e))?;
                let changes = differences(&stored, identity, "");
                if changes.is_empty() {
                    Resumed::Kept
                } else {
                    start_over(dataset)?;
                    Resumed::StartedOver(changes)
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                if build_dir(dataset).join("inputs.json").exists() {
                    // A journal of a salsa before build identities: its tool version differs.
                    start_over(dataset)?;
                    Resumed::StartedOver(vec!["the journal is from an earlier salsa (it has inputs.json, no identity.json)".into()])
                } else if std::fs::read_dir(&results).is_ok_and(|mut d| d.next().is_some()) {
                    return Err(SalsaError::Dataset {
                        path: results,
                        what: format!(
                            "journaled results without {}: cannot tell which configuration made them; nothing was removed (`salsa build --restart` starts over)",
                            file.display()
                        ),
                    });
                } else {
                    Resumed::Fresh
                }
            }
            Err(e) => return Err(unreadable(&file, e)),
        }
    };
    let io = |e: std::io::Error| SalsaError::Dataset { path: file.clone(), what: format!("cannot write it: {e}") };
    std::fs::create_dir_all(build_dir(dataset)).map_err(io)?;
    let tmp = file.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(identity).map_err(|e| unreadable(&file, e))?).map_err(io)?;
    std::fs::rename(&tmp, &file).map_err(io)?;
    Ok(outcome)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        super::super::scratch_dir(&format!("resume-{name}"))
    }

    fn record(grow: f64) -> serde_json::Value {
        identity(
            &Config::default(),
            &[("a.bag".into(), 10)],
            &serde_json::json!({"config": {"editor": {"removal_grow": grow}}, "packages": {"numpy": "2.2.6"}}),
        )
    }

    fn journal_one(dataset: &Path) -> PathBuf {
        let results = build_dir(dataset).join("results");
        std::fs::create_dir_all(&results).unwrap();
        let entry = results.join("a.bag.0000001.result");
        std::fs::write(&entry, b"result").unwrap();
        entry
    }

    #[test]
    fn the_same_identity_keeps_the_journal_and_a_changed_default_says_what_changed() {
        let dir = scratch("same");
        assert_eq!(keep_or_start_over(dir.as_path(), &record(0.05), false).unwrap(), Resumed::Fresh);
        let entry = journal_one(dir.as_path());
        assert_eq!(keep_or_start_over(dir.as_path(), &record(0.05), false).unwrap(), Resumed::Kept);
        assert!(entry.exists());
        let got = keep_or_start_over(dir.as_path(), &record(0.1), false).unwrap();
        assert_eq!(got, Resumed::StartedOver(vec!["workers.config.editor.removal_grow: 0.05 -> 0.1".into()]));
        assert!(!entry.exists());
        // The new identity is the one recorded now.
        journal_one(dir.as_path());
        assert_eq!(keep_or_start_over(dir.as_path(), &record(0.1), false).unwrap(), Resumed::Kept);
        assert_eq!(keep_or_start_over(dir.as_path(), &record(0.1), true).unwrap(), Resumed::StartedOver(vec!["--restart".into()]));
    }

    #[test]
    fn an_unreadable_identity_record_or_one_missing_beside_results_deletes_nothing() {
        let dir = scratch("unreadable");
        let entry = journal_one(dir.as_path());
        let e = keep_or_start_over(dir.as_path(), &record(0.05), false).unwrap_err().to_string();
        assert!(e.contains("without") && e.contains("identity.json") && e.contains("nothing was removed"), "{e}");
        std::fs::write(identity_file(dir.as_path()), "{not json").unwrap();
        let e = keep_or_start_over(dir.as_path(), &record(0.05), false).unwrap_err().to_string();
        assert!(e.contains("identity.json") && e.contains("cannot read it to resume"), "{e}");
        // A folder where the file should be: not NotFound, so an error as well.
        std::fs::remove_file(identity_file(dir.as_path())).unwrap();
        std::fs::create_dir(identity_file(dir.as_path())).unwrap();
        assert!(keep_or_start_over(dir.as_path(), &record(0.05), false).is_err());
        assert!(entry.exists(), "the journaled result is still there");
    }

    #[test]
    fn frames_that_cannot_be_read_are_an_error_not_a_fresh_start() {
        let dir = scratch("frames");
        assert_eq!(frames_state(dir.as_path(), &[], &Config::default()).unwrap(), FramesState::Missing);
        std::fs::write(dir.as_path().join(FRAMES_FILE), b"\x89MCAP0\r\n truncated").unwrap();
        let entry = journal_one(dir.as_path());
        let e = frames_state(dir.as_path(), &[], &Config::default()).unwrap_err().to_string();
        assert!(e.contains("frames.mcap") && e.contains("nothing was removed"), "{e}");
        assert!(entry.exists());
    }

    #[test]
    fn differences_name_nested_keys_added_removed_and_changed() {
        let a = serde_json::json!({"x": {"y": 1, "gone": true}, "same": [1, 2]});
        let b = serde_json::json!({"x": {"y": 2, "new": "v"}, "same": [1, 2]});
        assert_eq!(differences(&a, &b, ""), vec!["x.gone: true -> null", "x.new: null -> \"v\"", "x.y: 1 -> 2"]);
    }
}
