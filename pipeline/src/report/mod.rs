//! `salsa report`: every figure of a dataset's QA report, computed from the dataset alone
//! (`figures`), then drawn as a static HTML page with SVG plots and sample images (`html`).

pub mod classifier;
pub mod detectability;
pub mod figures;
pub mod html;
pub mod run;
pub mod svg;

use std::collections::BTreeMap;
use std::path::Path;

pub use dataset_schema::work::Funnel;
use serde::Serialize;

use figures::{LabelFigures, PairFigures, PairRow, PeopleFigures};

use crate::dataset::Dataset;
use crate::error::{SalsaError, SalsaResult};

/// The seven object categories of the product; a category with no pair is a failed check.
pub use dataset_schema::definitions::OBJECT_CATEGORIES as CATEGORIES;

/// Below this outside-mask PSNR (dB) an edit counts as leaking out of its mask.
pub use dataset_schema::definitions::MIN_PSNR_OUTSIDE_DB as LEAK_PSNR_DB;

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Histogram {
    /// Bin edges, one more than the counts; the last bin also holds everything above.
    pub edges: Vec<f64>,
    pub counts: Vec<u64>,
}

impl Histogram {
    pub fn new(lo: f64, hi: f64, bins: usize, values: impl IntoIterator<Item = f64>) -> Self {
        let width = (hi - lo) / bins as f64;
        let edges = (0..=bins).map(|i| round6(lo + width * i as f64)).collect();
        let mut counts = vec![0u64; bins];
        for v in values {
            if v.is_finite() {
                let b = (((v - lo) / width).floor().max(0.0) as usize).min(bins - 1);
                counts[b] += 1;
            }
        }
        Self { edges, counts }
    }
}

#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct DetectabilityStats {
    pub noise_ratio: Stats,
    pub sharpness_ratio: Stats,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Stats {
    pub n: usize,
    pub mean: Option<f64>,
    pub median: Option<f64>,
    pub min: Option<f64>,
    pub max: Option<f64>,
}

impl Stats {
    pub fn of(values: &[f64]) -> Self {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 };
        Self { n, mean: Some(round6(v.iter().sum::<f64>() / n as f64)), median: Some(round6(median)), min: Some(v[0]), max: Some(v[n - 1]) }
    }
}

fn round6(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct BagRow {
    pub bag: String,
    #[serde(flatten)]
    pub funnel: Funnel,
    pub near_collisions: u64,
    pub tiers: BTreeMap<String, u64>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Check {
    pub name: String,
    pub ok: bool,
    pub detail: String,
}

/// One pair as the report shows it: its id, where it is, and the value that put it there.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct PairRef {
    pub pair_id: String,
    pub bag: String,
    pub frame_index: u32,
    pub kind: String,
    pub label: String,
    pub value: f64,
}

/// Foot rows of the LiDAR-placed people against their LiDAR distance, with the curve the
/// profile's camera predicts and the one `salsa calibrate` fits: a wrong mount shows as
/// points off the profile's curve.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MountPlot {
    pub robot: String,
    /// (distance from the camera m, foot row px)
    pub points: Vec<(f64, f64)>,
    pub profile_curve: Vec<(f64, f64)>,
    pub fitted_curve: Vec<(f64, f64)>,
    pub fit: Option<crate::calibrate::Fit>,
}

