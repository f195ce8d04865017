//! The report's figures as folds over typed rows: each labelled frame (`FrameRecord`), each
//! frame's people (`FramePeople`) and each stored pair (`PairRow`, read once with the
//! measures that need its pixels) is added to a small accumulator whose `add` does no I/O, so
//! each figure's rule can be tested on rows made by hand, and the report holds one row at a
//! time whatever the dataset's size.

use std::cmp::Ordering;
use std::collections::BTreeMap;

use dataset_schema::pairs::FramePeople;
use dataset_schema::work::{Funnel, STATUS_ERROR, STATUS_NO_PEOPLE, STATUS_NO_RELEVANT_PEOPLE, STATUS_PAIRS};
use dataset_schema::FrameRecord;

use super::detectability::Detectability;
use super::{BagRow, JudgeRates, PairRef, LEAK_PSNR_DB, SAMPLES_PER_CATEGORY, WORST_PER_CHECK};

/// The labels' figures: tiers, near-collisions, clearances and oracle choices, per bag too.
#[derive(Debug, Default)]
pub struct LabelFigures {
    pub frames: u64,
    pub tiers: BTreeMap<String, u64>,
    pub per_bag: BTreeMap<String, BagRow>,
    pub near_collisions: u64,
    pub known_clearance: u64,
    pub oracle_hist: Vec<u64>,
    pub clearance: Vec<f64>,
    pub future_clearance: Vec<f64>,
}

impl LabelFigures {
    pub fn new() -> Self {
        let tiers = ["NORMAL", "SLOW_AVOID", "STOP", "unknown"].iter().map(|t| (t.to_string(), 0)).collect();
        Self { tiers, oracle_hist: vec![0; 25], ..Default::default() }
    }

    pub fn add(&mut self, f: &FrameRecord) {
        self.frames += 1;
        let tier = f.tier.map_or("unknown", |t| t.as_str()).to_owned();
        *self.tiers.entry(tier.clone()).or_default() += 1;
        let row = self.per_bag.entry(f.bag.clone()).or_insert_with(|| BagRow { bag: f.bag.clone(), ..Default::default() });
        row.funnel.frames += 1;
        *row.tiers.entry(tier).or_default() += 1;
        if let Some(c) = f.clearance {
            self.known_clearance += 1;
            self.clearance.push(c);
        }
        if f.near_collision == Some(true) {
            self.near_collisions += 1;
            row.near_collisions += 1;
        }
        if let Some(c) = f.future_min_clearance {
            self.future_clearance.push(c);
        }
        if let Some(o) = f.oracle_index {
            let o = o as usize;
            if o >= self.oracle_hist.len() {
                self.oracle_hist.resize(o + 1, 0);
            }
            self.oracle_hist[o] += 1;
        }
    }
}

/// The workers' figures, from each frame's people: the funnel (counted by `Funnel::add_result`,
/// the rule the build's counts use), why frames and pairs were dropped, the detections and
/// their placements, and what each judge said.
#[derive(Debug, Default)]
pub struct PeopleFigures {
    pub funnel: Funnel,
    pub funnel_by_bag: BTreeMap<String, Funnel>,
    pub drops: BTreeMap<String, u64>,
    pub detections: u64,
    pub detections_relevant: u64,
    pub detections_rejected: BTreeMap<String, u64>,
    pub placements: BTreeMap<String, u64>,
    pub judges: BTreeMap<String, JudgeRates>,
    pub judge_disagreements: u64,
    /// Object pairs dropped because a person was still found (`PERSON_STILL_FOUND`).
    pub object_pairs_person_found: u64,
    /// (bag, frame, variant): the independent judges' highest person score on an object pair.
    pub judge_scores: BTreeMap<(String, u32, String), f64>,
}

