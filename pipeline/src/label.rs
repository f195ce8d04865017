//! Frames, trajectories and hindsight safety labels of one bag, as `dataset_schema/SPEC.md`
//! ("Semantics") defines them. One streaming pass over the bag in time order: poses, tf and
//! the selected scans and images are kept only while a pending frame needs them.

use std::collections::{BTreeMap, VecDeque};

use dataset_schema::{FrameRecord, Tier, Waypoint, WAYPOINTS};
use serde::Serialize;

use crate::bag::{Bag, IndexEntry};
use crate::config::{Config, LabelConfig, RobotProfile};
use crate::error::{SalsaError, SalsaResult};
use crate::geometry::{oracle_candidate, PlanePoints, PointGrid, Pose2, Rigid3, Thinning};
use crate::msgs;

/// A frame ready for the dataset: its record and the camera bytes as the bag holds them.
#[derive(Debug, Clone)]
pub struct LabelledFrame {
    pub record: FrameRecord,
    pub image_format: String,
    pub image: Vec<u8>,
    /// The points its clearance was measured against (within `obstacle_radius_m`, thinned),
    /// when it had a scan.
    pub obstacles: Option<PlanePoints>,
}

/// What labelling one bag found, for the summary and the metadata.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct BagSummary {
    pub robot: String,
    pub frames: u64,
    pub tiers: BTreeMap<String, u64>,
    pub near_collisions: u64,
    /// reason -> count: camera messages that did not become frames, frames without labels,
    /// points that were not kept.
    pub skipped: BTreeMap<String, u64>,
    pub warnings: Vec<String>,
    /// The camera's own intrinsics, where the bag records them (`sensor_msgs/CameraInfo`).
    pub camera_info: Option<msgs::CameraInfo>,
    /// BLAKE3 of the whole bag file (hex), taken from the same reads as the labels.
    pub blake3: String,
}

/// The `sensor_msgs/CameraInfo` topic of the camera on `camera_topic`: of the topics of that
/// type, the one whose namespace is the longest prefix of the camera topic's
/// (`/camera/rgb/image_raw/compressed` has `/camera/rgb/camera_info`).
pub fn camera_info_topic(bag: &Bag, camera_topic: &str) -> Option<String> {
    let namespace = |t: &str| t.rsplit_once('/').map_or(String::new(), |(ns, _)| ns.to_owned());
    bag.connections
        .iter()
        .filter(|c| c.msg_type == msgs::CAMERA_INFO)
        .map(|c| (namespace(&c.topic), c.topic.clone()))
        .filter(|(ns, _)| camera_topic.starts_with(&format!("{ns}/")))
        .max_by_key(|(ns, topic)| (ns.len(), std::cmp::Reverse(topic.clone())))
        .map(|(_, topic)| topic)
}

/// The first message of the camera's CameraInfo topic, decoded; an error names the bag,
/// topic and offset.
fn read_camera_info(bag: &Bag, topic: &str) -> SalsaResult<Option<msgs::CameraInfo>> {
    let conns: Vec<u32> = bag.connections.iter().filter(|c| c.topic == topic).map(|c| c.id).collect();
    let Some(first) = entries_of(bag, &conns).into_iter().min_by_key(|e| (e.time_ns, e.chunk, e.offset)) else { return Ok(None) };
    let mut info = None;
    bag.read_messages(&[first], |_, e, data| {
        let decoded = msgs::decode_camera_info(data, topic).map_err(|err| SalsaError::BadMessage {
            bag: bag.path.clone(),
            topic: topic.to_owned(),
            msg_type: msgs::CAMERA_INFO.to_owned(),
            stamp_ns: e.time_ns,
            chunk_offset: bag.chunks[e.chunk as usize].offset,
            what: err.to_string(),
        })?;
        info = Some(decoded);
        Ok(())
    })?;
    Ok(info)
}

/// Picks the profile from the bag's topics: Jackal's odometry topic is unique to it.
pub fn detect_robot<'c>(bag: &Bag, config: &'c Config) -> SalsaResult<&'c RobotProfile> {
    let topics = bag.topics();
    for p in [&config.robot.jackal, &config.robot.spot] {
        if p.odometry_topics.iter().any(|t| topics.contains_key(t)) {
            return Ok(p);
        }
    }
    Err(SalsaError::UnknownRobot { bag: bag.path.clone(), present: topics.into_keys().collect() })
}

/// Types a profile's topics must carry, by role.
pub const CAMERA_TYPES: &[&str] = &[msgs::COMPRESSED_IMAGE];
pub const ODOMETRY_TYPES: &[&str] = &[msgs::ODOMETRY];
pub const LIDAR_TYPES: &[&str] = &[msgs::POINT_CLOUD2, msgs::VELODYNE_SCAN];

/// How a bag fits a robot profile: the topic it would use for each role, by the same rules
/// as labelling (`find_stream`), and what stands in the way.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProfileFit {
    pub robot: String,
    pub camera: Option<String>,
    pub odometry: Option<String>,
    pub lidar: Option<String>,
    /// Roles with no topic of the profile, and topics of the wrong type.
    pub problems: Vec<String>,
}

impl ProfileFit {
    /// Labelling would give frames (with labels only if there is a LiDAR topic too).
    pub fn labels(&self) -> bool {
        self.camera.is_some() && self.odometry.is_some() && self.problems.iter().all(|p| p.starts_with("no LiDAR"))
    }
}