/// What the build's scheduling did besides delivering results (SPEC.md, "Builds").
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scheduling {
    /// Items that came back without a result, by cause.
    pub lost: BTreeMap<String, u64>,
    pub slow: u64,
    pub strikes: u64,
    /// Per item that was lost or slow, what happened to it.
    pub items: BTreeMap<String, Vec<String>>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Report {
    pub dataset: String,
    pub format_version: String,
    pub tool_version: String,
    pub built: bool,
    pub build_status: Option<String>,
    /// The last build run's record of lost and slow items (`salsa.build` key `scheduling`).
    pub scheduling: Option<Scheduling>,
    pub funnel: Funnel,
    /// Why frames gave no pairs (`no_people`, `no_relevant_people`, `worker_error`) and why
    /// generated pairs were dropped (their `drop_reason`).
    pub drops: BTreeMap<String, u64>,
    /// Person detections: how many, how many relevant, and the reasons of the others.
    pub detections: u64,
    pub detections_relevant: u64,
    pub detections_rejected: BTreeMap<String, u64>,
    /// Person detections by how their ground contact was placed (`placement`); those whose
    /// placement leaves them `unplaced` are among the rejected.
    pub placements: BTreeMap<String, u64>,
    pub per_bag: Vec<BagRow>,
    pub tiers: BTreeMap<String, u64>,
    pub near_collisions: u64,
    /// Near-collisions over frames whose clearance is known.
    pub near_collision_rate: Option<f64>,
    pub clearance: Stats,
    pub clearance_hist: Histogram,
    pub future_clearance: Stats,
    pub future_clearance_hist: Histogram,
    /// Frames per oracle candidate index (0: the recorded trajectory).
    pub oracle_hist: Vec<u64>,
    pub kinds: BTreeMap<String, u64>,
    pub categories: BTreeMap<String, u64>,
    pub attributes: BTreeMap<String, u64>,
    pub contrasts: BTreeMap<String, u64>,
    /// Saliency (delta E against the surrounding ring) of the person in the original and of
    /// the object in the edited scene, over object pairs.
    pub saliency_person: Stats,
    pub saliency_object: Stats,
    pub saliency_person_hist: Histogram,
    pub saliency_object_hist: Histogram,
    /// Edit mask area as a share of the image, over verified pairs.
    pub mask_area: Stats,
    pub mask_area_hist: Histogram,
    pub psnr_outside_mask: Stats,
    /// Seam measure (gradient along the edit's border over its surroundings'), per pair kind
    /// and per object category, over the pairs that have it (format 2.0).
    pub seam_by_kind: BTreeMap<String, Stats>,
    pub seam_by_category: BTreeMap<String, Stats>,
    /// Per object category: the edit's noise and sharpness inside its mask over a ring around
    /// it (detectability.rs; about 1 when the edit has its surroundings' statistics).
    pub detectability_by_category: BTreeMap<String, DetectabilityStats>,
    /// Pairs whose outside-mask PSNR is below LEAK_PSNR_DB.
    pub leaking_pairs: u64,
    /// Object pairs that passed the outside-mask check: share with the person no longer
    /// detected.
    pub person_gone_rate: Option<f64>,
    pub object_pairs_checked: u64,
    /// Per verification judge (the detector that found the people, and the independent
    /// judge), what it said of every object and appearance pair the workers made.
    pub judges: BTreeMap<String, JudgeRates>,
    /// (pair, person) verdicts on which the detector and an independent judge disagree.
    pub judge_disagreements: u64,
    pub checks: Vec<Check>,
    pub camera_mounts: Vec<MountPlot>,
    pub samples: BTreeMap<String, Vec<PairRef>>,
    pub worst: BTreeMap<String, Vec<PairRef>>,
    /// The edit classifier's result, when `salsa report --classifier` is given one.
    pub classifier: Option<classifier::Classifier>,
    /// A reference-trainer run, when `salsa report --run` is given one.
    pub run: Option<run::TrainingRun>,
}

/// What one judge said in verification (SPEC.md, "Pairs"): over object pairs, how often it
/// found the replaced person gone; over appearance pairs, how often still there.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct JudgeRates {
    /// `detector` (found the people) or `judge` (another model family).
    pub role: String,
    pub object_checked: u64,
    pub object_person_gone: u64,
    pub appearance_checked: u64,
    pub appearance_person_present: u64,
}

/// The share of the frame's pixels that the mask (over the patch, or the whole frame in 1.x)
/// sets.
fn mask_share(png: &[u8], frame: (u32, u32)) -> Option<f64> {
    let img = image::load_from_memory_with_format(png, image::ImageFormat::Png).ok()?.into_luma8();
    let n = (frame.0 as u64 * frame.1 as u64).max(1);
    Some(img.pixels().filter(|p| p.0[0] > 127).count() as f64 / n as f64)
}

pub const SAMPLES_PER_CATEGORY: usize = 4;
pub const WORST_PER_CHECK: usize = 4;

