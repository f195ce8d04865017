//! `salsa config`: the effective configuration (defaults, or --config over them).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;

/// Print the effective configuration: every constant of the semantics and the robot
/// profiles. Save it as a starting point for --config.
#[derive(Debug, Args)]
pub struct ConfigArgs {
    /// TOML file to merge over the defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// JSON instead of TOML.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: ConfigArgs) -> anyhow::Result<ExitCode> {
    let c = super::load_config(a.config.as_deref())?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&c)?);
    } else {
        print!("{}", toml::to_string_pretty(&c)?);
    }
    Ok(ExitCode::SUCCESS)
}
