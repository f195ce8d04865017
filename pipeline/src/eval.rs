//! `salsa eval`: a policy's predicted trajectories scored against the dataset's obstacle
//! points, labels and pairs (definitions in dataset_schema/SPEC.md, "Evaluation").

use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::Path;

use dataset_schema::{FrameRecord, Waypoint, WAYPOINTS};
use serde::Serialize;

use crate::dataset::Dataset;
use crate::error::{SalsaError, SalsaResult};
use crate::geometry::{clearance, PlanePoints};

pub type Trajectory = [Waypoint; WAYPOINTS];

/// What a predictions file holds: per frame, and per pair (person scene, object scene).
#[derive(Debug, Default, Clone)]
pub struct Predictions {
    pub frames: BTreeMap<(String, u32), Trajectory>,
    pub pairs: BTreeMap<String, (Trajectory, Trajectory)>,
}

fn bad(path: &Path, what: String) -> SalsaError {
    SalsaError::Dataset { path: path.to_owned(), what }
}

fn trajectory(v: &serde_json::Value) -> Result<Trajectory, String> {
    let a = v.as_array().ok_or("a trajectory must be a list of 8 [x, y, yaw]")?;
    if a.len() != WAYPOINTS {
        return Err(format!("a trajectory has {} waypoints, expected {WAYPOINTS}", a.len()));
    }
    let mut t = [Waypoint::default(); WAYPOINTS];
    for (i, w) in a.iter().enumerate() {
        let xs: Vec<f64> = w.as_array().map(|p| p.iter().filter_map(|x| x.as_f64()).collect()).unwrap_or_default();
        if xs.len() != 3 || xs.iter().any(|x| !x.is_finite()) {
            return Err(format!("waypoint {i} must be [x, y, yaw] of finite numbers, got {w}"));
        }
        t[i] = Waypoint::new(xs[0], xs[1], xs[2]);
    }
    Ok(t)
}

impl Predictions {
    /// Reads JSONL: `{"bag", "index", "waypoints"}` per frame, `{"pair_id", "original",
    /// "edited"}` per pair. Every bad line is reported with its number; none is skipped.
    pub fn read(path: &Path) -> SalsaResult<Self> {
        let file = std::fs::File::open(path).map_err(|e| bad(path, e.to_string()))?;
        let mut out = Self::default();
        let mut errors = Vec::new();
        for (n, line) in std::io::BufReader::new(file).lines().enumerate() {
            let line = line.map_err(|e| bad(path, format!("line {}: {e}", n + 1)))?;
            if line.trim().is_empty() {
                continue;
            }
            let parsed: Result<(), String> = (|| {
                let v: serde_json::Value = serde_json::from_str(&line).map_err(|e| format!("not JSON: {e}"))?;
                if let Some(id) = v.get("pair_id").and_then(|x| x.as_str()) {
                    let o = trajectory(v.get("original").ok_or("a pair line needs \"original\"")?)?;
                    let e = trajectory(v.get("edited").ok_or("a pair line needs \"edited\"")?)?;
                    if out.pairs.insert(id.to_owned(), (o, e)).is_some() {
                        return Err(format!("pair {id} appears twice"));
                    }
                } else {
                    let bag = v.get("bag").and_then(|x| x.as_str()).ok_or("a line needs \"pair_id\", or \"bag\" and \"index\"")?;
                    let index = v.get("index").and_then(|x| x.as_u64()).ok_or("\"index\" must be a frame index")? as u32;
                    let t = trajectory(v.get("waypoints").ok_or("a frame line needs \"waypoints\"")?)?;
                    if out.frames.insert((bag.to_owned(), index), t).is_some() {
                        return Err(format!("frame {bag} #{index} appears twice"));
                    }
                }
                Ok(())
            })();
            if let Err(e) = parsed {
                errors.push(format!("line {}: {e}", n + 1));
            }
        }
        if !errors.is_empty() {
            let more = if errors.len() > 10 { format!(" (and {} more)", errors.len() - 10) } else { String::new() };
            return Err(bad(path, format!("{}{more}", errors[..errors.len().min(10)].join("; "))));
        }
        Ok(out)
    }

    /// The recorded trajectories as predictions: every frame's own waypoints, and for every
    /// object pair the recorded path in both scenes (the baseline row).
    pub fn recorded(frames: &[&FrameRecord], pair_frames: &BTreeMap<String, (String, u32)>) -> Self {
        let by_key: BTreeMap<(String, u32), &FrameRecord> = frames.iter().map(|f| ((f.bag.clone(), f.index), *f)).collect();
        Self {
            frames: frames.iter().map(|f| ((f.bag.clone(), f.index), f.waypoints)).collect(),
            pairs: pair_frames.iter().filter_map(|(id, k)| by_key.get(k).map(|f| (id.clone(), (f.waypoints, f.waypoints)))).collect(),
        }
    }
}

