//! The camera's mount estimated from the data: people the LiDAR placed on the ground, and
//! where their feet are in the image. A robust least-squares fit of the camera's pitch, roll
//! and height (and its focal length, given enough people) to those matches (`salsa
//! calibrate`).

use std::collections::BTreeMap;

use serde::Serialize;

use dataset_schema::work::Person;

use crate::config::Config;
use crate::dataset::Dataset;
use crate::error::SalsaResult;
use dataset_schema::work::CameraModel;

/// One match: the foot point of a person's box (pixels) and the ground contact the LiDAR gave
/// (base_link, m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootMatch {
    pub u: f64,
    pub v: f64,
    pub ground: [f64; 2],
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Fit {
    pub pitch_rad: f64,
    pub roll_rad: f64,
    /// The camera's height above base_link (the mount's z), m.
    pub mount_z_m: f64,
    /// Fitted only with at least `FOCAL_MIN_PEOPLE` matches; else the profile's.
    pub fx: f64,
    pub fy: f64,
    pub fitted_focal: bool,
    /// Matches used, and matches given (the rest were outliers).
    pub used: usize,
    pub given: usize,
    /// Root mean square of the image residuals of the matches used, pixels.
    pub rms_px: f64,
    /// The same, of the profile's camera model, for comparison.
    pub profile_rms_px: f64,
    pub uncertainty: Uncertainty,
}

/// How well the matches determine each parameter: one standard deviation from the fit's
/// covariance (the residuals' variance times the inverse of J^T J at the fit), for the
/// parameters fitted, and for the principal point what a fit of it as well would give.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Uncertainty {
    pub pitch_deg: f64,
    pub roll_deg: f64,
    pub mount_z_m: f64,
    /// None where the focal length was not fitted.
    pub fx: Option<f64>,
    /// The principal point is not fitted: feet rows alone cannot tell a shift of cy from a
    /// change of pitch (nor cx from yaw, which is not a parameter). These say how poorly a
    /// fit of both with the rest would determine them, and how tightly cy and pitch trade.
    pub cx_px: f64,
    pub cy_px: f64,
    pub cy_pitch_correlation: f64,
}

/// With fewer matches the focal length stays the profile's: it trades off against pitch.
pub const FOCAL_MIN_PEOPLE: usize = 40;
const HUBER_PX: f64 = 4.0;

/// Parameters: pitch, roll, mount z, fx scale (fy follows fx), and the principal point's
/// shift in x and y (pixels; only in the uncertainty analysis, never fitted).
type Params = [f64; 6];

fn project(cam: &CameraModel, p: &Params, g: [f64; 2]) -> Option<(f64, f64)> {
    let r = dataset_schema::work::mount_rotation([p[1], p[0], cam.mount_rpy[2]]);
    let d = [g[0] - cam.mount_xyz[0], g[1] - cam.mount_xyz[1], -cam.base_height_m - p[2]];
    // body = R^T d
    let b: [f64; 3] = std::array::from_fn(|j| r[0][j] * d[0] + r[1][j] * d[1] + r[2][j] * d[2]);
    if b[0] <= 0.1 {
        return None;
    }
    Some((cam.cx + p[4] - cam.fx * p[3] * b[1] / b[0], cam.cy + p[5] - cam.fy * p[3] * b[2] / b[0]))
}

fn residuals(cam: &CameraModel, p: &Params, m: &[FootMatch]) -> Vec<f64> {
    let mut out = Vec::with_capacity(2 * m.len());
    for x in m {
        match project(cam, p, x.ground) {
            Some((u, v)) => {
                out.push(u - x.u);
                out.push(v - x.v);
            }
            None => {
                out.push(1e3);
                out.push(1e3);
            }
        }
    }
    out
}

/// Gauss-Newton on Huber-weighted residuals over the parameters in `free`.
fn solve(cam: &CameraModel, start: Params, free: &[usize], m: &[FootMatch]) -> Params {
    let mut p = start;
    for _ in 0..50 {
        let r = residuals(cam, &p, m);
        let w: Vec<f64> = r.iter().map(|e| if e.abs() <= HUBER_PX { 1.0 } else { HUBER_PX / e.abs() }).collect();
        let n = free.len();
        let jac = jacobian(cam, &p, free, m, &r);
        // Normal equations (J^T W J) dx = -J^T W r, solved by Gaussian elimination.
        let mut a = vec![vec![0.0; n + 1]; n];
        for i in 0..n {
            for k in 0..n {
                a[i][k] = (0..r.len()).map(|j| w[j] * jac[i][j] * jac[k][j]).sum();
            }
            a[i][n] = -(0..r.len()).map(|j| w[j] * jac[i][j] * r[j]).sum::<f64>();
            a[i][i] += 1e-9;
        }
        for c in 0..n {
            let piv = (c..n).max_by(|&x, &y| a[x][c].abs().total_cmp(&a[y][c].abs())).expect("rows");
            a.swap(c, piv);
            if a[c][c].abs() < 1e-15 {
                return p;
            }
            let pivot = a[c].clone();
            for (r, row) in a.iter_mut().enumerate() {
                if r != c {
                    let f = row[c] / pivot[c];
                    for (x, p) in row.iter_mut().zip(&pivot).skip(c) {
                        *x -= f * p;
                    }
                }
            }
        }
        let mut step = 0.0f64;
        for (k, &i) in free.iter().enumerate() {
            let dx = a[k][n] / a[k][k];
            p[i] += dx;
            step = step.max(dx.abs());
        }
        if step < 1e-10 {
            break;
        }
    }
    p
}