impl PeopleFigures {
    pub fn add(&mut self, p: &FramePeople) {
        let (made, verified) = (u64::from(p.pairs_made), u64::from(p.pairs_verified));
        self.funnel.add_result(p.status, made, verified);
        self.funnel_by_bag.entry(p.bag.clone()).or_default().add_result(p.status, made, verified);
        match p.status {
            STATUS_PAIRS => {}
            STATUS_NO_RELEVANT_PEOPLE => *self.drops.entry("no_relevant_people".into()).or_default() += 1,
            STATUS_NO_PEOPLE => *self.drops.entry("no_people".into()).or_default() += 1,
            STATUS_ERROR => *self.drops.entry("worker_error".into()).or_default() += 1,
            _ => *self.drops.entry(format!("status_{}", p.status)).or_default() += 1,
        }
        for person in &p.people {
            self.detections += 1;
            if let Some(placement) = &person.placement {
                *self.placements.entry(placement.clone()).or_default() += 1;
            }
            if person.relevant {
                self.detections_relevant += 1;
            } else {
                *self.detections_rejected.entry(person.reason.clone().unwrap_or_else(|| "unknown".into())).or_default() += 1;
            }
        }
        for person in &p.people {
            for v in &person.judged {
                let rates = self.judges.entry(v.judge.clone()).or_insert_with(|| JudgeRates { role: v.role.clone(), ..Default::default() });
                if v.variant.starts_with("object") {
                    rates.object_checked += 1;
                    rates.object_person_gone += u64::from(!v.person);
                    if v.role == "judge" {
                        let best = self.judge_scores.entry((p.bag.clone(), p.frame_index, v.variant.clone())).or_insert(f64::NEG_INFINITY);
                        *best = best.max(v.score);
                    }
                } else if v.variant.starts_with("appearance") {
                    rates.appearance_checked += 1;
                    rates.appearance_person_present += u64::from(v.person);
                }
                // An independent judge against the detector, on the same person of the same pair.
                if v.role == "judge" {
                    let detector = person.judged.iter().find(|d| d.role == "detector" && d.variant == v.variant);
                    self.judge_disagreements += u64::from(detector.is_some_and(|d| d.person != v.person));
                }
            }
        }
        for d in &p.dropped {
            if d.variant.starts_with("object") && dataset_schema::definitions::PERSON_STILL_FOUND.contains(&d.reason.as_str()) {
                self.object_pairs_person_found += 1;
            }
            *self.drops.entry(d.reason.clone()).or_default() += 1;
        }
    }
}

/// One stored pair as the report reads it: its record's fields and the measures of its pixels.
#[derive(Debug, Clone, Default)]
pub struct PairRow {
    pub pair_id: String,
    pub bag: String,
    pub frame_index: u32,
    pub variant: String,
    pub kind: String,
    pub category: String,
    pub attributes: Vec<String>,
    pub contrast: String,
    pub saliency_person: f64,
    pub saliency_edited: f64,
    pub psnr_outside_mask: f64,
    pub seam: f64,
    /// The share of the frame that the edit mask covers (None: the mask or the frame did not decode).
    pub mask_share: Option<f64>,
    /// The independent judges' highest person score (object pairs that have one).
    pub judge_score: Option<f64>,
    /// The edit's noise and sharpness against its surroundings (object pairs).
    pub detectability: Option<Detectability>,
}

/// The pairs' figures: counts by kind, category, attribute and contrast; saliency, mask area,
/// PSNR and seam; detectability per category; samples and the candidates for the worst lists.
#[derive(Debug, Default)]
pub struct PairFigures {
    pub kinds: BTreeMap<String, u64>,
    pub categories: BTreeMap<String, u64>,
    pub attributes: BTreeMap<String, u64>,
    pub contrasts: BTreeMap<String, u64>,
    pub saliency_person: Vec<f64>,
    pub saliency_object: Vec<f64>,
    pub mask_area: Vec<f64>,
    pub psnr: Vec<f64>,
    pub leaking: u64,
    pub object_pairs: u64,
    pub seam_by_kind: BTreeMap<String, Vec<f64>>,
    pub seam_by_category: BTreeMap<String, Vec<f64>>,
    pub detectability: BTreeMap<String, (Vec<f64>, Vec<f64>)>,
    pub samples: BTreeMap<String, Vec<PairRef>>,
    pub by_psnr: Worst,
    pub by_seam: Worst,
    pub by_mask: Worst,
    pub by_saliency: Worst,
    pub by_judge: Worst,
}

