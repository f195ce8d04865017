//! A training run of the reference trainer, shown by `salsa report --run RUN`: each loss term
//! per epoch (`RUN/metrics.jsonl`), the held-out metrics that `salsa eval` gives its
//! predictions (`RUN/predictions.jsonl`), and the layer-wise probe (`RUN/probe.json`).

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{report_err, Report};
use crate::error::SalsaResult;
use crate::eval::{evaluate, Evaluation, Predictions};

/// One line of `metrics.jsonl`: the mean of each loss term over one epoch of one stage.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EpochTerms {
    pub stage: u32,
    pub epoch: u32,
    pub terms: BTreeMap<String, f64>,
}

/// Per layer (`input`, `block1`, ...), a linear probe's held-out accuracy at telling person
/// scenes from their object scenes, as `python -m salsa_workers.train.probe --json` writes it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Probe {
    pub pairs: u64,
    pub held_out_pairs: u64,
    #[serde(flatten)]
    pub layers: BTreeMap<String, f64>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TrainingRun {
    pub run: String,
    /// In the order the trainer ran them: stage 1's epochs, then stage 2's.
    pub epochs: Vec<EpochTerms>,
    /// The held-out frames and pairs scored; none when the run wrote no predictions.
    pub held_out: Option<Evaluation>,
    /// The probe of the trained policy and of an untrained one (`trained`, `untrained`).
    pub probe: BTreeMap<String, Probe>,
}

impl TrainingRun {
    /// Each loss term's curve: (position of the epoch in the run, from 1; the term's value).
    pub fn curves(&self) -> BTreeMap<&str, Vec<(f64, f64)>> {
        let mut out: BTreeMap<&str, Vec<(f64, f64)>> = BTreeMap::new();
        for (at, e) in self.epochs.iter().enumerate() {
            for (term, v) in &e.terms {
                out.entry(term.as_str()).or_default().push(((at + 1) as f64, *v));
            }
        }
        out
    }
}

/// The lines of a `metrics.jsonl`; an error names the line and what is wrong with it.
pub fn parse_metrics(text: &str) -> Result<Vec<EpochTerms>, String> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let at = |what: String| format!("line {}: {what}", n + 1);
        let v: BTreeMap<String, serde_json::Value> = serde_json::from_str(line).map_err(|e| at(format!("not a JSON object: {e}")))?;
        let whole =
            |k: &str| v.get(k).and_then(|x| x.as_u64()).and_then(|x| u32::try_from(x).ok()).ok_or_else(|| at(format!("\"{k}\" must be a whole number")));
        let (stage, epoch) = (whole("stage")?, whole("epoch")?);
        let mut terms = BTreeMap::new();
        for (k, x) in v.iter().filter(|(k, _)| *k != "stage" && *k != "epoch") {
            let f = x.as_f64().filter(|f| f.is_finite()).ok_or_else(|| at(format!("term \"{k}\" is {x}, not a finite number")))?;
            terms.insert(k.clone(), f);
        }
        out.push(EpochTerms { stage, epoch, terms });
    }
    Ok(out)
}

/// Reads the run in `run` and adds it to the report of `dataset`. `metrics.jsonl` must be
/// there; `predictions.jsonl` and `probe.json` are shown where the run wrote them. An error
/// names the file.
pub fn add(report: &mut Report, dataset: &Path, run: &Path) -> SalsaResult<()> {
    let metrics = run.join("metrics.jsonl");
    let text = std::fs::read_to_string(&metrics).map_err(|e| report_err(&metrics, format!("--run: {e} (is {} a training run?)", run.display())))?;
    let epochs = parse_metrics(&text).map_err(|e| report_err(&metrics, e))?;
    let predictions = run.join("predictions.jsonl");
    let held_out = if predictions.exists() { Some(evaluate(dataset, &Predictions::read(&predictions)?)?) } else { None };
    let probe_file = run.join("probe.json");
    let probe = if probe_file.exists() {
        let text = std::fs::read_to_string(&probe_file).map_err(|e| report_err(&probe_file, e))?;
        serde_json::from_str(&text).map_err(|e| report_err(&probe_file, format!("not a probe result (trained, untrained): {e}")))?
    } else {
        BTreeMap::new()
    };
    report.run = Some(TrainingRun { run: run.display().to_string(), epochs, held_out, probe });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_lines_become_per_term_curves_in_run_order() {
        let text = concat!(
            r#"{"bc": 0.5, "cf": 0.25, "epoch": 0, "stage": 1, "total": 0.75}"#,
            "\n",
            r#"{"bc": 0.25, "cf": 0.125, "epoch": 1, "stage": 1, "total": 0.375}"#,
            "\n\n",
            r#"{"epoch": 0, "ewc": 0.01, "stage": 2, "stage2": 0.5}"#,
            "\n"
        );
        let epochs = parse_metrics(text).unwrap();
        assert_eq!(epochs.iter().map(|e| (e.stage, e.epoch)).collect::<Vec<_>>(), [(1, 0), (1, 1), (2, 0)]);
        let run = TrainingRun { run: "r".into(), epochs, held_out: None, probe: BTreeMap::new() };
        let curves = run.curves();
        assert_eq!(curves.keys().copied().collect::<Vec<_>>(), ["bc", "cf", "ewc", "stage2", "total"]);
        assert_eq!(curves["bc"], [(1.0, 0.5), (2.0, 0.25)]);
        // Stage 2's terms sit after stage 1's epochs on the same axis.
        assert_eq!(curves["stage2"], [(3.0, 0.5)]);
    }

    #[test]
    fn a_bad_metrics_line_is_named_by_its_number() {
        for (text, says) in [
            ("{\"stage\": 1, \"epoch\": 0, \"bc\": 1}\nnot json\n", "line 2: not a JSON object"),
            ("{\"epoch\": 0, \"bc\": 1}\n", "line 1: \"stage\" must be a whole number"),
            ("{\"stage\": 1, \"epoch\": 0, \"bc\": \"low\"}\n", "line 1: term \"bc\" is \"low\", not a finite number"),
        ] {
            let e = parse_metrics(text).unwrap_err();
            assert!(e.starts_with(says), "{e}");
        }
    }

    #[test]
    fn a_probe_result_keeps_its_counts_apart_from_its_layers() {
        let p: Probe = serde_json::from_str(r#"{"pairs": 28, "held_out_pairs": 14, "input": 0.79, "block1": 0.5}"#).unwrap();
        assert_eq!((p.pairs, p.held_out_pairs), (28, 14));
        assert_eq!(p.layers.keys().collect::<Vec<_>>(), ["block1", "input"]);
    }
}