/// d residuals / d parameter, one row per parameter in `free`, by forward differences.
fn jacobian(cam: &CameraModel, p: &Params, free: &[usize], m: &[FootMatch], r: &[f64]) -> Vec<Vec<f64>> {
    free.iter()
        .map(|&i| {
            let h = match i {
                2 => 1e-4,
                4 | 5 => 1e-3,
                _ => 1e-6,
            };
            let mut q = *p;
            q[i] += h;
            residuals(cam, &q, m).iter().zip(r).map(|(a, b)| (a - b) / h).collect()
        })
        .collect()
}

/// The inverse of a small symmetric positive definite matrix by Gauss-Jordan elimination;
/// None when it is singular (a parameter the matches do not determine).
fn inverse(mut a: Vec<Vec<f64>>) -> Option<Vec<Vec<f64>>> {
    let n = a.len();
    let scale = (0..n).map(|i| a[i][i].abs()).fold(0.0, f64::max).max(1e-300);
    let mut inv: Vec<Vec<f64>> = (0..n).map(|i| (0..n).map(|j| f64::from(u8::from(i == j))).collect()).collect();
    for c in 0..n {
        let piv = (c..n).max_by(|&x, &y| a[x][c].abs().total_cmp(&a[y][c].abs()))?;
        if a[piv][c].abs() < 1e-12 * scale {
            return None;
        }
        a.swap(c, piv);
        inv.swap(c, piv);
        let d = a[c][c];
        for j in 0..n {
            a[c][j] /= d;
            inv[c][j] /= d;
        }
        for r in 0..n {
            if r != c {
                let f = a[r][c];
                for j in 0..n {
                    a[r][j] -= f * a[c][j];
                    inv[r][j] -= f * inv[c][j];
                }
            }
        }
    }
    Some(inv)
}

/// The covariance of the parameters in `free` at `p`: sigma^2 (J^T J)^-1, sigma^2 the mean
/// square residual over the degrees of freedom left; None where J^T J is singular.
fn covariance(cam: &CameraModel, p: &Params, free: &[usize], m: &[FootMatch]) -> Option<Vec<Vec<f64>>> {
    let r = residuals(cam, p, m);
    let jac = jacobian(cam, p, free, m, &r);
    let dof = r.len().saturating_sub(free.len()).max(1);
    let sigma2 = r.iter().map(|e| e * e).sum::<f64>() / dof as f64;
    let jtj = (0..free.len()).map(|i| (0..free.len()).map(|k| jac[i].iter().zip(&jac[k]).map(|(a, b)| a * b).sum()).collect()).collect();
    Some(inverse(jtj)?.into_iter().map(|row| row.into_iter().map(|v| v * sigma2).collect()).collect())
}

fn uncertainty(cam: &CameraModel, p: &Params, free: &[usize], m: &[FootMatch]) -> Uncertainty {
    let sd = |c: &Option<Vec<Vec<f64>>>, k: usize| c.as_ref().map_or(f64::INFINITY, |c| c[k][k].max(0.0).sqrt());
    let fitted = covariance(cam, p, free, m);
    let all = covariance(cam, p, &[0, 1, 2, 3, 4, 5], m);
    let correlation = all.as_ref().map_or(1.0, |c| c[5][0] / (c[5][5] * c[0][0]).sqrt().max(1e-300));
    Uncertainty {
        pitch_deg: sd(&fitted, 0).to_degrees(),
        roll_deg: sd(&fitted, 1).to_degrees(),
        mount_z_m: sd(&fitted, 2),
        fx: free.contains(&3).then(|| sd(&fitted, 3) * cam.fx),
        cx_px: sd(&all, 4),
        cy_px: sd(&all, 5),
        cy_pitch_correlation: correlation,
    }
}

