//! `salsa config`: the effective configuration (defaults, or --config over them).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;

/// Print the effective configuration: every constant of the semantics, the robot profiles,
/// the build settings and the workers' sections with every default (as the local workers'
/// Python resolves them). Save it as a starting point for --config.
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
    let mut c = super::load_config(a.config.as_deref())?;
    // The workers' sections with every default, as the workers resolve them (their one home
    // is salsa_workers.pipeline.DEFAULTS): a misspelt key is an error here as in a build.
    let workers = salsa::build::resume::worker_identity(&super::python(&c), &c.worker)?;
    // TOML has no null: keys without a value (no weights file, say) are listed instead.
    let mut unset = Vec::new();
    let mut effective = workers.effective.clone();
    if let Some(sections) = effective.as_object_mut() {
        for (section, keys) in sections.iter_mut() {
            if let Some(keys) = keys.as_object_mut() {
                unset.extend(keys.iter().filter(|(_, v)| v.is_null()).map(|(k, _)| format!("worker.{section}.{k}")));
                keys.retain(|_, v| !v.is_null());
            }
        }
        c.worker = toml::Table::try_from(sections)?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&c)?);
    } else {
        print!("{}", toml::to_string_pretty(&c)?);
        if !unset.is_empty() {
            println!("# unset (no default): {}", unset.join(", "));
        }
    }
    Ok(ExitCode::SUCCESS)
}
