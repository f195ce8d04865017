//! `salsa_msgs/Frame`: one labelled frame of a source bag.

use serde::{Deserialize, Serialize};

use crate::{Ros1Reader, Ros1Writer, SchemaError, SchemaResult};

/// Number of future waypoints in a trajectory.
pub const WAYPOINTS: usize = 8;

pub const FRAME_SCHEMA_NAME: &str = <FrameRecord as crate::record::Message>::NAME;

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
}

crate::ros1_records! {
    /// One labelled frame of a source bag (see dataset_schema/SPEC.md).
    /// Units: metres, radians, nanoseconds. Trajectories are in the robot frame at the frame's
    /// time: x forward, y left, yaw relative to the robot's heading, wrapped to [-pi, pi).
    message FrameRecord ("salsa_msgs/Frame", align 34) {
        @const "int8 TIER_UNKNOWN=-1";
        @const "int8 TIER_NORMAL=0";
        @const "int8 TIER_SLOW_AVOID=1";
        @const "int8 TIER_STOP=2";
        /// source bag file name
        bag: String,
        /// frame index within its bag, after dropping
        index: u32,
        /// source topic of the image
        camera_topic: String,
        /// bag record time of the image message
        stamp_ns: i64,
        /// source LiDAR topic, empty when no scan
        scan_topic: Option<String> as EmptyIsNone,
        /// record time of the scan, -1 when no scan
        scan_stamp_ns: Option<i64> as NegativeIsNone,
        /// odometry pose at stamp_ns, in the odometry frame
        pose: Waypoint,
        /// recorded future poses at stamp + i/rate, i = 1..8
        waypoints: [Waypoint; WAYPOINTS],
        /// m; NaN when unknown
        clearance: Option<f64> as NanIsNone,
        /// m; NaN when unknown
        future_min_clearance: Option<f64> as NanIsNone,
        /// TIER_*
        tier: Option<Tier> as TierCode,
        /// -1 unknown, 0 false, 1 true
        near_collision: Option<bool> as TriState,
        /// 0..24, -1 unknown
        oracle_index: Option<u8> as NegativeIsNone,
        /// 8 waypoints, or empty when unknown
        target: Option<[Waypoint; WAYPOINTS]>,
        /// NaN when unknown
        weight: Option<f64> as NanIsNone,
    }
}

impl crate::record::Invariants for FrameRecord {}

/// frames.mcap's unknowns are sentinels, fixed since 1.0: these are their codecs
/// (`record::Codec`), `None` on one side and NaN, -1 or an empty string on the other.
macro_rules! sentinel_codec {
    ($codec:ident, $t:ty, $ros:literal, $size:literal, |$w:ident, $v:ident| $write:expr, |$r:ident, $field:ident| $read:expr) => {
        impl crate::record::Codec<Option<$t>> for $codec {
            fn ros_type() -> String {
                $ros.to_owned()
            }
            fn min_size() -> usize {
                $size
            }
            fn write($v: &Option<$t>, $w: &mut Ros1Writer) {
                $write
            }
            fn read($r: &mut Ros1Reader<'_>, $field: &'static str) -> SchemaResult<Option<$t>> {
                $read
            }
        }
    };
}

/// NaN is unknown.
pub struct NanIsNone;
/// An empty string is none.
pub struct EmptyIsNone;
/// A negative value (written -1) is unknown.
pub struct NegativeIsNone;
/// `int8` -1 unknown, 0 false, 1 true.
pub struct TriState;
/// `int8` `TIER_*`.
pub struct TierCode;

sentinel_codec!(NanIsNone, f64, "float64", 8, |w, v| w.f64(v.unwrap_or(f64::NAN)), |r, field| {
    let v = r.f64(field)?;
    Ok((!v.is_nan()).then_some(v))
});
sentinel_codec!(EmptyIsNone, String, "string", 4, |w, v| w.string(v.as_deref().unwrap_or("")), |r, field| {
    let v = r.string(field)?;
    Ok((!v.is_empty()).then(|| v.to_owned()))
});
sentinel_codec!(NegativeIsNone, i64, "int64", 8, |w, v| w.i64(v.unwrap_or(-1)), |r, field| {
    let v = r.i64(field)?;
    Ok((v >= 0).then_some(v))
});
sentinel_codec!(NegativeIsNone, u8, "int8", 1, |w, v| w.i8(v.map(|i| i as i8).unwrap_or(-1)), |r, field| {
    let v = r.i8(field)?;
    Ok((v >= 0).then_some(v as u8))
});
sentinel_codec!(
    TriState,
    bool,
    "int8",
    1,
    |w, v| w.i8(match v {
        None => -1,
        Some(false) => 0,
        Some(true) => 1,
    }),
    |r, field| match r.i8(field)? {
        -1 => Ok(None),
        0 => Ok(Some(false)),
        1 => Ok(Some(true)),
        v => Err(SchemaError::BadValue { context: r.context(), field, value: v.to_string(), expected: "-1, 0 or 1" }),
    }
);
sentinel_codec!(
    TierCode,
    Tier,
    "int8",
    1,
    |w, v| w.i8(match v {
        None => -1,
        Some(Tier::Normal) => 0,
        Some(Tier::SlowAvoid) => 1,
        Some(Tier::Stop) => 2,
    }),
    |r, field| match r.i8(field)? {
        -1 => Ok(None),
        0 => Ok(Some(Tier::Normal)),
        1 => Ok(Some(Tier::SlowAvoid)),
        2 => Ok(Some(Tier::Stop)),
        v => Err(SchemaError::BadValue { context: r.context(), field, value: v.to_string(), expected: "-1, 0, 1 or 2" }),
    }
);

