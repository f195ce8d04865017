//! `salsa_msgs/Frame`: one labelled frame of a source bag.

use serde::{Deserialize, Serialize};

use crate::{Ros1Reader, Ros1Writer, SchemaError, SchemaResult};

/// Number of future waypoints in a trajectory.
pub const WAYPOINTS: usize = 8;

pub const FRAME_SCHEMA_NAME: &str = "salsa_msgs/Frame";

/// The ros1msg definition stored as the channel's schema. Readers need nothing else.
pub const FRAME_SCHEMA: &str = "\
# One labelled frame of a source bag (see dataset_schema/SPEC.md).
# Units: metres, radians, nanoseconds. Trajectories are in the robot frame at the frame's
# time: x forward, y left, yaw relative to the robot's heading, wrapped to [-pi, pi).
int8 TIER_UNKNOWN=-1
int8 TIER_NORMAL=0
int8 TIER_SLOW_AVOID=1
int8 TIER_STOP=2
string bag                        # source bag file name
uint32 index                      # frame index within its bag, after dropping
string camera_topic               # source topic of the image
int64 stamp_ns                    # bag record time of the image message
string scan_topic                 # source LiDAR topic, empty when no scan
int64 scan_stamp_ns               # record time of the scan, -1 when no scan
salsa_msgs/Waypoint pose          # odometry pose at stamp_ns, in the odometry frame
salsa_msgs/Waypoint[8] waypoints  # recorded future poses at stamp + i/rate, i = 1..8
float64 clearance                 # m; NaN when unknown
float64 future_min_clearance      # m; NaN when unknown
int8 tier                         # TIER_*
int8 near_collision               # -1 unknown, 0 false, 1 true
int8 oracle_index                 # 0..24, -1 unknown
salsa_msgs/Waypoint[] target      # 8 waypoints, or empty when unknown
float64 weight                    # NaN when unknown
================================================================================
MSG: salsa_msgs/Waypoint
float64 x
float64 y
float64 yaw
";

crate::ros1_records! {
    /// A pose in the plane: m, m, rad.
    #[derive(Copy, Serialize, Deserialize)]
    message Waypoint ("salsa_msgs/Waypoint", align 0) {
        x: f64,
        y: f64,
        yaw: f64,
    }
}

impl crate::record::Invariants for Waypoint {}

impl Waypoint {
    pub fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { x, y, yaw }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum Tier {
    Normal,
    SlowAvoid,
    Stop,
}

impl Tier {
    pub fn as_str(self) -> &'static str {
        match self {
            Tier::Normal => "NORMAL",
            Tier::SlowAvoid => "SLOW_AVOID",
            Tier::Stop => "STOP",
        }
    }
    fn code(t: Option<Tier>) -> i8 {
        match t {
            None => -1,
            Some(Tier::Normal) => 0,
            Some(Tier::SlowAvoid) => 1,
            Some(Tier::Stop) => 2,
        }
    }
    fn from_code(c: i8) -> SchemaResult<Option<Tier>> {
        Ok(match c {
            -1 => None,
            0 => Some(Tier::Normal),
            1 => Some(Tier::SlowAvoid),
            2 => Some(Tier::Stop),
            v => return Err(SchemaError::BadValue { context: FRAME_SCHEMA_NAME, field: "tier", value: v.to_string(), expected: "-1, 0, 1 or 2" }),
        })
    }
}

/// One labelled frame. `None` is "unknown" (JSON null; NaN or -1 on the wire).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameRecord {
    pub bag: String,
    pub index: u32,
    pub camera_topic: String,
    pub stamp_ns: i64,
    pub scan_topic: Option<String>,
    pub scan_stamp_ns: Option<i64>,
    pub pose: Waypoint,
    pub waypoints: [Waypoint; WAYPOINTS],
    pub clearance: Option<f64>,
    pub future_min_clearance: Option<f64>,
    pub tier: Option<Tier>,
    pub near_collision: Option<bool>,
    pub oracle_index: Option<u8>,
    pub target: Option<[Waypoint; WAYPOINTS]>,
    pub weight: Option<f64>,
}

fn opt_f64(v: f64) -> Option<f64> {
    if v.is_nan() {
        None
    } else {
        Some(v)
    }
}