/// Every figure of the report. Reads `frames.mcap` and, when built, `pairs.mcap`.
pub fn figures(dataset: &Path) -> SalsaResult<Report> {
    let ds = Dataset::open(dataset)?;
    let meta = ds.metadata();
    let mut labels = LabelFigures::new();
    for f in ds.frames_in_time_order() {
        labels.add(f);
    }
    let mut workers = PeopleFigures::default();
    let mut stored = PairFigures::new(&CATEGORIES);
    let mut build_status = None;
    let mut scheduling = None;
    if ds.is_built() {
        build_status = ds.build_metadata().and_then(|m| m.get("status").cloned());
        if let Some(text) = ds.build_metadata().and_then(|m| m.get("scheduling")) {
            let s: Scheduling = serde_json::from_str(text).map_err(|e| SalsaError::Dataset {
                path: ds.pairs_path().to_owned(),
                what: format!("the `salsa.build` key `scheduling` is not the scheduling record: {e}"),
            })?;
            scheduling = Some(s);
        }
        for (n, f) in ds.frames().enumerate() {
            // Reading each frame's people record maps the pages around it: let them go.
            ds.release_resident_after(n as u64);
            if let Some(p) = ds.people(f)? {
                workers.add(&p);
            }
        }
        let mut rows = PairRows { ds: &ds, dataset, decoded: None };
        for (n, p) in ds.pairs().iter().enumerate() {
            // Each pair's images are read once: keep the pages read from staying resident.
            ds.release_resident_after(n as u64);
            stored.add(&rows.row(p, &workers.judge_scores)?);
        }
    }
    let mut funnel = Funnel { frames: labels.frames, ..Default::default() };
    funnel.add(&workers.funnel);
    let mut bags = std::mem::take(&mut labels.per_bag);
    for (bag, f) in &workers.funnel_by_bag {
        bags.entry(bag.clone()).or_insert_with(|| BagRow { bag: bag.clone(), ..Default::default() }).funnel.add(f);
    }
    let tiers = labels.tiers;
    let near = labels.near_collisions;
    let known_clearance = labels.known_clearance;
    let oracle_hist = labels.oracle_hist;
    let (clear, future) = (labels.clearance, labels.future_clearance);
    let PeopleFigures { drops, detections, detections_relevant, detections_rejected, placements, judges, judge_disagreements, .. } = workers;
    let object_still = workers.object_pairs_person_found;
    let PairFigures {
        kinds,
        categories,
        attributes,
        contrasts,
        saliency_person: sal_person,
        saliency_object: sal_object,
        mask_area: masks,
        psnr,
        leaking,
        object_pairs: object_gone,
        seam_by_kind: seam_kind,
        seam_by_category: seam_category,
        detectability,
        samples,
        by_psnr,
        by_seam,
        by_mask,
        by_saliency,
        by_judge,
    } = stored;

    let object_checked = object_gone + object_still;
    let person_gone_rate = (object_checked > 0).then(|| round6(object_gone as f64 / object_checked as f64));
    let mut worst = BTreeMap::new();
    worst.insert("lowest outside-mask PSNR".to_owned(), by_psnr.into_pairs());
    worst.insert("largest edit masks".to_owned(), by_mask.into_pairs());
    if !by_seam.is_empty() {
        worst.insert("most visible seams".to_owned(), by_seam.into_pairs());
    }
    worst.insert("least salient objects".to_owned(), by_saliency.into_pairs());
    if !by_judge.is_empty() {
        worst.insert("most person-like to the independent judge".to_owned(), by_judge.into_pairs());
    }

    let built = ds.is_built();
    let mut checks = Vec::new();
    let mut check = |name: &str, ok: bool, detail: String| checks.push(Check { name: name.into(), ok, detail });
    check("frames labelled", funnel.frames > 0, format!("{} frames", funnel.frames));
    check("dataset complete", meta.status == "complete", format!("frames.mcap status {}; {} failed bags", meta.status, meta.failed_bags.len()));
    check("labels known", tiers["unknown"] < funnel.frames.max(1), format!("{} of {} frames have no tier", tiers["unknown"], funnel.frames));
    if built {
        check("build complete", build_status.as_deref() == Some("complete"), format!("pairs.mcap status {}", build_status.as_deref().unwrap_or("missing")));
        check(
            "no worker errors",
            !drops.contains_key("worker_error"),
            format!("{} frames failed in the workers", drops.get("worker_error").copied().unwrap_or(0)),
        );
        for c in CATEGORIES {
            let n = categories.get(c).copied().unwrap_or(0);
            check(&format!("category {c} has pairs"), n > 0, format!("{n} object pairs"));
        }
        check(
            "edits stay inside their masks",
            leaking == 0,
            format!(
                "{leaking} pairs with outside-mask PSNR below {LEAK_PSNR_DB} dB (min {})",
                Stats::of(&psnr).min.map_or("-".into(), |v| format!("{v:.1} dB"))
            ),
        );
        let share = if funnel.pairs_generated > 0 { funnel.pairs_verified as f64 / funnel.pairs_generated as f64 } else { 0.0 };
        check("most generated pairs verify", share >= 0.5, format!("{} of {} ({:.0}%)", funnel.pairs_verified, funnel.pairs_generated, 100.0 * share));
        check(
            "persons are gone from object scenes",
            person_gone_rate.is_none_or(|r| r >= 0.9),
            format!("person-gone rate {}", person_gone_rate.map_or("-".into(), |r| format!("{:.1}%", 100.0 * r))),
        );
    } else {
        check("pairs built", false, "no pairs.mcap: run `salsa build`".into());
    }
    // Failed checks first, each group in its order above.
    checks.sort_by_key(|c| c.ok);

    let camera_mounts = if built { mount_plots(&ds)? } else { Vec::new() };
    let mut per_bag: Vec<BagRow> = bags.into_values().collect();
    per_bag.sort_by(|a, b| a.bag.cmp(&b.bag));
    Ok(Report {
        dataset: dataset.display().to_string(),
        format_version: meta.format_version.clone(),
        tool_version: meta.tool_version.clone(),
        built,
        build_status,
        scheduling,
        funnel,
        drops,
        detections,
        detections_relevant,
        detections_rejected,
        placements,
        per_bag,
        tiers,
        near_collisions: near,
        near_collision_rate: (known_clearance > 0).then(|| round6(near as f64 / known_clearance as f64)),
        clearance: Stats::of(&clear),
        clearance_hist: Histogram::new(0.0, 5.0, 20, clear.iter().copied()),
        future_clearance: Stats::of(&future),
        future_clearance_hist: Histogram::new(0.0, 5.0, 20, future.iter().copied()),
        oracle_hist,
        kinds,
        categories,
        attributes,
        contrasts,
        saliency_person: Stats::of(&sal_person),
        saliency_object: Stats::of(&sal_object),
        saliency_person_hist: Histogram::new(0.0, 100.0, 20, sal_person.iter().copied()),
        saliency_object_hist: Histogram::new(0.0, 100.0, 20, sal_object.iter().copied()),
        mask_area: Stats::of(&masks),
        mask_area_hist: Histogram::new(0.0, 0.2, 20, masks.iter().copied()),
        psnr_outside_mask: Stats::of(&psnr),
        seam_by_kind: seam_kind.iter().map(|(k, v)| (k.clone(), Stats::of(v))).collect(),
        seam_by_category: seam_category.iter().map(|(k, v)| (k.clone(), Stats::of(v))).collect(),
        detectability_by_category: detectability
            .iter()
            .map(|(k, (n, s))| (k.clone(), DetectabilityStats { noise_ratio: Stats::of(n), sharpness_ratio: Stats::of(s) }))
            .collect(),
        leaking_pairs: leaking,
        person_gone_rate,
        object_pairs_checked: object_checked,
        judges,
        judge_disagreements,
        checks,
        samples,
        worst,
        camera_mounts,
        classifier: None,
        run: None,
    })
}

