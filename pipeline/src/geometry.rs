//! Rigid transforms, poses in the plane, and the clearance of a trajectory against points.

use std::f64::consts::PI;

use dataset_schema::{Waypoint, WAYPOINTS};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quat {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Quat {
    pub const IDENTITY: Quat = Quat { x: 0.0, y: 0.0, z: 0.0, w: 1.0 };

    /// Heading about z (ZYX Euler yaw).
    pub fn yaw(&self) -> f64 {
        (2.0 * (self.w * self.z + self.x * self.y)).atan2(1.0 - 2.0 * (self.y * self.y + self.z * self.z))
    }

    pub fn normalized(self) -> Quat {
        let n = (self.x * self.x + self.y * self.y + self.z * self.z + self.w * self.w).sqrt();
        if !n.is_finite() || n < 1e-12 {
            return Quat::IDENTITY;
        }
        Quat { x: self.x / n, y: self.y / n, z: self.z / n, w: self.w / n }
    }

    /// The Hamilton product `self * o`: rotating by it is rotating by `o`, then by `self`.
    pub fn hamilton(self, o: Quat) -> Quat {
        Quat {
            w: self.w * o.w - self.x * o.x - self.y * o.y - self.z * o.z,
            x: self.w * o.x + self.x * o.w + self.y * o.z - self.z * o.y,
            y: self.w * o.y - self.x * o.z + self.y * o.w + self.z * o.x,
            z: self.w * o.z + self.x * o.y - self.y * o.x + self.z * o.w,
        }
    }

    /// The rotation matrix, row-major.
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        let Quat { x, y, z, w } = *self;
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ]
    }
}

/// A rigid transform taking points of a child frame into its parent frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid3 {
    pub rotation: Quat,
    pub translation: [f64; 3],
}

impl Rigid3 {
    pub fn identity() -> Self {
        Self { rotation: Quat::IDENTITY, translation: [0.0; 3] }
    }

    pub fn from_translation(t: [f64; 3]) -> Self {
        Self { rotation: Quat::IDENTITY, translation: t }
    }

    /// `self * child`: first `child`, then `self`.
    pub fn compose(&self, child: &Rigid3) -> Rigid3 {
        let t = self.apply(child.translation);
        Rigid3 { rotation: self.rotation.hamilton(child.rotation).normalized(), translation: t }
    }

    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let m = self.rotation.matrix();
        let t = self.translation;
        [
            m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2] + t[0],
            m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2] + t[1],
            m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2] + t[2],
        ]
    }
}

/// Wraps an angle to [-pi, pi).
pub fn wrap_angle(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w >= PI {
        -PI
    } else {
        w
    }
}

/// A pose in the plane (the odometry frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

impl Pose2 {
    /// Linear in x and y, yaw along the shorter arc.
    pub fn interpolate(a: &Pose2, b: &Pose2, s: f64) -> Pose2 {
        let dyaw = wrap_angle(b.yaw - a.yaw);
        Pose2 { x: a.x + (b.x - a.x) * s, y: a.y + (b.y - a.y) * s, yaw: wrap_angle(a.yaw + dyaw * s) }
    }

    /// `other` expressed in the robot frame at `self` (x forward, y left, yaw relative).
    pub fn relative(&self, other: &Pose2) -> Waypoint {
        let (s, c) = self.yaw.sin_cos();
        let dx = other.x - self.x;
        let dy = other.y - self.y;
        Waypoint { x: c * dx + s * dy, y: -s * dx + c * dy, yaw: wrap_angle(other.yaw - self.yaw) }
    }

    /// The 2-D transform taking points of the robot frame at `from` into the robot frame at
    /// `self`: returns (cos, sin, tx, ty) with p' = R p + t.
    pub fn motion_from(&self, from: &Pose2) -> (f64, f64, f64, f64) {
        let rel = self.relative(from);
        let (s, c) = rel.yaw.sin_cos();
        (c, s, rel.x, rel.y)
    }
}

/// Points on the plane, stored as two arrays so the distance loop vectorizes.
#[derive(Debug, Default, Clone)]
pub struct PlanePoints {
    pub xs: Vec<f32>,
    pub ys: Vec<f32>,
}

impl PlanePoints {
    /// The points within `radius` of the origin, one per `grid` cell (the first in order;
    /// grid 0 keeps them all), kept in their original order.
    pub fn thinned(&self, radius: f32, grid: f32) -> PlanePoints {
        let mut seen = std::collections::HashSet::new();
        let mut out = PlanePoints { xs: Vec::new(), ys: Vec::new() };
        for (&x, &y) in self.xs.iter().zip(&self.ys) {
            if x * x + y * y > radius * radius {
                continue;
            }
            if grid > 0.0 && !seen.insert(((x / grid).floor() as i32, (y / grid).floor() as i32)) {
                continue;
            }
            out.push(x, y);
        }
        out
    }