pub fn profile_fit(bag: &Bag, p: &RobotProfile) -> ProfileFit {
    let mut fit = ProfileFit { robot: p.name.clone(), camera: None, odometry: None, lidar: None, problems: Vec::new() };
    for (role, topics, types, slot) in [
        ("camera", &p.camera_topics, CAMERA_TYPES, &mut fit.camera),
        ("odometry", &p.odometry_topics, ODOMETRY_TYPES, &mut fit.odometry),
        ("LiDAR", &p.lidar_topics, LIDAR_TYPES, &mut fit.lidar),
    ] {
        match find_stream(bag, topics, types) {
            Ok(Some(s)) => *slot = Some(s.topic),
            Ok(None) => fit.problems.push(format!("no {role} topic: none of {} ({})", topics.join(", "), types.join(" or "))),
            Err(e) => fit.problems.push(e.to_string()),
        }
    }
    fit
}

#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug)]
enum Kind {
    // Order matters: at equal record times tf and odometry are applied before a scan or an
    // image of the same instant is used.
    Tf,
    Odometry,
    Lidar,
    Camera,
}

struct Stream {
    topic: String,
    conns: Vec<u32>,
}

/// The connections of `topic` (a topic may be recorded over several: several publishers, a
/// restarted driver), each of one of `types`.
fn topic_connections(bag: &Bag, topic: &str, types: &[&str]) -> SalsaResult<Option<Stream>> {
    let conns: Vec<_> = bag.connections.iter().filter(|c| c.topic == topic).collect();
    if conns.is_empty() {
        return Ok(None);
    }
    for c in &conns {
        if !types.contains(&c.msg_type.as_str()) {
            let found = if conns.len() > 1 { format!("{} (connection {} of {})", c.msg_type, c.id, conns.len()) } else { c.msg_type.clone() };
            return Err(SalsaError::WrongType { bag: bag.path.clone(), topic: topic.to_owned(), expected: types.join(" or "), found });
        }
    }
    Ok(Some(Stream { topic: topic.to_owned(), conns: conns.iter().map(|c| c.id).collect() }))
}

fn find_stream(bag: &Bag, candidates: &[String], types: &[&str]) -> SalsaResult<Option<Stream>> {
    for topic in candidates {
        if let Some(s) = topic_connections(bag, topic, types)? {
            return Ok(Some(s));
        }
    }
    Ok(None)
}

fn entries_of(bag: &Bag, conns: &[u32]) -> Vec<IndexEntry> {
    bag.index.iter().filter(|e| conns.contains(&e.conn)).copied().collect()
}

/// A selected frame, known from the index before any message is decoded.
#[derive(Debug, Clone, Copy)]
struct PlannedFrame {
    camera: IndexEntry,
    scan: Option<IndexEntry>,
}

/// Frame selection and scan association, from record times alone.
fn plan_frames(
    camera: &[IndexEntry],
    lidar: &[IndexEntry],
    first_odom: i64,
    last_odom: i64,
    cfg: &LabelConfig,
    skipped: &mut BTreeMap<String, u64>,
) -> Vec<PlannedFrame> {
    let period = cfg.frame_period_ns();
    let horizon = cfg.waypoint_offset_ns(WAYPOINTS);
    let tol = cfg.scan_tolerance_ns();
    let mut frames = Vec::new();
    let mut prev: Option<i64> = None;
    for e in camera {
        if e.time_ns < first_odom {
            *skipped.entry("image_before_first_odometry".into()).or_default() += 1;
            continue;
        }
        if let Some(p) = prev {
            if e.time_ns - p < period {
                *skipped.entry("image_between_frames".into()).or_default() += 1;
                continue;
            }
        }
        prev = Some(e.time_ns);
        frames.push(PlannedFrame { camera: *e, scan: None });
    }
    let kept = frames.iter().take_while(|f| f.camera.time_ns + horizon <= last_odom).count();
    if kept < frames.len() {
        *skipped.entry("frame_horizon_past_last_odometry".into()).or_default() += (frames.len() - kept) as u64;
        frames.truncate(kept);
    }
    for f in frames.iter_mut() {
        let t = f.camera.time_ns;
        let i = lidar.partition_point(|e| e.time_ns < t);
        let mut best: Option<IndexEntry> = None;
        for c in [i.checked_sub(1), Some(i)].into_iter().flatten() {
            if let Some(e) = lidar.get(c) {
                let d = (e.time_ns - t).abs();
                // Ties go to the earlier scan, which comes first here.
                if d <= tol && best.is_none_or(|b| d < (b.time_ns - t).abs()) {
                    best = Some(*e);
                }
            }
        }
        if best.is_some_and(|s| s.time_ns < first_odom) {
            *skipped.entry("scan_before_first_odometry".into()).or_default() += 1;
            best = None;
        }
        f.scan = best;
    }
    frames
}

/// Poses from odometry, pruned behind the oldest time still needed.
#[derive(Default)]
struct PoseTrack {
    poses: VecDeque<(i64, Pose2)>,
}

impl PoseTrack {
    fn latest_time(&self) -> Option<i64> {
        self.poses.back().map(|p| p.0)
    }

    fn at(&self, t: i64) -> Option<Pose2> {
        let j = self.poses.partition_point(|p| p.0 < t);
        let b = self.poses.get(j)?;
        if b.0 == t {
            return Some(b.1);
        }
        let a = self.poses.get(j.checked_sub(1)?)?;
        let s = (t - a.0) as f64 / (b.0 - a.0) as f64;
        Some(Pose2::interpolate(&a.1, &b.1, s))
    }