fn rms(r: &[f64]) -> f64 {
    if r.is_empty() {
        return f64::NAN;
    }
    (r.iter().map(|e| e * e).sum::<f64>() / r.len() as f64).sqrt()
}

/// Fits the camera of `cam` (the profile's, the starting point) to the matches: first on
/// all, then again without the matches whose residual is beyond 3 median absolute deviations
/// (other objects, occlusions, boxes cut by the image edge).
pub fn fit(cam: &CameraModel, matches: &[FootMatch]) -> Option<Fit> {
    if matches.len() < 5 {
        return None;
    }
    let start: Params = [cam.mount_rpy[1], cam.mount_rpy[0], cam.mount_xyz[2], 1.0, 0.0, 0.0];
    let focal = matches.len() >= FOCAL_MIN_PEOPLE;
    let free: &[usize] = if focal { &[0, 1, 2, 3] } else { &[0, 1, 2] };
    let first = solve(cam, start, free, matches);
    let r = residuals(cam, &first, matches);
    let per_match: Vec<f64> = r.chunks(2).map(|c| c[0].hypot(c[1])).collect();
    let mut sorted = per_match.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let mut dev: Vec<f64> = sorted.iter().map(|e| (e - median).abs()).collect();
    dev.sort_by(f64::total_cmp);
    let mad = dev[dev.len() / 2].max(0.5);
    let inliers: Vec<FootMatch> = matches.iter().zip(&per_match).filter(|(_, &e)| e <= median + 3.0 * 1.4826 * mad).map(|(m, _)| *m).collect();
    if inliers.len() < 5 {
        return None;
    }
    let p = solve(cam, first, free, &inliers);
    Some(Fit {
        pitch_rad: p[0],
        roll_rad: p[1],
        mount_z_m: p[2],
        fx: cam.fx * p[3],
        fy: cam.fy * p[3],
        fitted_focal: focal,
        used: inliers.len(),
        given: matches.len(),
        rms_px: rms(&residuals(cam, &p, &inliers)),
        profile_rms_px: rms(&residuals(cam, &start, &inliers)),
        uncertainty: uncertainty(cam, &p, free, &inliers),
    })
}