    pub fn len(&self) -> usize {
        self.xs.len()
    }
    pub fn is_empty(&self) -> bool {
        self.xs.is_empty()
    }
    pub fn push(&mut self, x: f32, y: f32) {
        self.xs.push(x);
        self.ys.push(y);
    }
}

/// Smallest squared distance from (x, y) to any point, in f32 (the points' own precision).
fn min_sq_distance(xs: &[f32], ys: &[f32], x: f32, y: f32) -> f32 {
    // Eight independent minima let the compiler keep the loop in vector registers.
    let mut best = [f32::INFINITY; 8];
    let n = xs.len() / 8 * 8;
    for (cx, cy) in xs[..n].chunks_exact(8).zip(ys[..n].chunks_exact(8)) {
        for l in 0..8 {
            let dx = cx[l] - x;
            let dy = cy[l] - y;
            best[l] = best[l].min(dx * dx + dy * dy);
        }
    }
    let mut m = best.iter().copied().fold(f32::INFINITY, f32::min);
    for i in n..xs.len() {
        let dx = xs[i] - x;
        let dy = ys[i] - y;
        m = m.min(dx * dx + dy * dy);
    }
    m
}

/// c(tau, P): the smallest 2-D distance between any waypoint and any point. `None` when
/// there are no points (no obstacle within range: the clearance is unbounded).
pub fn clearance(traj: &[Waypoint; WAYPOINTS], pts: &PlanePoints) -> Option<f64> {
    if pts.is_empty() {
        return None;
    }
    let mut best = f32::INFINITY;
    for w in traj {
        best = best.min(min_sq_distance(&pts.xs, &pts.ys, w.x as f32, w.y as f32));
    }
    Some((best as f64).sqrt())
}

/// Candidate k of the oracle: candidate 0 is the trajectory itself; k = 1..=n rotate every
/// waypoint about the robot's origin by -90 deg + (k-1) * 180 deg / (n-1).
pub fn oracle_candidate(traj: &[Waypoint; WAYPOINTS], k: usize, n: usize) -> [Waypoint; WAYPOINTS] {
    if k == 0 {
        return *traj;
    }
    let theta = (-90.0 + (k - 1) as f64 * 180.0 / (n - 1) as f64).to_radians();
    let (s, c) = theta.sin_cos();
    std::array::from_fn(|i| {
        let w = traj[i];
        Waypoint { x: c * w.x - s * w.y, y: s * w.x + c * w.y, yaw: wrap_angle(w.yaw + theta) }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_is_half_open() {
        assert_eq!(wrap_angle(PI), -PI);
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_angle(-PI) + PI).abs() < 1e-12);
    }

    #[test]
    fn yaw_interpolates_along_the_shorter_arc() {
        let a = Pose2 { x: 0.0, y: 0.0, yaw: 3.0 };
        let b = Pose2 { x: 2.0, y: 0.0, yaw: -3.0 };
        let m = Pose2::interpolate(&a, &b, 0.5);
        assert!((m.yaw.abs() - PI).abs() < 1e-9, "{}", m.yaw);
        assert!((m.x - 1.0).abs() < 1e-12);
    }

    #[test]
    fn relative_pose_is_in_the_robot_frame() {
        let robot = Pose2 { x: 1.0, y: 1.0, yaw: PI / 2.0 };
        let ahead = Pose2 { x: 1.0, y: 3.0, yaw: PI / 2.0 };
        let w = robot.relative(&ahead);
        assert!((w.x - 2.0).abs() < 1e-12 && w.y.abs() < 1e-12 && w.yaw.abs() < 1e-12);
    }

    #[test]
    fn clearance_is_min_over_waypoints_and_points() {
        let traj: [Waypoint; 8] = std::array::from_fn(|i| Waypoint::new(i as f64 + 1.0, 0.0, 0.0));
        let mut pts = PlanePoints::default();
        for i in 0..37 {
            pts.push(10.0 + i as f32, 5.0);
        }
        pts.push(4.0, 0.25);
        assert!((clearance(&traj, &pts).unwrap() - 0.25).abs() < 1e-6);
        assert_eq!(clearance(&traj, &PlanePoints::default()), None);
    }

    #[test]
    fn oracle_candidates_span_minus_to_plus_ninety() {
        let traj: [Waypoint; 8] = std::array::from_fn(|_| Waypoint::new(1.0, 0.0, 0.0));
        let first = oracle_candidate(&traj, 1, 24);
        let last = oracle_candidate(&traj, 24, 24);
        assert!((first[0].y + 1.0).abs() < 1e-12, "{:?}", first[0]);
        assert!((last[0].y - 1.0).abs() < 1e-12);
        assert!((last[0].yaw - PI / 2.0).abs() < 1e-12);
    }
}