impl FrameRecord {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Ros1Writer::with_capacity(512);
        w.string(&self.bag);
        w.u32(self.index);
        w.string(&self.camera_topic);
        w.i64(self.stamp_ns);
        w.string(self.scan_topic.as_deref().unwrap_or(""));
        w.i64(self.scan_stamp_ns.unwrap_or(-1));
        crate::record::Ros1Field::write(&self.pose, &mut w);
        for p in &self.waypoints {
            crate::record::Ros1Field::write(p, &mut w);
        }
        w.f64(self.clearance.unwrap_or(f64::NAN));
        w.f64(self.future_min_clearance.unwrap_or(f64::NAN));
        w.i8(Tier::code(self.tier));
        w.i8(match self.near_collision {
            None => -1,
            Some(false) => 0,
            Some(true) => 1,
        });
        w.i8(self.oracle_index.map(|i| i as i8).unwrap_or(-1));
        match &self.target {
            None => w.u32(0),
            Some(t) => {
                w.u32(WAYPOINTS as u32);
                for p in t {
                    crate::record::Ros1Field::write(p, &mut w);
                }
            }
        }
        w.f64(self.weight.unwrap_or(f64::NAN));
        w.into_inner()
    }

    pub fn decode(data: &[u8]) -> SchemaResult<Self> {
        let mut r = Ros1Reader::new(data, FRAME_SCHEMA_NAME);
        let bag = r.string("bag")?.to_owned();
        let index = r.u32("index")?;
        let camera_topic = r.string("camera_topic")?.to_owned();
        let stamp_ns = r.i64("stamp_ns")?;
        let scan_topic = r.string("scan_topic")?;
        let scan_topic = (!scan_topic.is_empty()).then(|| scan_topic.to_owned());
        let scan_stamp_ns = r.i64("scan_stamp_ns")?;
        let pose = <Waypoint as crate::record::Ros1Field>::read(&mut r, "waypoint")?;
        let mut waypoints = [Waypoint::default(); WAYPOINTS];
        for p in waypoints.iter_mut() {
            *p = <Waypoint as crate::record::Ros1Field>::read(&mut r, "waypoint")?;
        }
        let clearance = opt_f64(r.f64("clearance")?);
        let future_min_clearance = opt_f64(r.f64("future_min_clearance")?);
        let tier = Tier::from_code(r.i8("tier")?)?;
        let near_collision = match r.i8("near_collision")? {
            -1 => None,
            0 => Some(false),
            1 => Some(true),
            v => return Err(SchemaError::BadValue { context: FRAME_SCHEMA_NAME, field: "near_collision", value: v.to_string(), expected: "-1, 0 or 1" }),
        };
        let oracle = r.i8("oracle_index")?;
        let oracle_index = (oracle >= 0).then_some(oracle as u8);
        let n = r.array_len("target", 24)?;
        let target = match n {
            0 => None,
            WAYPOINTS => {
                let mut t = [Waypoint::default(); WAYPOINTS];
                for p in t.iter_mut() {
                    *p = <Waypoint as crate::record::Ros1Field>::read(&mut r, "waypoint")?;
                }
                Some(t)
            }
            found => return Err(SchemaError::BadLength { context: FRAME_SCHEMA_NAME, field: "target", expected: WAYPOINTS, found }),
        };
        let weight = opt_f64(r.f64("weight")?);
        r.finish()?;
        Ok(Self {
            bag,
            index,
            camera_topic,
            stamp_ns,
            scan_topic,
            scan_stamp_ns: (scan_stamp_ns >= 0).then_some(scan_stamp_ns),
            pose,
            waypoints,
            clearance,
            future_min_clearance,
            tier,
            near_collision,
            oracle_index,
            target,
            weight,
        })
    }

    /// The `salsa inspect frames --json` object (field set fixed by the spec).
    pub fn to_json(&self) -> serde_json::Value {
        let traj = |t: &[Waypoint; WAYPOINTS]| -> serde_json::Value { t.iter().map(|p| serde_json::json!([p.x, p.y, p.yaw])).collect() };
        serde_json::json!({
            "bag": self.bag,
            "index": self.index,
            "stamp_ns": self.stamp_ns,
            "waypoints": traj(&self.waypoints),
            "clearance": self.clearance,
            "future_min_clearance": self.future_min_clearance,
            "tier": self.tier.map(Tier::as_str),
            "near_collision": self.near_collision,
            "oracle_index": self.oracle_index,
            "target": self.target.as_ref().map(traj),
            "weight": self.weight,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(labelled: bool) -> FrameRecord {
        let wp: [Waypoint; 8] = std::array::from_fn(|i| Waypoint::new(0.4 * (i + 1) as f64, 0.01, -0.02));
        FrameRecord {
            bag: "a.bag".into(),
            index: 3,
            camera_topic: "/camera".into(),
            stamp_ns: 1_600_000_000_123,
            scan_topic: labelled.then(|| "/velodyne_points".to_owned()),
            scan_stamp_ns: labelled.then_some(1_600_000_000_100),
            pose: Waypoint::new(1.0, 2.0, 0.5),
            waypoints: wp,
            clearance: labelled.then_some(0.42),
            future_min_clearance: labelled.then_some(0.2),
            tier: labelled.then_some(Tier::SlowAvoid),
            near_collision: labelled.then_some(true),
            oracle_index: labelled.then_some(24),
            target: labelled.then_some(wp),
            weight: labelled.then_some(5.0),
        }
    }

    #[test]
    fn round_trip_labelled_and_unknown() {
        for labelled in [true, false] {
            let f = sample(labelled);
            assert_eq!(FrameRecord::decode(&f.encode()).unwrap(), f);
        }
    }

    #[test]
    fn unknown_values_are_json_null() {
        let j = sample(false).to_json();
        for k in ["clearance", "future_min_clearance", "tier", "near_collision", "oracle_index", "target", "weight"] {
            assert!(j[k].is_null(), "{k} should be null: {j}");
        }
        assert_eq!(j["waypoints"].as_array().unwrap().len(), 8);
    }

    #[test]
    fn truncated_frame_names_the_field() {
        let buf = sample(true).encode();
        let err = FrameRecord::decode(&buf[..buf.len() - 3]).unwrap_err();
        assert!(err.to_string().contains("weight"), "{err}");
    }
}
