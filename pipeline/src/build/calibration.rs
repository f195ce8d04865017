//! The per-bag camera calibration of a build (`[build] calibrate_per_bag`, SPEC.md
//! "Builds"): a first pass sends evenly spaced frames of each bag to the workers for their
//! people only, `salsa calibrate`'s fit is made per bag from the LiDAR-placed ones, and the
//! build's work items carry the fitted camera where enough people were used.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dataset_schema::work::CameraModel;
use serde::Serialize;

use super::items::Frames;
use super::journal::Journal;
use crate::calibrate::{fit, people_matches, FootMatch};
use crate::config::Config;
use crate::error::SalsaResult;

/// The work options of the first pass: the build's, asking for the relevance decisions only
/// and no pairs.
pub fn people_only(options: &serde_json::Value) -> String {
    let mut first = options.clone();
    first["people_only"] = true.into();
    first.to_string()
}

/// The first pass's journal, beside the build's own.
pub fn journal_dir(dataset: &Path) -> PathBuf {
    super::resume::build_dir(dataset).join("calibration")
}

/// Keeps, of each bag, at most `per_bag` frames evenly spread over it (the first included).
pub fn select_frames(frames: &mut Frames, per_bag: usize) {
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for it in &frames.items {
        *counts.entry(it.bag.clone()).or_default() += 1;
    }
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    frames.retain(|it| {
        let n = counts[&it.bag];
        let k = seen.entry(it.bag.clone()).or_default();
        let position = *k;
        *k += 1;
        // Frame `position` is kept when it is the first to reach the next of `per_bag` marks.
        per_bag > 0 && (position * per_bag.min(n)) % n < per_bag.min(n)
    });
}

/// What the first pass found for one bag, as the build's metadata records it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BagCalibration {
    /// LiDAR-placed people found, and used by the fit (the rest were outliers).
    pub people: usize,
    pub used: usize,
    /// Whether the build's items carry the fit (enough people were used).
    pub applied: bool,
    pub pitch_rad: Option<f64>,
    pub roll_rad: Option<f64>,
    pub mount_z_m: Option<f64>,
    pub fx: Option<f64>,
    pub fy: Option<f64>,
    pub rms_px: Option<f64>,
    pub profile_rms_px: Option<f64>,
}

/// Fits each bag's camera to the first pass's journaled people and gives that bag's items
/// the fit when at least `min_people` matches were used. `first` are the first pass's items.
pub fn calibrate_bags(first: &Frames, journal: &Journal, config: &Config, build: &mut Frames) -> SalsaResult<BTreeMap<String, BagCalibration>> {
    // Per bag: the camera its items carry, and the matches of its people.
    let mut matches: BTreeMap<String, (&CameraModel, Vec<FootMatch>)> = BTreeMap::new();
    for it in &first.items {
        let cam = it.camera();
        let (_, entry) = matches.entry(it.bag.clone()).or_insert_with(|| (cam, Vec::new()));
        let Some(e) = journal.get(&it.bag, it.index)? else { continue };
        let found = people_matches(&e.result.people, cam.width, cam.height);
        entry.extend(found);
    }
    let mut out = BTreeMap::new();
    for (bag, (item, m)) in matches {
        let f = fit(item, &m);
        let applied = f.as_ref().is_some_and(|f| f.used >= config.build.calibration_min_people);
        if let (true, Some(f)) = (applied, &f) {
            let mut cam: CameraModel = item.clone();
            if (cam.fx, cam.fy) != (f.fx, f.fy) {
                cam.intrinsics_source = "fitted".into();
            }
            cam.fx = f.fx;
            cam.fy = f.fy;
            cam.mount_source = "fitted".into();
            cam.mount_xyz[2] = f.mount_z_m;
            cam.mount_rpy[0] = f.roll_rad;
            cam.mount_rpy[1] = f.pitch_rad;
            build.set_camera(&bag, &cam);
        }
        out.insert(
            bag,
            BagCalibration {
                people: m.len(),
                used: f.as_ref().map_or(0, |f| f.used),
                applied,
                pitch_rad: f.as_ref().map(|f| f.pitch_rad),
                roll_rad: f.as_ref().map(|f| f.roll_rad),
                mount_z_m: f.as_ref().map(|f| f.mount_z_m),
                fx: f.as_ref().map(|f| f.fx),
                fy: f.as_ref().map(|f| f.fy),
                rms_px: f.as_ref().map(|f| f.rms_px),
                profile_rms_px: f.as_ref().map(|f| f.profile_rms_px),
            },
        );
    }
    Ok(out)
}
