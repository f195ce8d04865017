//! A build's per-bag calibration (`build/calibration.rs`): the first pass's frames, and the
//! fit made from the people it journaled, given to the build's items only where enough
//! people were used. The people are placed by a projection written out here, not salsa's.

// Helpers of a test crate unwrap like its tests (clippy.toml allows it in #[test] only).
#![allow(clippy::unwrap_used)]

mod common;

use common::{dataset, BAG};
use dataset_schema::work::Person;
use dataset_schema::work::{CameraModel, WorkResult, STATUS_PAIRS};
use dataset_schema::Dataset;
use salsa::build::calibration::{calibrate_bags, select_frames};
use salsa::build::items::Frames;
use salsa::build::journal::Journal;
use salsa::config::Config;

const PITCH: f64 = 0.05; // rad, down: the camera as it really is; the profile says level
const HEIGHT: f64 = 0.52; // m above base_link; the profile says 0.45

/// Pixel of a ground point (base_link, m) through `cam` pitched by `pitch` at `z`:
/// body = Ry(pitch)^T (p - c), u = cx - fx y/x, v = cy - fy z/x.
fn pixel(cam: &CameraModel, pitch: f64, z: f64, g: [f64; 2]) -> [f64; 2] {
    let d = [g[0] - cam.mount_xyz[0], g[1] - cam.mount_xyz[1], -cam.base_height_m - z];
    let (sp, cp) = pitch.sin_cos();
    let body = [cp * d[0] - sp * d[2], d[1], sp * d[0] + cp * d[2]];
    [cam.cx - cam.fx * body[1] / body[0], cam.cy - cam.fy * body[2] / body[0]]
}

/// Five LiDAR-placed people of one frame, their feet where the real camera sees them.
fn people(cam: &CameraModel, frame: u32) -> Vec<Person> {
    (0..5)
        .map(|k| {
            let g = [3.0 + 1.3 * k as f64 + 0.2 * frame as f64, -1.5 + 0.7 * k as f64];
            let [u, v] = pixel(cam, PITCH, HEIGHT, g);
            Person {
                r#box: [u - 20.0, v - 120.0, u + 20.0, v],
                score: 0.9,
                relevant: true,
                ground: Some(g),
                ground_source: Some("lidar".into()),
                contact_px: Some([u, v]),
                ..Default::default()
            }
        })
        .collect()
}

fn first_pass(name: &str, config: &Config) -> (Frames, Journal, Frames) {
    let dir = dataset(name, 6, (1280, 720), None);
    let mut first = Frames::open(Dataset::open(&dir).unwrap(), config).unwrap();
    select_frames(&mut first, 3);
    let journal = Journal::open_dir(&dir.join("first-pass")).unwrap();
    for it in &first.items {
        let r = WorkResult { item_id: it.item_id(), status: STATUS_PAIRS, people: people(it.camera(), it.index), ..Default::default() };
        journal.put(&it.bag, it.index, 1, &r).unwrap();
    }
    let build = Frames::open(Dataset::open(&dir).unwrap(), config).unwrap();
    (first, journal, build)
}

#[test]
fn the_first_pass_takes_frames_evenly_spread_over_each_bag() {
    let dir = dataset("calibration-select", 10, (640, 360), None);
    let kept = |per_bag| {
        let mut frames = Frames::open(Dataset::open(&dir).unwrap(), &Config::default()).unwrap();
        select_frames(&mut frames, per_bag);
        frames.items.iter().map(|it| it.index).collect::<Vec<_>>()
    };
    assert_eq!(kept(3), [0, 4, 7]);
    assert_eq!(kept(1), [0]);
    assert_eq!(kept(0), Vec::<u32>::new());
    assert_eq!(kept(25), (0..10).collect::<Vec<_>>());
}

#[test]
fn enough_people_give_the_bag_s_items_the_fitted_camera() {
    let config = Config::from_toml("[build]\ncalibrate_per_bag = true\ncalibration_min_people = 10\n").unwrap();
    let (first, journal, mut build) = first_pass("calibration-applied", &config);
    let before = build.items[0].camera().clone();
    assert_eq!((before.mount_source.as_str(), before.mount_rpy[1], before.mount_xyz[2]), ("profile", 0.0, 0.45));
    let found = calibrate_bags(&first, &journal, &config, &mut build).unwrap();
    let c = &found[BAG];
    assert_eq!((c.people, c.used, c.applied), (15, 15, true), "{c:?}");
    assert!((c.pitch_rad.unwrap() - PITCH).abs() < 1e-4 && (c.mount_z_m.unwrap() - HEIGHT).abs() < 1e-3, "{c:?}");
    assert!(c.rms_px.unwrap() < 0.05 && c.profile_rms_px.unwrap() > 5.0, "{c:?}");
    // Every item of the bag, not only the first pass's, carries the fit.
    assert_eq!(build.items.len(), 6);
    for it in &build.items {
        let cam = it.camera();
        assert_eq!(cam.mount_source, "fitted");
        assert!((cam.mount_rpy[1] - PITCH).abs() < 1e-4 && (cam.mount_xyz[2] - HEIGHT).abs() < 1e-3, "{cam:?}");
        // Too few people to fit the focal length: it stays the profile's.
        assert_eq!((cam.fx, cam.intrinsics_source.as_str()), (before.fx, "profile"));
    }
}

#[test]
fn too_few_people_leave_the_profile_s_camera() {
    let config = Config::from_toml("[build]\ncalibrate_per_bag = true\ncalibration_min_people = 20\n").unwrap();
    let (first, journal, mut build) = first_pass("calibration-too-few", &config);
    let before: Vec<CameraModel> = build.items.iter().map(|it| it.camera().clone()).collect();
    let found = calibrate_bags(&first, &journal, &config, &mut build).unwrap();
    let c = &found[BAG];
    // The fit is made and recorded, but not given to the items.
    assert_eq!((c.people, c.applied), (15, false), "{c:?}");
    assert!(c.pitch_rad.is_some());
    assert_eq!(build.items.iter().map(|it| it.camera().clone()).collect::<Vec<_>>(), before);
}
