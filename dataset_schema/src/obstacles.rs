//! `salsa_msgs/Obstacles`: the LiDAR points a frame's clearance was measured against, so that
//! any other trajectory (a policy's prediction) can be measured the same way later.

use crate::{Ros1Reader, Ros1Writer, SchemaResult};

pub const OBSTACLES_SCHEMA_NAME: &str = "salsa_msgs/Obstacles";

pub const OBSTACLES_SCHEMA: &str = "\
# The kept LiDAR points of a frame's scan (dataset_schema/SPEC.md, \"Obstacles\"), in the
# robot frame at the frame's time (x forward, y left, metres), within radius_m of the robot
# and thinned to one point per grid_m cell. Same sequence as the frame's /salsa/frames message.
string bag
uint32 index
int64 stamp_ns
float32 radius_m
float32 grid_m
float32[] x
float32[] y
";

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Obstacles {
    pub bag: String,
    pub index: u32,
    pub stamp_ns: i64,
    pub radius_m: f32,
    pub grid_m: f32,
    pub xs: Vec<f32>,
    pub ys: Vec<f32>,
}

impl Obstacles {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Ros1Writer::with_capacity(64 + 8 * self.xs.len());
        w.string(&self.bag);
        w.u32(self.index);
        w.i64(self.stamp_ns);
        w.f32(self.radius_m);
        w.f32(self.grid_m);
        w.f32_array(&self.xs);
        w.f32_array(&self.ys);
        w.into_inner()
    }

    pub fn decode(data: &[u8]) -> SchemaResult<Self> {
        let mut r = Ros1Reader::new(data, OBSTACLES_SCHEMA_NAME);
        let bag = r.string("bag")?.to_owned();
        let index = r.u32("index")?;
        let stamp_ns = r.i64("stamp_ns")?;
        let radius_m = r.f32("radius_m")?;
        let grid_m = r.f32("grid_m")?;
        let xs = r.f32_array("x")?;
        let ys = r.f32_array("y")?;
        if xs.len() != ys.len() {
            return Err(crate::SchemaError::BadLength { context: OBSTACLES_SCHEMA_NAME, field: "y", expected: xs.len(), found: ys.len() });
        }
        r.finish()?;
        Ok(Self { bag, index, stamp_ns, radius_m, grid_m, xs, ys })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_mismatched_lengths() {
        let o = Obstacles { bag: "a.bag".into(), index: 3, stamp_ns: 7, radius_m: 10.0, grid_m: 0.02, xs: vec![1.0, -2.5], ys: vec![0.5, 3.0] };
        assert_eq!(Obstacles::decode(&o.encode()).unwrap(), o);
        let bad = Obstacles { ys: vec![0.5], ..o };
        assert!(Obstacles::decode(&bad.encode()).is_err());
    }
}
