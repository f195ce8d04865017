//! Every constant of the semantics, with the defaults of `dataset_schema/SPEC.md`, and the
//! robot profiles. A TOML file given with `--config` overrides any of them.

use serde::{Deserialize, Serialize};

use crate::error::{SalsaError, SalsaResult};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LabelConfig {
    /// Frames (and waypoints) per second.
    pub rate_hz: f64,
    /// A scan further than this from the frame's time counts as none.
    pub scan_tolerance_ms: f64,
    /// Points kept between these heights above the ground plane.
    pub min_height_m: f64,
    pub max_height_m: f64,
    /// Points kept within this horizontal range of base_link; also the clearance reported
    /// for a scan that keeps no point at all.
    pub max_range_m: f64,
    pub near_collision_m: f64,
    /// `future_min_clearance` looks at this many following frames.
    pub future_frames: usize,
    pub stop_m: f64,
    pub slow_avoid_m: f64,
    /// Rotated oracle candidates, spread over -90..+90 degrees.
    pub oracle_candidates: usize,
    /// SLOW_AVOID targets are the oracle scaled by this in x and y.
    pub slow_avoid_scale: f64,
    pub normal_weight: f64,
    /// Weight of SLOW_AVOID and STOP frames (5 to 10).
    pub danger_weight: f64,
    /// The frame's obstacle points are stored within this range of the robot (the range at
    /// which the workers place people with them)...
    pub obstacle_radius_m: f64,
    /// ...thinned to one point per cell of this size (0: all points).
    pub obstacle_grid_m: f64,
}

impl Default for LabelConfig {
    fn default() -> Self {
        Self {
            rate_hz: 3.0,
            scan_tolerance_ms: 100.0,
            min_height_m: 0.05,
            max_height_m: 2.0,
            max_range_m: 30.0,
            near_collision_m: 0.6,
            future_frames: 3,
            stop_m: 0.15,
            slow_avoid_m: 0.3,
            oracle_candidates: 24,
            slow_avoid_scale: 0.3,
            normal_weight: 1.0,
            danger_weight: 5.0,
            obstacle_radius_m: 20.0,
            obstacle_grid_m: 0.02,
        }
    }
}

impl LabelConfig {
    pub fn frame_period_ns(&self) -> i64 {
        (1e9 / self.rate_hz).round() as i64
    }
    /// Offset of waypoint i (1-based) from the frame's time.
    pub fn waypoint_offset_ns(&self, i: usize) -> i64 {
        (i as f64 * 1e9 / self.rate_hz).round() as i64
    }
    pub fn scan_tolerance_ns(&self) -> i64 {
        (self.scan_tolerance_ms * 1e6).round() as i64
    }
}

/// A pose of a sensor on the robot: translation (m) and roll, pitch, yaw (rad), in base_link.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mount {
    pub xyz: [f64; 3],
    #[serde(default)]
    pub rpy: [f64; 3],
}

impl Mount {
    /// The mount as a transform, its rotation the quaternion of `rotation()`'s matrix: the one
    /// implementation of a mount's roll, pitch and yaw (`work::mount_rotation`).
    pub fn rigid(&self) -> crate::geometry::Rigid3 {
        crate::geometry::Rigid3 { rotation: crate::geometry::Quat::from_matrix(self.rotation()), translation: self.xyz }
    }

    /// Sensor body -> base_link rotation (ZYX: yaw, then pitch, then roll), as a matrix.
    pub fn rotation(&self) -> [[f64; 3]; 3] {
        dataset_schema::work::mount_rotation(self.rpy)
    }
}

/// A robot profile's camera as `robots.toml` writes it: intrinsics in pixels, mount of the
/// camera body (x forward, y left, z up; the optical axis along x) in base_link. Work items
/// carry it as the declared `salsa_msgs/CameraModel` (`RobotProfile::camera_model`, the one
/// conversion), with the robot's base height and where each part came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraProfile {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub mount: Mount,
}

/// The robot's footprint in base_link (m); LiDAR returns inside it are the robot itself.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Footprint {
    pub x_min: f64,
    pub x_max: f64,
    pub y_min: f64,
    pub y_max: f64,
}