    /// Drops poses before `t`, keeping the one that brackets it.
    fn prune_before(&mut self, t: i64) {
        while self.poses.len() >= 2 && self.poses[1].0 <= t {
            self.poses.pop_front();
        }
    }
}

/// Latest transform of each child frame, as tf gives it.
#[derive(Default)]
struct TfTree {
    parents: BTreeMap<String, (String, Rigid3)>,
}

impl TfTree {
    /// base -> frame through the chain of parents, if tf connects them.
    fn lookup(&self, base: &str, frame: &str) -> Option<Rigid3> {
        let mut t = Rigid3::identity();
        let mut cur = frame.to_owned();
        for _ in 0..32 {
            if cur == base {
                return Some(t);
            }
            let (parent, tr) = self.parents.get(&cur)?;
            t = tr.compose(&t);
            cur = parent.clone();
        }
        None
    }
}

/// Kept points of one scan, in base_link at the scan's time.
struct ScanPoints {
    time_ns: i64,
    points: PlanePoints,
}

struct Pending {
    index: u32,
    plan: PlannedFrame,
    image: Option<(String, Vec<u8>)>,
}

/// A frame whose clearance is known, waiting for the frames after it.
struct Computed {
    frame: LabelledFrame,
    oracle: Option<[Waypoint; WAYPOINTS]>,
}

pub struct Labeller<'a> {
    bag: &'a Bag,
    profile: &'a RobotProfile,
    cfg: &'a LabelConfig,
}

impl<'a> Labeller<'a> {
    pub fn new(bag: &'a Bag, profile: &'a RobotProfile, cfg: &'a LabelConfig) -> Self {
        Self { bag, profile, cfg }
    }

    /// Labels the bag, handing each frame to `sink` in time order.
    pub fn run(&self, sink: impl FnMut(LabelledFrame) -> SalsaResult<()>) -> SalsaResult<BagSummary> {
        self.run_with_plan(|_| {}, sink)
    }

    /// As `run`, first telling `planned` how many frames the bag will give (known from the
    /// index before any message is decoded).
    pub fn run_with_plan(&self, planned: impl FnOnce(usize), mut sink: impl FnMut(LabelledFrame) -> SalsaResult<()>) -> SalsaResult<BagSummary> {
        let bag = self.bag;
        let p = self.profile;
        let present: Vec<String> = bag.topics().into_keys().collect();
        let missing =
            |what, expected: &[String]| SalsaError::MissingTopic { bag: bag.path.clone(), what, expected: expected.to_vec(), present: present.clone() };
        let camera = find_stream(bag, &p.camera_topics, CAMERA_TYPES)?.ok_or_else(|| missing("camera", &p.camera_topics))?;
        let odom = find_stream(bag, &p.odometry_topics, ODOMETRY_TYPES)?.ok_or_else(|| missing("odometry", &p.odometry_topics))?;
        let lidar = find_stream(bag, &p.lidar_topics, LIDAR_TYPES)?;
        let mut tf_conns: Vec<u32> = Vec::new();
        for topic in ["/tf_static", "/tf"] {
            if let Some(s) = topic_connections(bag, topic, &[msgs::TF_MESSAGE, msgs::TF1_MESSAGE])? {
                tf_conns.extend(s.conns);
            }
        }

        let mut summary = BagSummary { robot: p.name.clone(), ..Default::default() };
        if let Some(topic) = camera_info_topic(bag, &camera.topic) {
            summary.camera_info = read_camera_info(bag, &topic)?;
        }
        if lidar.is_none() {
            summary.warnings.push(format!("no LiDAR topic ({}): every frame is unlabelled", p.lidar_topics.join(", ")));
        }
        let odom_entries = entries_of(bag, &odom.conns);
        let camera_entries = entries_of(bag, &camera.conns);
        let lidar_entries = lidar.as_ref().map(|l| entries_of(bag, &l.conns)).unwrap_or_default();
        let (Some(first_odom), Some(last_odom)) = (odom_entries.first(), odom_entries.last()) else {
            return Err(SalsaError::EmptyBag { bag: bag.path.clone(), what: format!("no messages on {}", odom.topic) });
        };
        if camera_entries.is_empty() {
            return Err(SalsaError::EmptyBag { bag: bag.path.clone(), what: format!("no messages on {}", camera.topic) });
        }
        let plan = plan_frames(&camera_entries, &lidar_entries, first_odom.time_ns, last_odom.time_ns, self.cfg, &mut summary.skipped);
        planned(plan.len());

        // The messages to read, in time order, tf and odometry first at equal times.
        let mut wanted: Vec<(Kind, IndexEntry)> = Vec::with_capacity(odom_entries.len() + plan.len() * 2);
        wanted.extend(odom_entries.iter().map(|e| (Kind::Odometry, *e)));
        wanted.extend(entries_of(bag, &tf_conns).into_iter().map(|e| (Kind::Tf, e)));
        wanted.extend(plan.iter().map(|f| (Kind::Camera, f.camera)));
        let mut scans: Vec<IndexEntry> = plan.iter().filter_map(|f| f.scan).collect();
        scans.dedup();
        wanted.extend(scans.iter().map(|e| (Kind::Lidar, *e)));
        wanted.sort_by_key(|(k, e)| (e.time_ns, *k, e.chunk, e.offset));
        let kinds: Vec<Kind> = wanted.iter().map(|w| w.0).collect();
        let entries: Vec<IndexEntry> = wanted.iter().map(|w| w.1).collect();
        drop(wanted);

        let mut state = StreamState {
            labeller: self,
            plan: &plan,
            poses: PoseTrack::default(),
            tf: TfTree::default(),
            scans: BTreeMap::new(),
            pending: VecDeque::new(),
            next_camera: 0,
            finalized: 0,
            computed: VecDeque::new(),
            last_header_ns: None,
            tf_fallback_warned: false,
            summary,
            lidar_topic: lidar.as_ref().map(|l| l.topic.clone()),
            camera_topic: camera.topic.clone(),
            odom_topic: odom.topic.clone(),
            scratch: ScanScratch {
                based: Vec::new(),
                in_range: Vec::new(),
                thinning: Thinning::new(self.cfg.obstacle_radius_m as f32, self.cfg.obstacle_grid_m as f32),
            },
        };
        let mut i = 0usize;
        let blake3 = bag.read_messages_and_hash(&entries, |conn, e, data| {
            let kind = kinds[i];
            i += 1;
            let chunk_offset = bag.chunks[e.chunk as usize].offset;
            let bad = |what: String| SalsaError::BadMessage {
                bag: bag.path.clone(),
                topic: conn.topic.clone(),
                msg_type: conn.msg_type.clone(),
                stamp_ns: e.time_ns,
                chunk_offset,
                what,
            };
            state.on_message(kind, &conn.msg_type, e, data, &bad)?;
            state.flush_ready(&mut sink)
        })?;
        state.finish(&mut sink)?;
        state.summary.blake3 = blake3;
        Ok(state.summary)
    }
}

