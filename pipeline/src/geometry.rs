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

    /// The unit quaternion of a rotation matrix (row-major; Shepperd's method: the largest of
    /// the four diagonal combinations is the divisor, so no branch divides by a small number).
    pub fn from_matrix(m: [[f64; 3]; 3]) -> Quat {
        let trace = m[0][0] + m[1][1] + m[2][2];
        let q = if trace >= m[0][0].max(m[1][1]).max(m[2][2]) {
            let s = 2.0 * (1.0 + trace).sqrt();
            Quat { w: s / 4.0, x: (m[2][1] - m[1][2]) / s, y: (m[0][2] - m[2][0]) / s, z: (m[1][0] - m[0][1]) / s }
        } else if m[0][0] >= m[1][1] && m[0][0] >= m[2][2] {
            let s = 2.0 * (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt();
            Quat { w: (m[2][1] - m[1][2]) / s, x: s / 4.0, y: (m[0][1] + m[1][0]) / s, z: (m[0][2] + m[2][0]) / s }
        } else if m[1][1] >= m[2][2] {
            let s = 2.0 * (1.0 - m[0][0] + m[1][1] - m[2][2]).sqrt();
            Quat { w: (m[0][2] - m[2][0]) / s, x: (m[0][1] + m[1][0]) / s, y: s / 4.0, z: (m[1][2] + m[2][1]) / s }
        } else {
            let s = 2.0 * (1.0 - m[0][0] - m[1][1] + m[2][2]).sqrt();
            Quat { w: (m[1][0] - m[0][1]) / s, x: (m[0][2] + m[2][0]) / s, y: (m[1][2] + m[2][1]) / s, z: s / 4.0 }
        };
        q.normalized()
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
        self.affine().apply(p)
    }

    /// The transform as a matrix and a translation, for applying it to many points.
    pub fn affine(&self) -> Affine3 {
        Affine3 { m: self.rotation.matrix(), t: self.translation }
    }
}

/// A `Rigid3` with its rotation as a matrix: `Rigid3::apply`'s arithmetic without the
/// quaternion's conversion at every point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine3 {
    m: [[f64; 3]; 3],
    t: [f64; 3],
}

impl Affine3 {
    #[inline]
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let (m, t) = (self.m, self.t);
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
        Thinning::new(radius, grid).thin(self)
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

/// `PlanePoints::thinned` for one radius and grid, its cell bitmap kept from call to call:
/// a frame's bitmap is half a megabyte (20 m in 2 cm cells), and a fresh one a frame is
/// page faults; only the words a call set are cleared after it.
pub struct Thinning {
    radius: f32,
    grid: f32,
    /// Cells from the disc's centre to the square's edge, beyond the centre cell.
    half: i64,
    /// One bit per grid cell of the square around the disc.
    seen: Vec<u64>,
    touched: Vec<usize>,
}

impl Thinning {
    pub fn new(radius: f32, grid: f32) -> Thinning {
        let half = if grid > 0.0 { (radius / grid).ceil() as i64 + 1 } else { 0 };
        let side = (2 * half + 1) as usize;
        let seen = vec![0u64; if grid > 0.0 { (side * side).div_ceil(64) } else { 0 }];
        Thinning { radius, grid, half, seen, touched: Vec::new() }
    }