/// The LiDAR-placed people of one frame's people whose boxes the
/// edges of a `width` x `height` image do not cut, each with their ground contact pixel.
pub fn people_matches(people: &[Person], width: u32, height: u32) -> Vec<FootMatch> {
    let mut out = Vec::new();
    for person in people {
        if person.ground_source.as_deref() != Some("lidar") {
            continue;
        }
        let (n, Some(g)) = (person.r#box, person.ground) else { continue };
        if n[3] >= height as f64 - 2.0 || n[0] <= 1.0 || n[2] >= width as f64 - 1.0 {
            continue;
        }
        // The contact pixel the worker found (the feet); datasets from before it had only the
        // box, whose bottom detectors place a few percent of a person's height off the feet.
        let (u, v) = person.contact_px.map_or(((n[0] + n[2]) / 2.0, n[3]), |c| (c[0], c[1]));
        out.push(FootMatch { u, v, ground: g });
    }
    out
}

/// Per robot, the LiDAR-placed people of a built dataset (`people_matches` of every frame).
pub fn lidar_matches(ds: &Dataset, config: &Config) -> SalsaResult<BTreeMap<String, Vec<FootMatch>>> {
    let robots: BTreeMap<&str, &str> = ds.metadata().bags.iter().map(|b| (b.name.as_str(), b.robot.as_str())).collect();
    let mut matches: BTreeMap<String, Vec<FootMatch>> = BTreeMap::new();
    for (n, f) in ds.frames().enumerate() {
        // Reading each frame's people record maps the pages around it: let them go.
        ds.release_resident_after(n as u64);
        let Some(people) = ds.people(f)? else { continue };
        let robot = robots.get(f.record.bag.as_str()).copied().unwrap_or("");
        let Some(p) = config.profile(robot) else { continue };
        let found = people_matches(&people.people, p.camera.width, p.camera.height);
        matches.entry(robot.to_owned()).or_default().extend(found);
    }
    Ok(matches)
}

/// The image row of a ground point `distance` m straight ahead of the camera, through the
/// profile's camera (`fit` None) or the fitted one.
pub fn foot_row(cam: &CameraModel, fit: Option<&Fit>, distance: f64) -> Option<f64> {
    let p: Params = match fit {
        Some(f) => [f.pitch_rad, f.roll_rad, f.mount_z_m, f.fx / cam.fx, 0.0, 0.0],
        None => [cam.mount_rpy[1], cam.mount_rpy[0], cam.mount_xyz[2], 1.0, 0.0, 0.0],
    };
    let yaw = cam.mount_rpy[2];
    project(cam, &p, [cam.mount_xyz[0] + distance * yaw.cos(), cam.mount_xyz[1] + distance * yaw.sin()]).map(|(_, v)| v)
}

/// The config fragment that makes `salsa build --config` use the fit.
pub fn config_fragment(robot: &str, cam: &CameraModel, f: &Fit) -> String {
    let [x, y, _] = cam.mount_xyz;
    let yaw = cam.mount_rpy[2];
    format!(
        "# salsa calibrate: {} of {} people, residual {:.2} px (the profile's {:.2} px)\n[robot.{robot}.camera]\nfx = {:.3}\nfy = {:.3}\nmount = {{ xyz = [{x}, {y}, {:.4}], rpy = [{:.6}, {:.6}, {yaw}] }}\n",
        f.used, f.given, f.rms_px, f.profile_rms_px, f.fx, f.fy, f.mount_z_m, f.roll_rad, f.pitch_rad
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The jackal profile's camera: 1280x720, fx 640, mount 0.45 m up and level.
    fn camera() -> CameraModel {
        crate::config::Robots::default().jackal.camera_model("profile", "profile")
    }

    #[test]
    fn recovers_a_pitched_higher_camera_from_exact_matches_with_outliers() {
        let assumed = camera();
        let truth: Params = [3f64.to_radians(), 0.5f64.to_radians(), 0.55, 1.0, 0.0, 0.0];
        let mut matches = Vec::new();
        for i in 0..30 {
            let g = [2.0 + 0.25 * i as f64, -2.0 + 0.13 * (i * 7 % 30) as f64];
            let (u, v) = project(&assumed, &truth, g).unwrap();
            matches.push(FootMatch { u, v, ground: g });
        }
        matches.push(FootMatch { u: 100.0, v: 700.0, ground: [3.0, 0.0] }); // a wrong match
        let f = fit(&assumed, &matches).unwrap();
        assert!((f.pitch_rad - truth[0]).abs() < 1e-4 && (f.roll_rad - truth[1]).abs() < 1e-4 && (f.mount_z_m - 0.55).abs() < 1e-3, "{f:?}");
        assert_eq!((f.used, f.given), (30, 31));
        assert!(f.rms_px < 0.01 && f.profile_rms_px > 10.0);
        let cfg = config_fragment("jackal", &assumed, &f);
        assert!(cfg.contains("[robot.jackal.camera]") && cfg.contains("mount = { xyz = [0.25, 0, 0.55"), "{cfg}");
    }

    /// Feet rows with a pixel of noise: each fitted parameter's standard deviation is small
    /// and covers the truth; the principal point's row would be determined far worse,
    /// because it trades almost one for one with the pitch.
    #[test]
    fn says_how_well_the_matches_determine_each_parameter() {
        let assumed = camera();
        let truth: Params = [2f64.to_radians(), -0.3f64.to_radians(), 0.5, 1.05, 0.0, 0.0];
        let mut noise = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            noise ^= noise << 13;
            noise ^= noise >> 7;
            noise ^= noise << 17;
            (noise % 2001) as f64 / 1000.0 - 1.0 // uniform in [-1, 1] px
        };
        let mut matches = Vec::new();
        for i in 0..60 {
            let g = [3.0 + 0.2 * i as f64, -3.0 + 0.1 * (i * 13 % 60) as f64];
            let (u, v) = project(&assumed, &truth, g).unwrap();
            matches.push(FootMatch { u: u + next(), v: v + next(), ground: g });
        }
        let f = fit(&assumed, &matches).unwrap();
        let s = &f.uncertainty;
        assert!(f.fitted_focal && s.fx.is_some(), "{f:?}");
        for (what, got, want, sd) in [
            ("pitch", f.pitch_rad.to_degrees(), truth[0].to_degrees(), s.pitch_deg),
            ("roll", f.roll_rad.to_degrees(), truth[1].to_degrees(), s.roll_deg),
            ("z", f.mount_z_m, truth[2], s.mount_z_m),
            ("fx", f.fx, truth[3] * assumed.fx, s.fx.unwrap()),
        ] {
            assert!(sd > 0.0 && sd.is_finite() && (got - want).abs() <= 4.0 * sd, "{what}: {got} against {want}, sd {sd}");
        }
        assert!(s.pitch_deg < 0.2 && s.mount_z_m < 0.02, "{s:?}");
        assert!(s.cy_px > 5.0 * (s.pitch_deg.to_radians() * assumed.fy), "{s:?}");
        assert!(s.cy_pitch_correlation.abs() > 0.9, "{s:?}");
    }
}
