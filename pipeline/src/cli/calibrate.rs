//! `salsa calibrate`: the camera mount estimated from a built dataset's LiDAR-placed people.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use salsa::calibrate::{config_fragment, fit, lidar_matches};
use salsa::dataset::Dataset;

/// Estimate each robot's camera pitch, roll and height (and focal length, with enough people)
/// from a built dataset: the feet of the people the LiDAR placed, against where the LiDAR
/// placed them (SPEC.md, "Relevance and ground contact"). Prints the fit with its residual and
/// the people it used; --write FILE writes the `[robot.*.camera]` settings `salsa build
/// --config` takes.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// A dataset built by `salsa build` (its people records).
    pub dataset: PathBuf,
    #[arg(long)]
    pub json: bool,
    /// Write the fitted camera settings as a config fragment to FILE.
    #[arg(long)]
    pub write: Option<PathBuf>,
    /// The config the dataset was built with (its robot profiles are the starting point).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

pub fn run(a: CalibrateArgs) -> anyhow::Result<ExitCode> {
    let config = super::load_config(a.config.as_deref())?;
    let ds = Dataset::open(&a.dataset)?;
    if !ds.is_built() {
        anyhow::bail!("{}: no pairs.mcap: calibration needs the people of a built dataset (run `salsa build` first)", a.dataset.display());
    }
    let matches = lidar_matches(&ds, &config)?;
    let mut fragments = String::new();
    let mut out = serde_json::Map::new();
    for (robot, m) in &matches {
        let p = config.profile(robot).expect("robots with matches have profiles");
        let camera = p.camera_model("config", "config");
        let Some(f) = fit(&camera, m) else {
            println!("{robot}: {} LiDAR-placed people: too few to fit", m.len());
            continue;
        };
        if a.json {
            out.insert(robot.clone(), serde_json::to_value(&f)?);
        } else {
            let s = &f.uncertainty;
            println!(
                "{robot}: pitch {:+.2} +- {:.2} deg (profile {:+.2}), roll {:+.2} +- {:.2} deg, camera height {:.3} +- {:.3} m above base_link \
                 (profile {:.3}){}; {} of {} LiDAR-placed people, residual {:.2} px (the profile's {:.2} px)",
                f.pitch_rad.to_degrees(),
                s.pitch_deg,
                p.camera.mount.rpy[1].to_degrees(),
                f.roll_rad.to_degrees(),
                s.roll_deg,
                f.mount_z_m,
                s.mount_z_m,
                p.camera.mount.xyz[2],
                match s.fx {
                    Some(sd) => format!(", fx {:.1} +- {sd:.1} (fy {:.1})", f.fx, f.fy),
                    None => format!(", focal length the profile's (fitted from {} people)", salsa::calibrate::FOCAL_MIN_PEOPLE),
                },
                f.used,
                f.given,
                f.rms_px,
                f.profile_rms_px
            );
            println!(
                "{robot}: principal point not fitted: with the rest, these matches would give cx +- {:.1} px and cy +- {:.1} px, \
                 cy trading against pitch (correlation {:+.3}); kept from the bag's CameraInfo or the profile",
                s.cx_px, s.cy_px, s.cy_pitch_correlation
            );
        }
        fragments.push_str(&config_fragment(robot, &camera, &f));
    }
    if a.json {
        println!("{}", serde_json::Value::Object(out));
    }
    if matches.is_empty() {
        println!("no LiDAR-placed people in {}: nothing to fit", a.dataset.display());
        return Ok(ExitCode::from(1));
    }
    if let Some(w) = &a.write {
        std::fs::write(w, &fragments).with_context(|| format!("writing {}", w.display()))?;
        if !a.json {
            println!("wrote {}", w.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
