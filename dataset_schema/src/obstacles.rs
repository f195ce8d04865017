//! `salsa_msgs/Obstacles`: the LiDAR points a frame's clearance was measured against, so that
//! any other trajectory (a policy's prediction) can be measured the same way later.

use crate::record::Message;
use crate::{SchemaError, SchemaResult};

pub const OBSTACLES_SCHEMA_NAME: &str = Obstacles::NAME;

crate::ros1_records! {
    /// The kept LiDAR points of a frame's scan (dataset_schema/SPEC.md, "Obstacles"), in the
    /// robot frame at the frame's time (x forward, y left, metres), within radius_m of the robot
    /// and thinned to one point per grid_m cell. Same sequence as the frame's /salsa/frames message.
    message Obstacles ("salsa_msgs/Obstacles", align 0) {
        bag: String,
        index: u32,
        stamp_ns: i64,
        radius_m: f32,
        grid_m: f32,
        x: Vec<f32>,
        y: Vec<f32>,
    }
}

impl crate::record::Invariants for Obstacles {
    fn check(&self) -> SchemaResult<()> {
        if self.x.len() != self.y.len() {
            return Err(SchemaError::BadLength { context: OBSTACLES_SCHEMA_NAME, field: "y", expected: self.x.len(), found: self.y.len() });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_mismatched_lengths() {
        let o = Obstacles { bag: "a.bag".into(), index: 3, stamp_ns: 7, radius_m: 10.0, grid_m: 0.02, x: vec![1.0, -2.5], y: vec![0.5, 3.0] };
        assert_eq!(Obstacles::decode(&o.encode()).unwrap(), o);
        let bad = Obstacles { y: vec![0.5], ..o };
        assert!(Obstacles::decode(&bad.encode()).is_err());
    }
}