/// A worst list of the report: the WORST_PER_CHECK pairs first by value (lowest or highest
/// first), equal values by pair id, kept as the pairs come so that the lists hold a few pairs
/// whatever the dataset's size.
#[derive(Debug, Default)]
pub struct Worst {
    highest_first: bool,
    kept: Vec<PairRef>,
}

impl Worst {
    pub fn lowest_first() -> Self {
        Self::default()
    }

    pub fn highest_first() -> Self {
        Self { highest_first: true, kept: Vec::new() }
    }

    fn order(&self, a: &PairRef, b: &PairRef) -> Ordering {
        let by_value = a.value.total_cmp(&b.value);
        if self.highest_first { by_value.reverse() } else { by_value }.then_with(|| a.pair_id.cmp(&b.pair_id))
    }

    pub fn offer(&mut self, r: PairRef) {
        if self.kept.len() == WORST_PER_CHECK && self.kept.last().is_some_and(|last| self.order(&r, last) != Ordering::Less) {
            return;
        }
        let at = self.kept.partition_point(|k| self.order(k, &r) == Ordering::Less);
        self.kept.insert(at, r);
        self.kept.truncate(WORST_PER_CHECK);
    }

    pub fn is_empty(&self) -> bool {
        self.kept.is_empty()
    }

    pub fn into_pairs(self) -> Vec<PairRef> {
        self.kept
    }
}

impl PairFigures {
    pub fn new(categories: &[&str]) -> Self {
        Self {
            categories: categories.iter().map(|c| (c.to_string(), 0)).collect(),
            by_psnr: Worst::lowest_first(),
            by_seam: Worst::highest_first(),
            by_mask: Worst::highest_first(),
            by_saliency: Worst::lowest_first(),
            by_judge: Worst::highest_first(),
            ..Default::default()
        }
    }