struct StreamState<'a, 'b> {
    labeller: &'b Labeller<'a>,
    plan: &'b [PlannedFrame],
    poses: PoseTrack,
    tf: TfTree,
    scans: BTreeMap<(i64, u32, u32), ScanPoints>,
    pending: VecDeque<Pending>,
    next_camera: usize,
    finalized: usize,
    computed: VecDeque<Computed>,
    last_header_ns: Option<i64>,
    tf_fallback_warned: bool,
    summary: BagSummary,
    lidar_topic: Option<String>,
    camera_topic: String,
    odom_topic: String,
    scratch: ScanScratch,
}

/// Buffers a scan's points pass through, kept for the next scan.
struct ScanScratch {
    /// The finite points in base_link.
    based: Vec<[f64; 3]>,
    /// Those of them that can support the ground fit.
    in_range: Vec<[f64; 3]>,
    /// The bitmap that thins a frame's obstacles.
    thinning: Thinning,
}

fn scan_key(e: &IndexEntry) -> (i64, u32, u32) {
    (e.time_ns, e.chunk, e.offset)
}

impl StreamState<'_, '_> {
    fn on_message(&mut self, kind: Kind, msg_type: &str, e: &IndexEntry, data: &[u8], bad: &dyn Fn(String) -> SalsaError) -> SalsaResult<()> {
        match kind {
            Kind::Odometry => {
                let o = msgs::decode_odometry(data).map_err(|x| bad(x.to_string()))?;
                if !(o.x.is_finite() && o.y.is_finite() && o.yaw.is_finite()) {
                    return Err(bad(format!("non-finite pose ({}, {}, yaw {})", o.x, o.y, o.yaw)));
                }
                if let Some(prev) = self.last_header_ns {
                    if o.header_stamp_ns < prev {
                        return Err(SalsaError::OdometryNotMonotonic {
                            bag: self.labeller.bag.path.clone(),
                            topic: self.odom_topic.clone(),
                            stamp_ns: e.time_ns,
                            header_ns: o.header_stamp_ns,
                            previous_header_ns: prev,
                        });
                    }
                }
                self.last_header_ns = Some(o.header_stamp_ns);
                self.poses.poses.push_back((e.time_ns, Pose2 { x: o.x, y: o.y, yaw: o.yaw }));
            }
            Kind::Tf => {
                for t in msgs::decode_tf(data).map_err(|x| bad(x.to_string()))? {
                    self.tf.parents.insert(t.child, (t.parent, t.transform));
                }
            }
            Kind::Camera => {
                let img = msgs::decode_compressed_image(data).map_err(|x| bad(x.to_string()))?;
                // The bytes say what the image is: the format string is free text
                // (`jpeg`, or image_transport's `rgb8; jpeg compressed bgr8`).
                if !matches!(image::guess_format(img.data), Ok(image::ImageFormat::Jpeg | image::ImageFormat::Png)) {
                    let head = &img.data[..img.data.len().min(8)];
                    return Err(bad(format!("camera data is neither JPEG nor PNG (format string {:?}, first bytes {head:02x?})", img.format)));
                }
                let idx = self.next_camera;
                self.next_camera += 1;
                self.pending.push_back(Pending { index: idx as u32, plan: self.plan[idx], image: Some((img.format.to_owned(), img.data.to_vec())) });
            }
            Kind::Lidar => {
                let cloud = if msg_type == msgs::VELODYNE_SCAN { msgs::decode_velodyne_scan(data) } else { msgs::decode_pointcloud2(data) }
                    .map_err(|x| bad(x.to_string()))?;
                let pts = self.keep_points(&cloud);
                self.scans.insert(scan_key(e), ScanPoints { time_ns: e.time_ns, points: pts });
            }
        }
        Ok(())
    }