impl Footprint {
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.x_min && x <= self.x_max && y >= self.y_min && y <= self.y_max
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotProfile {
    pub name: String,
    /// Tried in order; the first present in the bag is used.
    pub camera_topics: Vec<String>,
    pub odometry_topics: Vec<String>,
    pub lidar_topics: Vec<String>,
    pub base_frame: String,
    /// base_link -> LiDAR, used when the bag's tf does not give it.
    pub lidar_mount: Mount,
    /// Height of base_link above the ground plane (m).
    pub base_height_m: f64,
    pub footprint: Footprint,
    pub camera: CameraProfile,
}

impl RobotProfile {
    /// Its camera as a work item carries it, the intrinsics and the mount from the given
    /// sources (`definitions.rs`, `INTRINSICS_SOURCES` and `MOUNT_SOURCES`).
    pub fn camera_model(&self, intrinsics_source: &str, mount_source: &str) -> dataset_schema::work::CameraModel {
        let c = &self.camera;
        dataset_schema::work::CameraModel {
            width: c.width,
            height: c.height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            mount_xyz: c.mount.xyz,
            mount_rpy: c.mount.rpy,
            base_height_m: self.base_height_m,
            intrinsics_source: intrinsics_source.into(),
            mount_source: mount_source.into(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Robots {
    pub jackal: RobotProfile,
    pub spot: RobotProfile,
}

impl Robots {
    pub fn profile(&self, name: &str) -> Option<&RobotProfile> {
        match name {
            "jackal" => Some(&self.jackal),
            "spot" => Some(&self.spot),
            _ => None,
        }
    }
}

impl Default for Robots {
    /// The profiles of `dataset_schema/robots.toml`, shared with the Python workers.
    fn default() -> Self {
        toml::from_str(dataset_schema::ROBOT_PROFILES_TOML).expect("dataset_schema/robots.toml is a valid [jackal] and [spot] profile")
    }
}

/// How `salsa build` runs its workers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BuildConfig {
    /// Dataset seed: every random choice of the pairs derives from it.
    pub seed: u64,
    /// Key space `salsa/<job>/...` of the work protocol.
    pub job: String,
    /// Zenoh endpoints the orchestrator listens on; empty: a free loopback port.
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (a zenohd router).
    pub connect: Vec<String>,
    /// Zenoh mode of the orchestrator's session: peer, or client of a router.
    pub mode: String,
    /// A zenoh JSON5 configuration file (TLS, authentication); empty: none.
    pub zenoh_config: String,
    /// An in-flight item is lost when its worker has not heartbeated for this long
    /// (SPEC.md, "Builds": workers beat every `HEARTBEAT_SECS` while they live).
    pub heartbeat_timeout_secs: f64,
    /// The hard limit of one work item, heartbeats or not.
    pub item_ceiling_secs: f64,
    /// An item in flight this long, its worker still heartbeating, is reported as slow.
    pub slow_item_secs: f64,
    pub max_in_flight: usize,
    /// The frame's own faults (malformed results, error replies about it, the ceiling)
    /// before it is given up.
    pub max_attempts: u32,
    /// Workers that died or stopped heartbeating while this frame was their item in
    /// progress, before it is given up.
    pub max_worker_deaths: u32,
    pub max_restarts: u32,
    /// Consecutive lost or malformed items that bench a worker...
    pub strikes_to_bench: u32,
    /// ...for this long, doubling with each further strike up to `bench_max_secs`.
    pub bench_secs: f64,
    pub bench_max_secs: f64,
    /// How often the orchestrator looks at its local workers and the clock.
    pub tick_ms: u64,
    /// After Ctrl-C, in-flight items may finish for at most this long (and the ceiling).
    pub stop_grace_secs: f64,
    /// While no worker is ready, say so this often.
    pub wait_notice_secs: f64,
    /// Python interpreter of the local workers; empty: $SALSA_PYTHON, else the project's .venv.
    pub python: String,
    /// Fit each bag's camera mount in a first pass over `calibration_frames` of its frames
    /// (`salsa calibrate`'s fit of their LiDAR-placed people), and send the build's items with
    /// it where the fit used at least `calibration_min_people` people.
    pub calibrate_per_bag: bool,
    pub calibration_frames: usize,
    pub calibration_min_people: usize,
    /// The format of `pairs.mcap`: the current (`FORMAT_VERSION`), edits stored as patches, or "1.1", each edited
    /// image whole (for readers of 1.x, and to compare the two).
    pub pair_format: String,
    /// Each work item carries up to `nearby_frames` other frames of its bag, at most
    /// `nearby_seconds` from it, whose pixels may show what a person hides (SPEC.md, "Work
    /// protocol"); 0 frames: none, every removal is an image fill.
    pub nearby_frames: usize,
    pub nearby_seconds: f64,
}

impl BuildConfig {
    /// Whether the workers return, and `pairs.mcap` stores, each edited image whole (1.1).
    pub fn whole_frame_patches(&self) -> bool {
        self.pair_format == "1.1"
    }
}

impl Default for BuildConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            job: "salsa".into(),
            listen: vec![],
            connect: vec![],
            mode: "peer".into(),
            zenoh_config: String::new(),
            heartbeat_timeout_secs: 20.0,
            item_ceiling_secs: 3600.0,
            slow_item_secs: 120.0,
            max_in_flight: 2,
            max_attempts: 3,
            max_worker_deaths: 3,
            max_restarts: 3,
            strikes_to_bench: 2,
            bench_secs: 5.0,
            bench_max_secs: 60.0,
            tick_ms: 500,
            stop_grace_secs: 30.0,
            wait_notice_secs: 30.0,
            python: String::new(),
            calibrate_per_bag: false,
            calibration_frames: 100,
            calibration_min_people: 10,
            pair_format: dataset_schema::FORMAT_VERSION.into(),
            nearby_frames: 4,
            nearby_seconds: 2.0,
        }
    }
}

/// How `salsa serve` bounds its work: a streaming answer (more than one reply) runs on one of
/// `threads` threads, at most `queue` wait for one, and a query beyond that gets an error
/// reply saying the server is busy; `limit` of a filter defaults to `default_limit` and may
/// not exceed `max_limit`, nor may a wildcard match more.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServeConfig {
    /// 0: four per core (an answer mostly waits for zenoh to send it).
    pub threads: usize,
    pub queue: usize,
    pub default_limit: usize,
    pub max_limit: usize,
}

