//! What `python -m salsa_workers.detectability` found, shown by `salsa report --classifier
//! FILE`: whether a classifier tells each edit's boundary band from the recording's (held-out
//! ROC AUC per pair kind and object category), and the pairs it found easiest, for review.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{report_err, PairRef, Report};
use crate::dataset::Dataset;
use crate::error::SalsaResult;

/// The classifier's result as the detectability module writes it (`--json`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Classifier {
    /// Pairs it looked at, and of those the ones scored (held out from fitting).
    pub pairs: u64,
    pub held_out_pairs: u64,
    /// The cross-validation's folds of frames (none in results from before it: one split).
    #[serde(default)]
    pub folds: Option<u64>,
    /// Held-out ROC AUC per pair kind, per `object/<category>` and for `all`; none where a
    /// group has no held-out pair. 0.5: nothing it sees tells the edits from the recording.
    pub auc: BTreeMap<String, Option<f64>>,
    /// Each AUC's 90% interval over resampled frames (5th and 95th percentiles); empty in
    /// results from before it.
    #[serde(default)]
    pub auc_interval: BTreeMap<String, Option<[f64; 2]>>,
    /// Held-out edited scenes by how surely it scores them edited, most sure first.
    pub easiest: Vec<ScoredPair>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ScoredPair {
    pub pair_id: String,
    pub kind: String,
    pub category: Option<String>,
    pub score: f64,
}

/// How many of its easiest pairs the report shows side by side.
pub const SHOWN: usize = 8;

/// Adds the classifier's result in `file` to the report of `dataset`: its figures, and its
/// easiest pairs to the pairs shown for review. An error names the file, or the pair id that
/// is not in the dataset (a result of another dataset).
pub fn add(report: &mut Report, dataset: &Path, file: &Path) -> SalsaResult<()> {
    let bad = |what: String| report_err(dataset, format!("--classifier {}: {what}", file.display()));
    let text = std::fs::read_to_string(file).map_err(|e| bad(e.to_string()))?;
    let c: Classifier = serde_json::from_str(&text).map_err(|e| bad(format!("not a detectability result: {e}")))?;
    let ds = Dataset::open(dataset)?;
    let mut shown = Vec::new();
    for p in c.easiest.iter().take(SHOWN) {
        let at = ds.pair_position(&p.pair_id).ok_or_else(|| bad(format!("pair {} is not in this dataset (a result of another?)", p.pair_id)))?;
        let rec = &ds.pairs()[at].record;
        shown.push(PairRef {
            pair_id: p.pair_id.clone(),
            bag: rec.bag.clone(),
            frame_index: rec.frame_index,
            kind: p.kind.clone(),
            label: p.category.clone().unwrap_or_else(|| p.kind.clone()),
            value: p.score,
        });
    }
    if !shown.is_empty() {
        report.worst.insert("easiest for the edit classifier".to_owned(), shown);
    }
    report.classifier = Some(c);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_result_from_before_the_cross_validation_still_reads() {
        let old: Classifier = serde_json::from_str(r#"{"pairs": 174, "held_out_pairs": 55, "auc": {"object": 0.98, "all": null}, "easiest": []}"#).unwrap();
        assert_eq!((old.folds, old.auc_interval.len(), old.auc["all"]), (None, 0, None));
        let new: Classifier = serde_json::from_str(
            r#"{"pairs": 174, "held_out_pairs": 174, "folds": 5, "auc": {"object": 0.974}, "auc_interval": {"object": [0.942, 0.994]}, "easiest": []}"#,
        )
        .unwrap();
        assert_eq!((new.folds, new.auc_interval["object"]), (Some(5), Some([0.942, 0.994])));
    }
}