    /// Points of a cloud in base_link, kept by the spec's height (above the scan's ground
    /// plane), footprint and range rules.
    fn keep_points(&mut self, cloud: &msgs::Cloud) -> PlanePoints {
        let p = self.labeller.profile;
        let cfg = self.labeller.cfg;
        let mount = match self.tf.lookup(&p.base_frame, &cloud.frame_id) {
            Some(t) => t,
            None => {
                if !self.tf_fallback_warned {
                    self.tf_fallback_warned = true;
                    self.summary
                        .warnings
                        .push(format!("no tf from {} to {:?}: the profile's LiDAR mount {:?} is used", p.base_frame, cloud.frame_id, p.lidar_mount.xyz));
                }
                p.lidar_mount.rigid()
            }
        };
        let mut out = PlanePoints::default();
        let (mut nonfinite, mut height, mut footprint, mut range) = (0u64, 0u64, 0u64, 0u64);
        let max_r2 = cfg.max_range_m * cfg.max_range_m;
        let mount = mount.affine();
        let (based, in_range) = (&mut self.scratch.based, &mut self.scratch.in_range);
        based.clear();
        for q in &cloud.points {
            if !(q[0].is_finite() && q[1].is_finite() && q[2].is_finite()) {
                nonfinite += 1;
                continue;
            }
            based.push(mount.apply([q[0] as f64, q[1] as f64, q[2] as f64]));
        }
        let [ga, gb, gc] = ground_plane_reusing(based, p.base_height_m, in_range);
        for &b in based.iter() {
            let h = b[2] - (ga * b[0] + gb * b[1] + gc);
            if h < cfg.min_height_m || h > cfg.max_height_m {
                height += 1;
            } else if p.footprint.contains(b[0], b[1]) {
                footprint += 1;
            } else if b[0] * b[0] + b[1] * b[1] > max_r2 {
                range += 1;
            } else {
                out.push(b[0] as f32, b[1] as f32);
            }
        }
        for (k, v) in [("point_non_finite", nonfinite), ("point_outside_height", height), ("point_inside_footprint", footprint), ("point_out_of_range", range)]
        {
            if v > 0 {
                *self.summary.skipped.entry(k.into()).or_default() += v;
            }
        }
        out
    }

    /// Computes every pending frame whose image, scan and poses are all in.
    fn flush_ready(&mut self, sink: &mut impl FnMut(LabelledFrame) -> SalsaResult<()>) -> SalsaResult<()> {
        let cfg = self.labeller.cfg;
        let horizon = cfg.waypoint_offset_ns(WAYPOINTS);
        while let Some(front) = self.pending.front() {
            let t = front.plan.camera.time_ns;
            let need = front.plan.scan.map_or(t + horizon, |s| (t + horizon).max(s.time_ns));
            if self.poses.latest_time().is_none_or(|l| l < need) {
                break;
            }
            if let Some(s) = front.plan.scan {
                if !self.scans.contains_key(&scan_key(&s)) {
                    break;
                }
            }
            let f = self.pending.pop_front().expect("front exists");
            let c = self.compute(f)?;
            self.finalized += 1;
            self.computed.push_back(c);
            self.release_unneeded();
            while self.computed.len() > cfg.future_frames {
                let c = self.label_front(true);
                sink(c)?;
            }
        }
        Ok(())
    }

    /// Drops poses and scans no frame still to come can need.
    fn release_unneeded(&mut self) {
        let tol = self.labeller.cfg.scan_tolerance_ns();
        let oldest = match self.plan.get(self.finalized) {
            Some(f) => f.scan.map_or(f.camera.time_ns, |s| s.time_ns.min(f.camera.time_ns)).min(f.camera.time_ns - tol),
            None => i64::MAX,
        };
        self.poses.prune_before(oldest);
        let keep_from = self.plan.get(self.finalized).and_then(|f| f.scan).map(|s| scan_key(&s));
        match keep_from {
            Some(k) => self.scans.retain(|key, _| *key >= k),
            None if self.plan.len() == self.finalized => self.scans.clear(),
            None => {
                // The next frame has no scan; later ones may, and their scans are later.
                let next_scan = self.plan[self.finalized..].iter().find_map(|f| f.scan).map(|s| scan_key(&s));
                match next_scan {
                    Some(k) => self.scans.retain(|key, _| *key >= k),
                    None => self.scans.clear(),
                }
            }
        }
    }