/// Reads each stored pair as a `PairRow`: its record, its mask's share of the frame, and for an
/// object pair its edit's detectability, from its frame's image (decoded once for the frame's
/// pairs, which come together) with the patch pasted.
struct PairRows<'a> {
    ds: &'a Dataset,
    dataset: &'a Path,
    /// The last frame decoded, for its other object pairs.
    decoded: Option<((String, u32), image::RgbImage)>,
}

impl PairRows<'_> {
    fn row(&mut self, p: &dataset_schema::reader::PairEntry, judge_scores: &BTreeMap<(String, u32, String), f64>) -> SalsaResult<PairRow> {
        let (ds, dataset) = (self.ds, self.dataset);
        let rec = &p.record;
        let pair = &rec.pair;
        let mut detectability = None;
        if pair.kind == "object" {
            let key = (rec.bag.clone(), rec.frame_index);
            if self.decoded.as_ref().is_none_or(|(k, _)| *k != key) {
                let what = format!("frame {} #{}", rec.bag, rec.frame_index);
                let image =
                    crate::export::decode_image(ds.image(ds.frame_of(p))?.1, &what).map_err(|what| SalsaError::Dataset { path: dataset.to_owned(), what })?;
                self.decoded = Some((key, image.0.into_rgb8()));
            }
            let original = &self.decoded.as_ref().expect("decoded just above").1;
            let (patch, mask) = ds.pair_images(p)?;
            let pixels = crate::export::rebuild_pair(original, pair.patch, patch, mask, &format!("pair {}", pair.pair_id))
                .map_err(|what| SalsaError::Dataset { path: dataset.to_owned(), what })?;
            detectability = detectability::measure(&pixels.edited, &pixels.mask);
        }
        let frame = crate::export::image_size(ds.image(ds.frame_of(p))?.1, "the frame's image").ok();
        let mask = ds.pair_images(p)?.1;
        let mask_share = frame.and_then(|size| mask_share(mask, size));
        Ok(PairRow {
            pair_id: pair.pair_id.clone(),
            bag: rec.bag.clone(),
            frame_index: rec.frame_index,
            variant: pair.variant.clone(),
            kind: pair.kind.clone(),
            category: pair.category.clone(),
            attributes: pair.attributes.clone(),
            contrast: pair.contrast.clone(),
            saliency_person: pair.saliency_person,
            saliency_edited: pair.saliency_edited,
            psnr_outside_mask: pair.psnr_outside_mask,
            seam: pair.seam,
            mask_share,
            judge_score: (pair.kind == "object").then(|| judge_scores.get(&(rec.bag.clone(), rec.frame_index, pair.variant.clone())).copied()).flatten(),
            detectability,
        })
    }
}