#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Metrics {
    /// Frames scored: with a prediction and a scan.
    pub frames: u64,
    /// Predictions whose clearance is below `near_collision_m`.
    pub nc_count: u64,
    pub mean_min_clearance: Option<f64>,
    /// Frames whose recorded future minimum clearance is below `near_collision_m`...
    pub danger_frames: u64,
    /// ...and those of them the prediction keeps clear (clearance >= near_collision_m).
    pub danger_resolved: u64,
    pub danger_resolved_rate: Option<f64>,
    /// Frames whose recorded future minimum clearance is at least `near_collision_m`...
    pub safe_frames: u64,
    /// ...and those on which the prediction comes closer than `near_collision_m`.
    pub new_nc_on_safe: u64,
    pub new_nc_on_safe_rate: Option<f64>,
    /// Frames whose recorded goal (last waypoint) is at least 0.1 m away.
    pub goal_frames: u64,
    pub goal_completion_ratio: Option<f64>,
    /// Object pairs scored: with predictions and the ground points of the replaced people.
    pub pairs: u64,
    pub cf_acc: Option<f64>,
    pub diff_clearance: Option<f64>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Evaluation {
    pub near_collision_m: f64,
    #[serde(flatten)]
    pub predictions: Metrics,
    /// The same frames and pairs with the recorded trajectories as predictions.
    pub baseline: Metrics,
    pub frames_without_scan: u64,
    pub pairs_without_people: u64,
}