    pub fn thin(&mut self, pts: &PlanePoints) -> PlanePoints {
        let (radius, grid, half) = (self.radius, self.grid, self.half);
        let side = (2 * half + 1) as usize;
        let mut out = PlanePoints { xs: Vec::new(), ys: Vec::new() };
        for (&x, &y) in pts.xs.iter().zip(&pts.ys) {
            if x * x + y * y > radius * radius {
                continue;
            }
            if grid > 0.0 {
                let cx = (floor_i32(x / grid) as i64 + half).clamp(0, 2 * half) as usize;
                let cy = (floor_i32(y / grid) as i64 + half).clamp(0, 2 * half) as usize;
                let bit = cy * side + cx;
                let word = &mut self.seen[bit / 64];
                if *word & (1 << (bit % 64)) != 0 {
                    continue;
                }
                if *word == 0 {
                    self.touched.push(bit / 64);
                }
                *word |= 1 << (bit % 64);
            }
            out.push(x, y);
        }
        for w in self.touched.drain(..) {
            self.seen[w] = 0;
        }
        out
    }
}

/// `v.floor() as i32`, inlined (without SSE4.1 `floorf` is a library call), for |v| < 2^31.
#[inline]
pub fn floor_i32(v: f32) -> i32 {
    let t = v as i32;
    if (t as f32) > v {
        t - 1
    } else {
        t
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

/// The points bucketed in square cells, for exact nearest-point queries: a frame's clearance
/// is asked for 25 trajectories of 8 waypoints against thousands of points, and the nearest
/// point to a waypoint is almost always a few cells away.
pub struct PointGrid {
    cell: f32,
    /// Cell coordinates of the grid's first cell, and its size in cells.
    x0: i32,
    y0: i32,
    nx: i32,
    ny: i32,
    /// Points sorted by cell (row-major); cell i holds `start[i]..start[i + 1]`.
    start: Vec<u32>,
    xs: Vec<f32>,
    ys: Vec<f32>,
}

impl PointGrid {
    pub const DEFAULT_CELL_M: f32 = 0.5;

    pub fn new(pts: &PlanePoints, cell: f32) -> PointGrid {
        if pts.is_empty() {
            return PointGrid { cell, x0: 0, y0: 0, nx: 0, ny: 0, start: vec![0], xs: Vec::new(), ys: Vec::new() };
        }
        let keys: Vec<(i32, i32)> = pts.xs.iter().zip(&pts.ys).map(|(&x, &y)| (floor_i32(x / cell), floor_i32(y / cell))).collect();
        let (mut x0, mut y0, mut x1, mut y1) = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
        for &(cx, cy) in &keys {
            x0 = x0.min(cx);
            y0 = y0.min(cy);
            x1 = x1.max(cx);
            y1 = y1.max(cy);
        }
        let (nx, ny) = (x1 - x0 + 1, y1 - y0 + 1);
        let cells = nx as usize * ny as usize;
        let index: Vec<u32> = keys.iter().map(|&(cx, cy)| ((cy - y0) as usize * nx as usize + (cx - x0) as usize) as u32).collect();
        let mut start = vec![0u32; cells + 1];
        for &i in &index {
            start[i as usize + 1] += 1;
        }
        for i in 0..cells {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let (mut xs, mut ys) = (vec![0f32; pts.len()], vec![0f32; pts.len()]);
        for ((&x, &y), &i) in pts.xs.iter().zip(&pts.ys).zip(&index) {
            let slot = &mut fill[i as usize];
            xs[*slot as usize] = x;
            ys[*slot as usize] = y;
            *slot += 1;
        }
        PointGrid { cell, x0, y0, nx, ny, start, xs, ys }
    }

    /// The smallest squared distance from (x, y) to a point of cell (gx, gy), or `best` if
    /// none can be nearer than it: the cell's box is farther, or it is empty.
    #[inline]
    fn cell_min(&self, gx: i32, gy: i32, x: f32, y: f32, best: f32) -> f32 {
        let i = gy as usize * self.nx as usize + gx as usize;
        let (a, b) = (self.start[i] as usize, self.start[i + 1] as usize);
        if a == b {
            return best;
        }
        // Distance from (x, y) to the cell's box, with a margin for rounding.
        let (bx, by) = ((gx + self.x0) as f32 * self.cell, (gy + self.y0) as f32 * self.cell);
        let dx = (bx - x).max(x - (bx + self.cell)).max(0.0);
        let dy = (by - y).max(y - (by + self.cell)).max(0.0);
        if (dx * dx + dy * dy) * (1.0 - 1e-4) > best {
            return best;
        }
        best.min(min_sq_distance(&self.xs[a..b], &self.ys[a..b], x, y))
    }

    /// The smallest squared distance from (x, y) to any point, exactly as a scan of every
    /// point computes it. Cells are visited in rings of growing Chebyshev distance; after
    /// ring r every point not visited is at least r cells' width away.
    pub fn min_sq_distance(&self, x: f32, y: f32) -> f32 {
        self.min_sq_distance_below(x, y, f32::INFINITY)
    }

    /// `min_sq_distance(x, y).min(bound)`: cells no nearer than `bound` are not visited, so a
    /// bound from the waypoints already asked prunes the search.
    pub fn min_sq_distance_below(&self, x: f32, y: f32, bound: f32) -> f32 {
        let mut best = bound;
        if self.xs.is_empty() {
            return best;
        }
        let qx = floor_i32(x / self.cell) - self.x0;
        let qy = floor_i32(y / self.cell) - self.y0;
        // Beyond this ring no cell of the grid is left.
        let last = [qx, self.nx - 1 - qx, qy, self.ny - 1 - qy].iter().map(|d| d.abs()).max().expect("four") + 1;
        for r in 0..=last {
            let (gx0, gx1, gy0, gy1) = (qx - r, qx + r, qy - r, qy + r);
            for gy in gy0.max(0)..=gy1.min(self.ny - 1) {
                if gy == gy0 || gy == gy1 {
                    for gx in gx0.max(0)..=gx1.min(self.nx - 1) {
                        best = self.cell_min(gx, gy, x, y, best);
                    }
                } else {
                    for gx in [gx0, gx1] {
                        if (0..self.nx).contains(&gx) {
                            best = self.cell_min(gx, gy, x, y, best);
                        }
                    }
                }
            }
            // Unvisited points are at least r * cell away; f32 rounding of their squared
            // distance is far below the margin.
            let reach = r as f32 * self.cell;
            if best < reach * reach * (1.0 - 1e-4) {
                break;
            }
        }
        best
    }

    /// c(tau, P) as `clearance` computes it.
    pub fn clearance(&self, traj: &[Waypoint; WAYPOINTS]) -> Option<f64> {
        if self.xs.is_empty() {
            return None;
        }
        let best = traj.iter().fold(f32::INFINITY, |m, w| self.min_sq_distance_below(w.x as f32, w.y as f32, m));
        Some((best as f64).sqrt())
    }

    /// `clearance(traj)` where it is above `floor`, else `None`: the oracle keeps only a
    /// candidate clearer than the best so far, so a candidate is given up at the first
    /// waypoint that comes within `floor` of a point (the clearance only falls from there).
    pub fn clearance_above(&self, traj: &[Waypoint; WAYPOINTS], floor: f64) -> Option<f64> {
        if self.xs.is_empty() {
            return None;
        }
        let mut best = f32::INFINITY;
        for w in traj {
            best = self.min_sq_distance_below(w.x as f32, w.y as f32, best);
            if (best as f64).sqrt() <= floor {
                return None;
            }
        }
        Some((best as f64).sqrt())
    }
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
    fn the_grid_finds_exactly_what_a_scan_of_every_point_finds() {
        // A deterministic scatter: dense near the origin, sparse far out, a few far clusters.
        let mut pts = PlanePoints::default();
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 33) as f32) / (1u64 << 31) as f32
        };
        for _ in 0..5000 {
            let (r, a) = (0.3 + 29.0 * next() * next(), next() * std::f32::consts::TAU);
            pts.push(r * a.cos(), r * a.sin());
        }
        for cell in [0.1f32, 0.5, 2.0] {
            let grid = PointGrid::new(&pts, cell);
            for _ in 0..400 {
                let (x, y) = (next() * 80.0 - 40.0, next() * 80.0 - 40.0);
                let scan = min_sq_distance(&pts.xs, &pts.ys, x, y);
                assert_eq!(grid.min_sq_distance(x, y).to_bits(), scan.to_bits(), "({x}, {y}) cell {cell}");
                // A bound prunes the search and never changes what is found below it.
                for bound in [scan * 0.5, scan, scan * 1.01 + 0.01, 4.0] {
                    assert_eq!(grid.min_sq_distance_below(x, y, bound).to_bits(), scan.min(bound).to_bits(), "({x}, {y}) below {bound}");
                }
            }
            // Trajectories: a candidate's clearance is given only where it beats the floor.
            for _ in 0..100 {
                let (x0, y0, dx, dy) = (next() * 20.0 - 10.0, next() * 20.0 - 10.0, next() - 0.5, next() - 0.5);
                let traj: [Waypoint; WAYPOINTS] = std::array::from_fn(|i| Waypoint::new((x0 + dx * i as f32) as f64, (y0 + dy * i as f32) as f64, 0.0));
                let c = clearance(&traj, &pts).expect("points");
                assert_eq!(grid.clearance(&traj), Some(c));
                for floor in [0.0, c * 0.9, c, c * 1.1] {
                    assert_eq!(grid.clearance_above(&traj, floor), (c > floor).then_some(c), "floor {floor} clearance {c}");
                }
            }
        }
        let one = PlanePoints { xs: vec![25.0], ys: vec![-3.0] };
        let g = PointGrid::new(&one, 0.5);
        assert_eq!(g.min_sq_distance(0.0, 0.0), 25.0 * 25.0 + 9.0);
        assert_eq!(PointGrid::new(&PlanePoints::default(), 0.5).min_sq_distance(1.0, 1.0), f32::INFINITY);
    }

    #[test]
    fn floor_matches_the_library_floor() {
        for v in [-2.5f32, -2.0, -1e-7, 0.0, 1e-7, 0.99999994, 1.0, 3.5, -1234.75, 8_000_000.5] {
            assert_eq!(floor_i32(v), v.floor() as i32, "{v}");
        }
    }

    #[test]
    fn thinning_keeps_the_first_point_of_each_cell_within_the_radius() {
        let mut pts = PlanePoints::default();
        for (x, y) in [(0.01, 0.01), (0.015, 0.019), (-0.01, 0.01), (9.99, 0.0), (10.5, 0.0), (0.03, -0.05), (0.031, -0.041)] {
            pts.push(x, y);
        }
        let t = pts.thinned(10.0, 0.02);
        // Reused, a thinning forgets the cells of the call before.
        let mut reused = Thinning::new(10.0, 0.02);
        assert_eq!(reused.thin(&pts).xs, t.xs);
        assert_eq!(reused.thin(&pts).xs, t.xs);
        assert_eq!(t.xs, vec![0.01, -0.01, 9.99, 0.03]);
        assert_eq!(pts.thinned(10.0, 0.0).len(), 6);
    }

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