fn mount_plots(ds: &Dataset) -> SalsaResult<Vec<MountPlot>> {
    // The profiles the dataset was built with, as its metadata records them.
    // Drawn with the default profiles instead, the plot would show another robot's camera.
    let config: crate::config::Config = serde_json::from_value(ds.metadata().config.clone())
        .map_err(|e| report_err(ds.frames_path(), format!("the metadata's config, which gives the robot profiles of the mount plot, is unreadable: {e}")))?;
    let mut out = Vec::new();
    for (robot, matches) in crate::calibrate::lidar_matches(ds, &config)? {
        let Some(p) = config.profile(&robot) else { continue };
        let camera = p.camera_model("config", "config");
        let fit = crate::calibrate::fit(&camera, &matches);
        let (mx, my) = (camera.mount_xyz[0], camera.mount_xyz[1]);
        let points = matches.iter().map(|m| (round6((m.ground[0] - mx).hypot(m.ground[1] - my)), m.v)).collect();
        let curve = |f: Option<&crate::calibrate::Fit>| -> Vec<(f64, f64)> {
            (4..=40)
                .filter_map(|k| {
                    let d = k as f64 * 0.25;
                    crate::calibrate::foot_row(&camera, f, d).map(|v| (d, round6(v)))
                })
                .collect()
        };
        out.push(MountPlot { robot, points, profile_curve: curve(None), fitted_curve: fit.as_ref().map(|f| curve(Some(f))).unwrap_or_default(), fit });
    }
    Ok(out)
}

pub(crate) fn report_err(path: &Path, what: impl std::fmt::Display) -> SalsaError {
    SalsaError::Dataset { path: path.to_owned(), what: what.to_string() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_bins_and_overflow() {
        let h = Histogram::new(0.0, 1.0, 4, [0.0, 0.24, 0.25, 0.99, 7.0, -1.0, f64::NAN]);
        assert_eq!(h.edges, vec![0.0, 0.25, 0.5, 0.75, 1.0]);
        assert_eq!(h.counts, vec![3, 1, 0, 2]);
    }

    #[test]
    fn stats_median_of_even_and_empty() {
        let s = Stats::of(&[4.0, 1.0, 3.0, 2.0]);
        assert_eq!((s.n, s.mean, s.median, s.min, s.max), (4, Some(2.5), Some(2.5), Some(1.0), Some(4.0)));
        assert_eq!(Stats::of(&[]), Stats::default());
    }
}