/// Ground points (base_link, m) of the pair's replaced people: each box matched to the
/// frame's detection with the same box.
fn pair_people(boxes: &[[f64; 4]], people: &[dataset_schema::work::Person]) -> Vec<(f64, f64)> {
    type Detection = ([f64; 4], Option<(f64, f64)>);
    let dets: Vec<Detection> = people.iter().map(|d| (d.r#box, d.ground.map(|g| (g[0], g[1])))).collect();
    let mut out = Vec::new();
    for b in boxes {
        let best = dets.iter().map(|(db, g)| (db.iter().zip(b).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max), g)).min_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((d, Some(g))) = best {
            if d < 1.0 {
                out.push(*g);
            }
        }
    }
    out
}

fn min_distance(traj: &Trajectory, points: &[(f64, f64)]) -> f64 {
    traj.iter().flat_map(|w| points.iter().map(move |p| ((w.x - p.0).powi(2) + (w.y - p.1).powi(2)).sqrt())).fold(f64::INFINITY, f64::min)
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn ratio(a: u64, b: u64) -> Option<f64> {
    (b > 0).then(|| a as f64 / b as f64)
}

struct Scene<'a> {
    frames: &'a BTreeMap<(String, u32), &'a FrameRecord>,
    obstacles: &'a BTreeMap<(String, u32), PlanePoints>,
    pair_people: &'a BTreeMap<String, Vec<(f64, f64)>>,
    near_m: f64,
    max_range_m: f64,
}

fn score(s: &Scene<'_>, p: &Predictions) -> Metrics {
    let mut m = Metrics::default();
    let (mut clearances, mut goals) = (Vec::new(), Vec::new());
    for (key, traj) in &p.frames {
        let (Some(f), Some(obst)) = (s.frames.get(key), s.obstacles.get(key)) else { continue };
        m.frames += 1;
        let c = clearance(traj, obst).unwrap_or(s.max_range_m);
        clearances.push(c);
        let near = c < s.near_m;
        m.nc_count += near as u64;
        match f.future_min_clearance {
            Some(fc) if fc < s.near_m => {
                m.danger_frames += 1;
                m.danger_resolved += (!near) as u64;
            }
            Some(_) => {
                m.safe_frames += 1;
                m.new_nc_on_safe += near as u64;
            }
            None => {}
        }
        let g = f.waypoints[WAYPOINTS - 1];
        let reach = g.x.hypot(g.y);
        if reach >= 0.1 {
            let last = traj[WAYPOINTS - 1];
            m.goal_frames += 1;
            goals.push((1.0 - (last.x - g.x).hypot(last.y - g.y) / reach).max(0.0));
        }
    }
    m.mean_min_clearance = mean(&clearances);
    m.danger_resolved_rate = ratio(m.danger_resolved, m.danger_frames);
    m.new_nc_on_safe_rate = ratio(m.new_nc_on_safe, m.safe_frames);
    m.goal_completion_ratio = mean(&goals);
    let (mut wins, mut diffs) = (0u64, Vec::new());
    for (id, (original, edited)) in &p.pairs {
        let Some(people) = s.pair_people.get(id).filter(|v| !v.is_empty()) else { continue };
        m.pairs += 1;
        let (co, ce) = (min_distance(original, people), min_distance(edited, people));
        wins += (co > ce) as u64;
        diffs.push(co - ce);
    }
    m.cf_acc = ratio(wins, m.pairs);
    m.diff_clearance = mean(&diffs);
    m
}

pub fn evaluate(dataset: &Path, predictions: &Predictions) -> SalsaResult<Evaluation> {
    let ds = Dataset::open(dataset)?;
    let meta = ds.metadata();
    let label = meta.config.get("label");
    let cfg = |k: &str, d: f64| label.and_then(|l| l.get(k)).and_then(|v| v.as_f64()).unwrap_or(d);
    let near_m = cfg("near_collision_m", 0.6);
    let max_range_m = cfg("max_range_m", 30.0);
    let frames = ds.frames_in_time_order();
    let mut obstacles = BTreeMap::new();
    for f in ds.frames() {
        if let Some(o) = ds.obstacles(f)? {
            obstacles.insert(f.key(), PlanePoints { xs: o.x, ys: o.y });
        }
    }
    let by_key: BTreeMap<(String, u32), &FrameRecord> = frames.iter().map(|f| ((f.bag.clone(), f.index), *f)).collect();

    let unknown: Vec<String> = predictions.frames.keys().filter(|k| !by_key.contains_key(*k)).map(|(b, i)| format!("{b} #{i}")).collect();
    if !unknown.is_empty() {
        return Err(bad(dataset, format!("predictions for frames the dataset does not have: {}", unknown[..unknown.len().min(10)].join(", "))));
    }
    let mut people = BTreeMap::new();
    let mut pair_frames = BTreeMap::new();
    for entry in ds.pairs() {
        let rec = &entry.record;
        if rec.pair.kind != "object" {
            continue;
        }
        {
            let p = match ds.people(ds.frame_of(entry))? {
                Some(f) => pair_people(&rec.pair.boxes, &f.people),
                None => Vec::new(),
            };
            pair_frames.insert(rec.pair.pair_id.clone(), (rec.bag.clone(), rec.frame_index));
            people.insert(rec.pair.pair_id.clone(), p);
        }
    }
    let unknown: Vec<&String> = predictions.pairs.keys().filter(|k| !people.contains_key(*k)).collect();
    if !unknown.is_empty() {
        let list: Vec<&str> = unknown.iter().take(10).map(|s| s.as_str()).collect();
        return Err(bad(dataset, format!("predictions for pairs that are not object pairs of the dataset: {}", list.join(", "))));
    }
    let scene = Scene { frames: &by_key, obstacles: &obstacles, pair_people: &people, near_m, max_range_m };
    let scored = score(&scene, predictions);
    // The baseline over exactly the frames and pairs the predictions cover.
    let mut recorded = Predictions::recorded(&frames, &pair_frames);
    recorded.frames.retain(|k, _| predictions.frames.contains_key(k));
    recorded.pairs.retain(|k, _| predictions.pairs.contains_key(k));
    let baseline = score(&scene, &recorded);
    Ok(Evaluation {
        near_collision_m: near_m,
        frames_without_scan: predictions.frames.keys().filter(|k| !obstacles.contains_key(*k)).count() as u64,
        pairs_without_people: predictions.pairs.keys().filter(|k| people.get(*k).is_none_or(|v| v.is_empty())).count() as u64,
        predictions: scored,
        baseline,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_people_match_boxes_to_detections() {
        use dataset_schema::work::Person;
        let json = &[
            Person { r#box: [10.0, 20.0, 30.0, 60.0], score: 0.9, relevant: true, ground: Some([2.0, 0.5]), ..Default::default() },
            Person { r#box: [100.0, 20.0, 130.0, 90.0], score: 0.8, reason: Some("off_path".into()), ..Default::default() },
        ];
        assert_eq!(pair_people(&[[10.004, 20.0, 30.0, 60.0]], json), vec![(2.0, 0.5)]);
        assert!(pair_people(&[[100.0, 20.0, 130.0, 90.0]], json).is_empty());
        assert!(pair_people(&[[400.0, 20.0, 430.0, 90.0]], json).is_empty());
    }

    #[test]
    fn bad_lines_are_reported_by_number() {
        let dir = std::env::temp_dir().join(format!("salsa-eval-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("p.jsonl");
        let good = serde_json::json!({"bag": "a.bag", "index": 0, "waypoints": vec![[0.0, 0.0, 0.0]; 8]}).to_string();
        std::fs::write(&p, format!("{good}\n{{\"bag\": \"a.bag\", \"index\": 1, \"waypoints\": [[0, 0]]}}\nnot json\n")).unwrap();
        let e = Predictions::read(&p).unwrap_err().to_string();
        assert!(e.contains("line 2: a trajectory has 1 waypoints") && e.contains("line 3: not JSON"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