    pub fn add(&mut self, p: &PairRow) {
        *self.kinds.entry(p.kind.clone()).or_default() += 1;
        let r = |label: String, value: f64| PairRef {
            pair_id: p.pair_id.clone(),
            bag: p.bag.clone(),
            frame_index: p.frame_index,
            kind: p.kind.clone(),
            label,
            value,
        };
        match p.kind.as_str() {
            "object" => {
                *self.categories.entry(p.category.clone()).or_default() += 1;
                self.saliency_person.push(p.saliency_person);
                self.saliency_object.push(p.saliency_edited);
                self.object_pairs += 1;
                let s = self.samples.entry(p.category.clone()).or_default();
                if s.len() < SAMPLES_PER_CATEGORY {
                    s.push(r(p.category.clone(), p.saliency_edited));
                }
                self.by_saliency.offer(r(format!("{}: object saliency", p.category), p.saliency_edited));
                if let Some(score) = p.judge_score {
                    self.by_judge.offer(r(format!("{}: independent judge's person score", p.category), score));
                }
                if let Some(d) = &p.detectability {
                    let (noise, sharpness) = self.detectability.entry(p.category.clone()).or_default();
                    noise.extend(d.noise_ratio);
                    sharpness.extend(d.sharpness_ratio);
                }
            }
            "appearance" => {
                for a in &p.attributes {
                    *self.attributes.entry(a.clone()).or_default() += 1;
                }
            }
            "contrast" => *self.contrasts.entry(p.contrast.clone()).or_default() += 1,
            _ => {}
        }
        self.psnr.push(p.psnr_outside_mask);
        if p.psnr_outside_mask < LEAK_PSNR_DB {
            self.leaking += 1;
        }
        self.by_psnr.offer(r(format!("{}: outside-mask PSNR", p.variant), p.psnr_outside_mask));
        if p.seam.is_finite() && p.seam > 0.0 {
            self.seam_by_kind.entry(p.kind.clone()).or_default().push(p.seam);
            if p.kind == "object" {
                self.seam_by_category.entry(p.category.clone()).or_default().push(p.seam);
            }
            self.by_seam.offer(r(format!("{}: seam", p.variant), p.seam));
        }
        if let Some(m) = p.mask_share {
            self.mask_area.push(m);
            self.by_mask.offer(r(format!("{}: mask area", p.variant), m));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dataset_schema::pairs::DroppedPair;
    use dataset_schema::work::{Person, Verdict};
    use dataset_schema::Tier;

    fn verdict(variant: &str, judge: &str, role: &str, person: bool, score: f64) -> Verdict {
        Verdict { variant: variant.into(), judge: judge.into(), role: role.into(), person, score }
    }

    #[test]
    fn people_give_the_funnel_drops_detections_and_judges() {
        let walker = Person {
            relevant: true,
            placement: Some("lidar".into()),
            judged: vec![
                verdict("object/0", "ssdlite", "detector", false, 0.0),
                verdict("object/0", "blazepose", "judge", true, 0.4),
                verdict("object/1", "ssdlite", "detector", false, 0.0),
                verdict("object/1", "blazepose", "judge", false, 0.1),
                verdict("appearance/pose", "ssdlite", "detector", true, 0.8),
            ],
            ..Default::default()
        };
        let far = Person { relevant: false, reason: Some("area_small".into()), ..Default::default() };
        let dropped = vec![
            DroppedPair { pair_id: "a".into(), variant: "object/0".into(), reason: "person_found_by_judge".into() },
            DroppedPair { pair_id: "b".into(), variant: "contrast/low".into(), reason: "no_person_mask".into() },
        ];
        let frame = FramePeople {
            bag: "a.bag".into(),
            frame_index: 3,
            status: STATUS_PAIRS,
            people: vec![walker, far],
            pairs_made: 14,
            pairs_verified: 12,
            dropped,
            ..Default::default()
        };
        let quiet = FramePeople { bag: "b.bag".into(), status: STATUS_NO_RELEVANT_PEOPLE, people: vec![Person::default()], ..Default::default() };
        let mut f = PeopleFigures::default();
        f.add(&frame);
        f.add(&quiet);
        assert_eq!((f.funnel.frames_with_people, f.funnel.relevant_frames, f.funnel.pairs_generated, f.funnel.pairs_verified), (2, 1, 14, 12));
        assert_eq!((f.funnel_by_bag["a.bag"].relevant_frames, f.funnel_by_bag["b.bag"].relevant_frames), (1, 0));
        let drops: Vec<(&str, u64)> = f.drops.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        assert_eq!(drops, [("no_person_mask", 1), ("no_relevant_people", 1), ("person_found_by_judge", 1)]);
        assert_eq!((f.detections, f.detections_relevant, f.detections_rejected["area_small"], f.detections_rejected["unknown"]), (3, 1, 1, 1));
        assert_eq!(f.placements["lidar"], 1);
        // The judge saw a person where the detector did not on object/0: one disagreement.
        assert_eq!(f.judge_disagreements, 1);
        assert_eq!((f.judges["ssdlite"].object_checked, f.judges["ssdlite"].object_person_gone, f.judges["ssdlite"].appearance_person_present), (2, 2, 1));
        assert_eq!((f.judges["blazepose"].role.as_str(), f.judges["blazepose"].object_person_gone), ("judge", 1));
        assert_eq!(f.judge_scores[&("a.bag".to_owned(), 3, "object/0".to_owned())], 0.4);
        assert_eq!(f.object_pairs_person_found, 1);
    }

    #[test]
    fn pairs_give_counts_measures_and_the_worst_candidates() {
        let object = |id: &str, psnr: f64| PairRow {
            pair_id: id.into(),
            variant: "object/0".into(),
            kind: "object".into(),
            category: "traffic_cone".into(),
            saliency_edited: 12.0,
            psnr_outside_mask: psnr,
            seam: 1.5,
            mask_share: Some(0.02),
            judge_score: Some(0.3),
            ..Default::default()
        };
        let contrast =
            PairRow { pair_id: "c".into(), kind: "contrast".into(), contrast: "low".into(), psnr_outside_mask: 100.0, seam: 0.0, ..Default::default() };
        let mut f = PairFigures::new(&["traffic_cone", "fire_hydrant"]);
        for (k, psnr) in [10.0, 60.0, 70.0, 80.0, 90.0].iter().enumerate() {
            f.add(&object(&format!("o{k}"), *psnr));
        }
        f.add(&contrast);
        assert_eq!((f.kinds["object"], f.kinds["contrast"], f.categories["traffic_cone"], f.categories["fire_hydrant"], f.contrasts["low"]), (5, 1, 5, 0, 1));
        // Below LEAK_PSNR_DB, one pair leaks; the contrast pair has no seam and no mask share.
        assert_eq!((f.leaking, f.object_pairs, f.psnr.len(), f.seam_by_kind["object"].len(), f.mask_area.len()), (1, 5, 6, 5, 5));
        // The lowest PSNRs first, the contrast pair's 100 dB past the list's end.
        let psnr: Vec<(String, f64)> = f.by_psnr.into_pairs().into_iter().map(|r| (r.pair_id, r.value)).collect();
        assert_eq!(psnr, [("o0".to_owned(), 10.0), ("o1".into(), 60.0), ("o2".into(), 70.0), ("o3".into(), 80.0)]);
        assert_eq!(f.samples["traffic_cone"].len(), SAMPLES_PER_CATEGORY);
        assert_eq!(f.seam_by_kind.keys().collect::<Vec<_>>(), ["object"]);
    }

    #[test]
    fn a_worst_list_keeps_what_sorting_every_pair_would_show() {
        let values = [3.0, f64::NAN, 1.0, 7.0, 1.0, -2.0, 7.0, 0.5, f64::INFINITY, 4.0, 1.0];
        let refs: Vec<PairRef> = values
            .iter()
            .enumerate()
            .map(|(k, v)| PairRef { pair_id: format!("p{}", k % 7), bag: String::new(), frame_index: 0, kind: String::new(), label: String::new(), value: *v })
            .collect();
        for highest_first in [false, true] {
            let mut worst = if highest_first { Worst::highest_first() } else { Worst::lowest_first() };
            for r in &refs {
                worst.offer(r.clone());
            }
            let mut all = refs.clone();
            all.sort_by(|a, b| worst.order(a, b));
            all.truncate(WORST_PER_CHECK);
            let key = |v: Vec<PairRef>| v.into_iter().map(|r| (r.pair_id, r.value.to_bits())).collect::<Vec<_>>();
            assert_eq!(key(worst.into_pairs()), key(all), "highest first: {highest_first}");
        }
    }

    #[test]
    fn frames_give_tiers_clearances_and_oracle_choices_per_bag() {
        let mut f = LabelFigures::new();
        f.add(&FrameRecord {
            bag: "a.bag".into(),
            tier: Some(Tier::Stop),
            clearance: Some(0.1),
            near_collision: Some(true),
            oracle_index: Some(30),
            ..Default::default()
        });
        f.add(&FrameRecord { bag: "a.bag".into(), ..Default::default() });
        assert_eq!((f.frames, f.tiers["STOP"], f.tiers["unknown"], f.near_collisions, f.known_clearance), (2, 1, 1, 1, 1));
        assert_eq!((f.oracle_hist.len(), f.oracle_hist[30]), (31, 1));
        let bag = &f.per_bag["a.bag"];
        assert_eq!((bag.funnel.frames, bag.near_collisions, bag.tiers["STOP"]), (2, 1, 1));
    }
}