impl Default for ServeConfig {
    fn default() -> Self {
        Self { threads: 0, queue: 64, default_limit: 1000, max_limit: 10_000 }
    }
}

impl ServeConfig {
    pub fn threads(&self) -> usize {
        if self.threads > 0 {
            self.threads
        } else {
            4 * std::thread::available_parallelism().map_or(2, |n| n.get())
        }
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub label: LabelConfig,
    pub robot: Robots,
    pub build: BuildConfig,
    pub serve: ServeConfig,
    /// The workers' own configuration ([worker.detector], [worker.segmenter], ...), passed
    /// to them as their --config file.
    pub worker: toml::Table,
}

impl Config {
    /// The defaults with the file's values merged over them, key by key: a file may set one
    /// field of one robot profile and leave the rest.
    pub fn from_toml(text: &str) -> SalsaResult<Self> {
        let user: toml::Table = toml::from_str(text).map_err(|e| SalsaError::Config(e.to_string()))?;
        let mut base = toml::Table::try_from(Config::default()).map_err(|e| SalsaError::Config(e.to_string()))?;
        merge(&mut base, user);
        let c: Config = toml::Value::Table(base).try_into().map_err(|e: toml::de::Error| SalsaError::Config(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    pub fn validate(&self) -> SalsaResult<()> {
        let l = &self.label;
        let err = |s: String| Err(SalsaError::Config(s));
        if !(l.rate_hz > 0.0 && l.rate_hz.is_finite()) {
            return err(format!("label.rate_hz = {} must be positive", l.rate_hz));
        }
        if !(5.0..=10.0).contains(&l.danger_weight) {
            return err(format!("label.danger_weight = {} must be between 5 and 10", l.danger_weight));
        }
        if l.oracle_candidates < 2 {
            return err(format!("label.oracle_candidates = {} must be at least 2", l.oracle_candidates));
        }
        if l.future_frames == 0 {
            return err("label.future_frames must be at least 1".into());
        }
        if l.min_height_m >= l.max_height_m {
            return err("label.min_height_m must be below label.max_height_m".into());
        }
        if l.obstacle_radius_m.is_nan() || l.obstacle_radius_m <= 0.0 || l.obstacle_grid_m.is_nan() || l.obstacle_grid_m < 0.0 {
            return err("label.obstacle_radius_m must be positive and label.obstacle_grid_m not negative".into());
        }
        if l.stop_m > l.slow_avoid_m {
            return err("label.stop_m must not exceed label.slow_avoid_m".into());
        }
        let b = &self.build;
        let timings = [b.heartbeat_timeout_secs, b.item_ceiling_secs, b.slow_item_secs];
        if timings.iter().any(|v| !(v.is_finite() && *v > 0.0)) || b.max_in_flight == 0 || b.max_attempts == 0 || b.max_worker_deaths == 0 {
            return err(
                "build.heartbeat_timeout_secs, item_ceiling_secs, slow_item_secs, max_in_flight, max_attempts and max_worker_deaths must be positive".into()
            );
        }
        // A worker beats every HEARTBEAT_SECS: a timeout of fewer beats than that would lose
        // the items of healthy workers whose beat is a little late.
        if b.heartbeat_timeout_secs < 4.0 * dataset_schema::definitions::HEARTBEAT_SECS {
            return err(format!(
                "build.heartbeat_timeout_secs = {} must be at least {} (four of the workers' heartbeats)",
                b.heartbeat_timeout_secs,
                4.0 * dataset_schema::definitions::HEARTBEAT_SECS
            ));
        }
        if b.calibrate_per_bag && (b.calibration_frames == 0 || b.calibration_min_people < 5) {
            return err("build.calibration_frames must be positive and build.calibration_min_people at least 5 (the fit's minimum)".into());
        }
        if !(b.nearby_seconds >= 0.0 && b.nearby_seconds.is_finite()) || b.nearby_frames > 32 {
            return err(format!("build.nearby_frames = {} (0 to 32) and build.nearby_seconds = {} (0 or more)", b.nearby_frames, b.nearby_seconds));
        }
        if ![dataset_schema::FORMAT_VERSION, "1.1"].contains(&b.pair_format.as_str()) {
            return err(format!("build.pair_format {:?}: expected {:?} or \"1.1\"", b.pair_format, dataset_schema::FORMAT_VERSION));
        }
        let positive = [b.bench_secs, b.bench_max_secs, b.stop_grace_secs, b.wait_notice_secs];
        if positive.iter().any(|v| !(v.is_finite() && *v > 0.0)) || b.tick_ms == 0 || b.strikes_to_bench == 0 || b.bench_max_secs < b.bench_secs {
            return err(
                "build.bench_secs, bench_max_secs (>= bench_secs), stop_grace_secs, wait_notice_secs, tick_ms and strikes_to_bench must be positive".into()
            );
        }
        let s = &self.serve;
        if s.default_limit == 0 || s.max_limit < s.default_limit {
            return err(format!("serve.default_limit = {} must be positive and at most serve.max_limit = {}", s.default_limit, s.max_limit));
        }
        Ok(())
    }

    pub fn profile(&self, name: &str) -> Option<&RobotProfile> {
        self.robot.profile(name)
    }
}

fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_mounts_rotation_is_zyx() {
        // Rz(yaw) Ry(pitch) Rx(roll), multiplied out here; the mount's matrix and its
        // quaternion (what tf chains compose) must both be it, whichever of the matrix's
        // diagonal combinations its quaternion is taken from (a small turn; half turns about
        // x, y and z).
        for (r, p, y) in [(0.07_f64, -0.31_f64, 1.2_f64), (3.0, 0.1, -0.2), (0.1, 3.0, 0.2), (0.2, -0.1, 3.1), (-0.5, 1.4, -2.9)] {
            let (sr, cr) = r.sin_cos();
            let (sp, cp) = p.sin_cos();
            let (sy, cy) = y.sin_cos();
            let rx = [[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]];
            let ry = [[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]];
            let rz = [[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]];
            let mul = |a: [[f64; 3]; 3], b: [[f64; 3]; 3]| -> [[f64; 3]; 3] {
                std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
            };
            let expected = mul(mul(rz, ry), rx);
            let mount = Mount { xyz: [0.0; 3], rpy: [r, p, y] };
            for got in [mount.rotation(), mount.rigid().rotation.matrix()] {
                for i in 0..3 {
                    for j in 0..3 {
                        assert!((got[i][j] - expected[i][j]).abs() < 1e-12, "{r},{p},{y} {i},{j}: {} against {}", got[i][j], expected[i][j]);
                    }
                }
            }
        }
    }

    use super::*;

    #[test]
    fn the_shared_robot_profiles_are_scands() {
        let r = Robots::default();
        assert_eq!((r.jackal.name.as_str(), r.spot.name.as_str()), ("jackal", "spot"));
        assert_eq!(r.jackal.lidar_mount.xyz, [0.22, 0.0, 0.38]);
        assert_eq!(r.spot.odometry_topics, vec!["/odom".to_owned()]);
        assert_eq!((r.jackal.camera.width, r.jackal.camera.fx, r.spot.base_height_m), (1280, 640.0, 0.48));
    }

    #[test]
    fn a_file_overrides_single_fields() {
        let c = Config::from_toml("[label]\nrate_hz = 5.0\n[robot.jackal]\nbase_height_m = 0.07\n").unwrap();
        assert_eq!(c.label.rate_hz, 5.0);
        assert_eq!(c.label.stop_m, 0.15);
        assert_eq!(c.robot.jackal.base_height_m, 0.07);
        assert_eq!(c.robot.jackal.lidar_mount, Robots::default().jackal.lidar_mount);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_refused() {
        let e = Config::from_toml("[label]\nrate_hz_typo = 5.0\n").unwrap_err();
        assert!(e.to_string().contains("rate_hz_typo"), "{e}");
        let e = Config::from_toml("[label]\ndanger_weight = 12.0\n").unwrap_err();
        assert!(e.to_string().contains("danger_weight"), "{e}");
    }
}