    fn compute(&mut self, f: Pending) -> SalsaResult<Computed> {
        let cfg = self.labeller.cfg;
        let bag = self.labeller.bag;
        let t = f.plan.camera.time_ns;
        let internal = |what: &str| SalsaError::BadMessage {
            bag: bag.path.clone(),
            topic: self.odom_topic.clone(),
            msg_type: msgs::ODOMETRY.into(),
            stamp_ns: t,
            chunk_offset: bag.chunks[f.plan.camera.chunk as usize].offset,
            what: what.into(),
        };
        let pose = self.poses.at(t).ok_or_else(|| internal("no odometry pose at the frame's time"))?;
        let mut waypoints = [Waypoint::default(); WAYPOINTS];
        for (i, w) in waypoints.iter_mut().enumerate() {
            let q = self.poses.at(t + cfg.waypoint_offset_ns(i + 1)).ok_or_else(|| internal("no odometry pose at a waypoint's time"))?;
            *w = pose.relative(&q);
        }
        let (image_format, image) = f.image.expect("set when the image was read");
        let mut record = FrameRecord {
            bag: bag.name.clone(),
            index: f.index,
            camera_topic: self.camera_topic.clone(),
            stamp_ns: t,
            scan_topic: None,
            scan_stamp_ns: None,
            pose: Waypoint::new(pose.x, pose.y, pose.yaw),
            waypoints,
            clearance: None,
            future_min_clearance: None,
            tier: None,
            near_collision: None,
            oracle_index: None,
            target: None,
            weight: None,
        };
        let mut oracle = None;
        let mut obstacles = None;
        match f.plan.scan {
            None => *self.summary.skipped.entry("frame_without_scan".into()).or_default() += 1,
            Some(s) => {
                let scan = &self.scans[&scan_key(&s)];
                let scan_pose = self.poses.at(scan.time_ns).ok_or_else(|| internal("no odometry pose at the scan's time"))?;
                let (c, sn, tx, ty) = pose.motion_from(&scan_pose);
                let (c, sn, tx, ty) = (c as f32, sn as f32, tx as f32, ty as f32);
                let mut pts = PlanePoints { xs: Vec::with_capacity(scan.points.len()), ys: Vec::with_capacity(scan.points.len()) };
                for (x, y) in scan.points.xs.iter().zip(&scan.points.ys) {
                    pts.push(c * x - sn * y + tx, sn * x + c * y + ty);
                }
                let grid = PointGrid::new(&pts, PointGrid::DEFAULT_CELL_M);
                let c0 = grid.clearance(&waypoints).unwrap_or(cfg.max_range_m);
                // The clearest candidate, the earliest of a tie; with no points every candidate
                // is as clear as the trajectory, which stays.
                let mut best = (0usize, c0);
                for k in 1..=cfg.oracle_candidates {
                    if let Some(ck) = grid.clearance_above(&oracle_candidate(&waypoints, k, cfg.oracle_candidates), best.1) {
                        best = (k, ck);
                    }
                }
                record.scan_topic = self.lidar_topic.clone();
                record.scan_stamp_ns = Some(s.time_ns);
                record.clearance = Some(c0);
                record.near_collision = Some(c0 < cfg.near_collision_m);
                record.oracle_index = Some(best.0 as u8);
                oracle = Some(oracle_candidate(&waypoints, best.0, cfg.oracle_candidates));
                obstacles = Some(self.scratch.thinning.thin(&pts));
            }
        }
        Ok(Computed { frame: LabelledFrame { record, image_format, image, obstacles }, oracle })
    }

    /// Labels the oldest computed frame from the clearances of the frames after it.
    fn label_front(&mut self, enough_follow: bool) -> LabelledFrame {
        let cfg = self.labeller.cfg;
        let c = self.computed.pop_front().expect("non-empty");
        let mut rec = c.frame.record;
        let future = if enough_follow {
            self.computed.iter().take(cfg.future_frames).map(|f| f.frame.record.clearance).try_fold(f64::INFINITY, |m, v| v.map(|v| m.min(v)))
        } else {
            None
        };
        if let (Some(fmin), Some(oracle)) = (future, c.oracle) {
            let tier = if fmin < cfg.stop_m {
                Tier::Stop
            } else if fmin < cfg.slow_avoid_m {
                Tier::SlowAvoid
            } else {
                Tier::Normal
            };
            rec.future_min_clearance = Some(fmin);
            rec.tier = Some(tier);
            rec.target = Some(match tier {
                Tier::Normal => rec.waypoints,
                Tier::SlowAvoid => oracle.map(|w| Waypoint::new(w.x * cfg.slow_avoid_scale, w.y * cfg.slow_avoid_scale, w.yaw)),
                Tier::Stop => [Waypoint::default(); WAYPOINTS],
            });
            rec.weight = Some(if tier == Tier::Normal { cfg.normal_weight } else { cfg.danger_weight });
            *self.summary.tiers.entry(tier.as_str().into()).or_default() += 1;
        } else {
            *self.summary.skipped.entry("frame_without_tier".into()).or_default() += 1;
        }
        if rec.near_collision == Some(true) {
            self.summary.near_collisions += 1;
        }
        self.summary.frames += 1;
        LabelledFrame { record: rec, image_format: c.frame.image_format, image: c.frame.image, obstacles: c.frame.obstacles }
    }

    fn finish(&mut self, sink: &mut impl FnMut(LabelledFrame) -> SalsaResult<()>) -> SalsaResult<()> {
        if self.finalized != self.plan.len() {
            let bag = self.labeller.bag;
            return Err(SalsaError::BadMessage {
                bag: bag.path.clone(),
                topic: self.odom_topic.clone(),
                msg_type: msgs::ODOMETRY.into(),
                stamp_ns: self.plan[self.finalized].camera.time_ns,
                chunk_offset: bag.chunks[self.plan[self.finalized].camera.chunk as usize].offset,
                what: format!("{} of {} frames could not be completed", self.plan.len() - self.finalized, self.plan.len()),
            });
        }
        while !self.computed.is_empty() {
            let c = self.label_front(false);
            sink(c)?;
        }
        Ok(())
    }
}

/// Points that can support a ground fit: within this horizontal range band (m)...
const GROUND_FIT_RANGE_M: (f64, f64) = (1.0, 20.0);
/// ...and, on each of the fit's passes, within this height of the plane so far (m).
const GROUND_FIT_BANDS_M: [f64; 3] = [0.3, 0.15, 0.08];
/// The fit is used with at least this many points in its last band...
const GROUND_FIT_MIN_POINTS: usize = 50;
/// ...a tilt of at most this (degrees) and a height within `GROUND_FIT_BANDS_M[0]` of the profile's.
const GROUND_FIT_MAX_TILT_DEG: f64 = 10.0;