impl FrameRecord {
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

    /// The bytes of a labelled and an unlabelled frame as format 1.0's hand-written encoder
    /// wrote them: the declared record stores the same.
    #[test]
    fn the_declaration_stores_the_bytes_of_1_0() {
        let golden = |parts: &[&str]| parts.concat();
        let labelled = golden(&[
            "05000000612e62616703000000070000002f63616d6572617b806e8774010000100000002f76656c6f64796e655f706f",
            "696e747364806e8774010000000000000000f03f0000000000000040000000000000e03f9a9999999999d93f7b14ae47",
            "e17a843f7b14ae47e17a94bf9a9999999999e93f7b14ae47e17a843f7b14ae47e17a94bf343333333333f33f7b14ae47",
            "e17a843f7b14ae47e17a94bf9a9999999999f93f7b14ae47e17a843f7b14ae47e17a94bf00000000000000407b14ae47",
            "e17a843f7b14ae47e17a94bf34333333333303407b14ae47e17a843f7b14ae47e17a94bf67666666666606407b14ae47",
            "e17a843f7b14ae47e17a94bf9a999999999909407b14ae47e17a843f7b14ae47e17a94bfe17a14ae47e1da3f9a999999",
            "9999c93f010118080000009a9999999999d93f7b14ae47e17a843f7b14ae47e17a94bf9a9999999999e93f7b14ae47e1",
            "7a843f7b14ae47e17a94bf343333333333f33f7b14ae47e17a843f7b14ae47e17a94bf9a9999999999f93f7b14ae47e1",
            "7a843f7b14ae47e17a94bf00000000000000407b14ae47e17a843f7b14ae47e17a94bf34333333333303407b14ae47e1",
            "7a843f7b14ae47e17a94bf67666666666606407b14ae47e17a843f7b14ae47e17a94bf9a999999999909407b14ae47e1",
            "7a843f7b14ae47e17a94bf0000000000001440",
        ]);
        let unknown = golden(&[
            "05000000612e62616703000000070000002f63616d6572617b806e877401000000000000ffffffffffffffff00000000",
            "0000f03f0000000000000040000000000000e03f9a9999999999d93f7b14ae47e17a843f7b14ae47e17a94bf9a999999",
            "9999e93f7b14ae47e17a843f7b14ae47e17a94bf343333333333f33f7b14ae47e17a843f7b14ae47e17a94bf9a999999",
            "9999f93f7b14ae47e17a843f7b14ae47e17a94bf00000000000000407b14ae47e17a843f7b14ae47e17a94bf34333333",
            "333303407b14ae47e17a843f7b14ae47e17a94bf67666666666606407b14ae47e17a843f7b14ae47e17a94bf9a999999",
            "999909407b14ae47e17a843f7b14ae47e17a94bf000000000000f87f000000000000f87fffffff000000000000000000",
            "00f87f",
        ]);
        let hex = |b: Vec<u8>| b.iter().map(|x| format!("{x:02x}")).collect::<String>();
        assert_eq!(hex(sample(true).encode()), labelled);
        assert_eq!(hex(sample(false).encode()), unknown);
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
    fn a_sentinel_out_of_range_is_refused_naming_the_field() {
        let buf = sample(true).encode();
        // From the end: weight (8), target (4 + 8 waypoints of 24), oracle index, near collision, tier.
        let tier = buf.len() - 8 - (4 + 8 * 24) - 3;
        for (at, field) in [(tier, "tier"), (tier + 1, "near_collision")] {
            let mut bad = buf.clone();
            bad[at] = 7;
            let err = FrameRecord::decode(&bad).unwrap_err().to_string();
            assert!(err.contains(field) && err.contains("salsa_msgs/Frame") && err.contains('7'), "{err}");
        }
    }

    #[test]
    fn truncated_frame_names_the_field() {
        let buf = sample(true).encode();
        let err = FrameRecord::decode(&buf[..buf.len() - 3]).unwrap_err();
        assert!(err.to_string().contains("weight"), "{err}");
    }
}