/// The scan's ground plane in base_link as (a, b, c) of z = a x + b y + c (SPEC.md,
/// "Semantics"): least squares over the points near the plane so far, from the profile's
/// (z = -base_height_m) through three narrowing bands; the profile's plane where too few
/// points support the fit or it tilts or sits implausibly. A slope, a curb's approach or the
/// body's pitch (Spot's as it walks) moves the ground by decimetres at 10 m, which a fixed
/// height threshold would keep as obstacles.
pub fn ground_plane(points: &[[f64; 3]], base_height_m: f64) -> [f64; 3] {
    ground_plane_reusing(points, base_height_m, &mut Vec::new())
}

/// `ground_plane`, with the points in the fit's range band gathered into `in_range`, a
/// buffer kept from scan to scan (a fresh one a scan is page faults, not arithmetic).
fn ground_plane_reusing(points: &[[f64; 3]], base_height_m: f64, in_range: &mut Vec<[f64; 3]>) -> [f64; 3] {
    let profile = [0.0, 0.0, -base_height_m];
    let (r0, r1) = (GROUND_FIT_RANGE_M.0 * GROUND_FIT_RANGE_M.0, GROUND_FIT_RANGE_M.1 * GROUND_FIT_RANGE_M.1);
    // The range band does not move between passes (the points are finite: no NaN range).
    in_range.clear();
    in_range.extend(points.iter().filter(|q| (r0..=r1).contains(&(q[0] * q[0] + q[1] * q[1]))));
    let mut plane = profile;
    for band in GROUND_FIT_BANDS_M {
        // Normal equations of [x y 1] [a b c]^T = z over the points in the band: the six
        // distinct sums of the symmetric matrix and the three of the right-hand side.
        let [mut sxx, mut sxy, mut sx, mut syy, mut sy, mut s1, mut sxz, mut syz, mut sz] = [0.0f64; 9];
        let mut n = 0usize;
        for q in in_range.iter() {
            if (q[2] - (plane[0] * q[0] + plane[1] * q[1] + plane[2])).abs() > band {
                continue;
            }
            let [x, y, z] = *q;
            sxx += x * x;
            sxy += x * y;
            sx += x;
            syy += y * y;
            sy += y;
            s1 += 1.0;
            sxz += x * z;
            syz += y * z;
            sz += z;
            n += 1;
        }
        let m = [[sxx, sxy, sx, sxz], [sxy, syy, sy, syz], [sx, sy, s1, sz]];
        if n < GROUND_FIT_MIN_POINTS {
            return profile;
        }
        match solve3(m) {
            Some(x) => plane = x,
            None => return profile,
        }
    }
    let tilt = plane[0].hypot(plane[1]).atan().to_degrees();
    if tilt > GROUND_FIT_MAX_TILT_DEG || (plane[2] - profile[2]).abs() > GROUND_FIT_BANDS_M[0] {
        return profile;
    }
    plane
}

/// x of the 3x3 system [A | y] by Gaussian elimination with partial pivoting.
fn solve3(mut m: [[f64; 4]; 3]) -> Option<[f64; 3]> {
    for c in 0..3 {
        let piv = (c..3).max_by(|&x, &y| m[x][c].abs().total_cmp(&m[y][c].abs()))?;
        if m[piv][c].abs() < 1e-9 {
            return None;
        }
        m.swap(c, piv);
        let pivot = m[c];
        for row in m.iter_mut().skip(c + 1) {
            let f = row[c] / pivot[c];
            for (x, p) in row.iter_mut().zip(pivot).skip(c) {
                *x -= f * p;
            }
        }
    }
    let mut x = [0.0; 3];
    for r in (0..3).rev() {
        x[r] = (m[r][3] - (r + 1..3).map(|k| m[r][k] * x[k]).sum::<f64>()) / m[r][r];
    }
    Some(x)
}

#[cfg(test)]
mod ground_tests {
    use super::ground_plane;

    /// A scan of ground tilted 3 degrees (the body pitched down, or a slope), ringed out to
    /// 25 m, with a wall of points 0.3-1.5 m high at 6 m: the fit finds the tilted plane, so
    /// the far ground is ground and the wall stands on it.
    #[test]
    fn the_ground_is_the_fitted_plane_not_a_fixed_height() {
        let base_h = 0.0635;
        let slope = 3f64.to_radians().tan();
        let mut pts = Vec::new();
        for ring in 0..40 {
            let r = 1.5 + 0.6 * ring as f64;
            for k in 0..90 {
                let a = k as f64 * 4f64.to_radians();
                let (x, y) = (r * a.cos(), r * a.sin());
                pts.push([x, y, -base_h + slope * x]);
            }
        }
        for k in 0..200 {
            pts.push([6.0, -1.0 + 0.01 * k as f64, -base_h + slope * 6.0 + 0.3 + 0.006 * k as f64]);
        }
        let [a, b, c] = ground_plane(&pts, base_h);
        assert!((a - slope).abs() < 1e-6 && b.abs() < 1e-6 && (c + base_h).abs() < 1e-6, "{a} {b} {c}");
        // At 20 m ahead the tilted ground is 1 m above the profile's plane: a fixed threshold
        // would keep it as an obstacle; above the fitted plane it is at 0.
        let far = [20.0, 0.0, -base_h + slope * 20.0];
        assert!(far[2] + base_h > 1.0 && (far[2] - (a * far[0] + b * far[1] + c)).abs() < 1e-6);
        // Too few ground points, or a fit that is no ground (a wall at the robot's feet), is
        // the profile's plane.
        assert_eq!(ground_plane(&pts[..20], base_h), [0.0, 0.0, -base_h]);
        let tan12 = 12f64.to_radians().tan();
        let steep: Vec<[f64; 3]> = (0..400)
            .map(|k| {
                let (r, a) = (1.0 + 0.001 * k as f64, k as f64 * 0.9f64.to_radians());
                [r * a.cos(), r * a.sin(), -base_h + tan12 * r * a.cos()]
            })
            .collect();
        assert_eq!(ground_plane(&steep, base_h), [0.0, 0.0, -base_h]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(time_ns: i64) -> IndexEntry {
        IndexEntry { time_ns, chunk: 0, offset: 0, conn: 0 }
    }

    const MS: i64 = 1_000_000;

    #[test]
    fn frames_are_one_per_period_within_odometry_with_the_nearest_scan() {
        let cfg = LabelConfig::default(); // 3 Hz: a frame every 333 ms, 8 waypoints over 2.67 s; scans within 100 ms
        let camera: Vec<IndexEntry> = (0..40).map(|k| at(100 * MS * k)).collect(); // 10 Hz, 0 to 3.9 s
                                                                                   // Scans at 0.05 s, then every 0.3 s from 0.95 s; none within 100 ms of 0.4 s.
        let lidar: Vec<IndexEntry> = [50].into_iter().chain((0..10).map(|k| 950 + 300 * k)).map(|ms| at(ms * MS)).collect();
        let mut skipped = BTreeMap::new();
        let frames = plan_frames(&camera, &lidar, 100 * MS, 3_800 * MS, &cfg, &mut skipped);
        // The image at 0 s precedes odometry; then one image a period: 0.1, 0.5, 0.9, 1.3 s
        // (each first at least 333 ms after the last kept), and none whose 8th waypoint
        // (2.67 s on) falls after the last odometry at 3.8 s.
        let times: Vec<i64> = frames.iter().map(|f| f.camera.time_ns / MS).collect();
        assert_eq!(times, [100, 500, 900]);
        assert_eq!(skipped["image_before_first_odometry"], 1);
        assert_eq!(skipped["frame_horizon_past_last_odometry"], 7);
        assert_eq!(skipped["image_between_frames"], 39 - 10);
        // 0.1 s: the scan at 0.05 s is 50 ms away but before the first odometry (0.1 s);
        // 0.5 s: nothing within 100 ms; 0.9 s: the scan at 0.95 s.
        let scans: Vec<Option<i64>> = frames.iter().map(|f| f.scan.map(|s| s.time_ns / MS)).collect();
        assert_eq!(scans, [None, None, Some(950)]);
        assert_eq!(skipped["scan_before_first_odometry"], 1);
    }

    #[test]
    fn a_tie_between_two_scans_goes_to_the_earlier() {
        let cfg = LabelConfig::default();
        let mut skipped = BTreeMap::new();
        let frames = plan_frames(&[at(1_000 * MS)], &[at(950 * MS), at(1_050 * MS)], 0, 10_000 * MS, &cfg, &mut skipped);
        assert_eq!(frames[0].scan.map(|s| s.time_ns / MS), Some(950));
    }

    #[test]
    fn poses_interpolate_between_the_bracketing_ones_and_prune_keeps_one_behind() {
        let mut track = PoseTrack::default();
        track.poses.push_back((0, Pose2 { x: 0.0, y: 0.0, yaw: 3.0 }));
        track.poses.push_back((10, Pose2 { x: 1.0, y: 2.0, yaw: -3.0 }));
        track.poses.push_back((20, Pose2 { x: 2.0, y: 2.0, yaw: -3.0 }));
        let p = track.at(5).unwrap();
        assert!((p.x - 0.5).abs() < 1e-12 && (p.y - 1.0).abs() < 1e-12);
        // Across +-pi the yaw turns the short way (0.28 rad), not through zero.
        assert!((p.yaw.abs() - std::f64::consts::PI).abs() < 0.01, "{}", p.yaw);
        assert_eq!(track.at(10).map(|p| p.x), Some(1.0));
        assert!(track.at(-1).is_none() && track.at(21).is_none());
        track.prune_before(15);
        assert_eq!(track.poses.front().map(|p| p.0), Some(10));
        assert!(track.at(15).is_some());
    }

    #[test]
    fn tf_chains_parents_to_the_base_and_gives_none_when_unconnected() {
        let shift = |x: f64| Rigid3 { rotation: crate::geometry::Quat::IDENTITY, translation: [x, 0.0, 0.0] };
        let mut tf = TfTree::default();
        tf.parents.insert("velodyne".into(), ("mount".into(), shift(0.1)));
        tf.parents.insert("mount".into(), ("base_link".into(), shift(0.2)));
        tf.parents.insert("loop_a".into(), ("loop_b".into(), shift(1.0)));
        tf.parents.insert("loop_b".into(), ("loop_a".into(), shift(1.0)));
        let t = tf.lookup("base_link", "velodyne").unwrap();
        assert!((t.translation[0] - 0.3).abs() < 1e-12);
        assert!(tf.lookup("base_link", "base_link").is_some());
        assert!(tf.lookup("base_link", "camera").is_none() && tf.lookup("base_link", "loop_a").is_none());
    }
}
