//! Verbs of the `salsa` command, one file each.

mod build;
mod calibrate;
mod config;
mod eval;
mod export;
mod fetch;
mod inspect;
mod label;
mod report;
mod router;
mod serve;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// salsa: counterfactual datasets for socially aware robot navigation.
#[derive(Debug, Parser)]
#[command(name = "salsa", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    Label(label::LabelArgs),
    Build(build::BuildArgs),
    Calibrate(calibrate::CalibrateArgs),
    Export(export::ExportArgs),
    Inspect(inspect::InspectArgs),
    Config(config::ConfigArgs),
    Router(router::RouterArgs),
    Report(report::ReportArgs),
    Eval(eval::EvalArgs),
    Serve(serve::ServeArgs),
    Fetch(fetch::FetchArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Label(a) => label::run(a),
        Command::Build(a) => build::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Export(a) => export::run(a),
        Command::Inspect(a) => inspect::run(a),
        Command::Config(a) => config::run(a),
        Command::Router(a) => router::run(a),
        Command::Report(a) => report::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Serve(a) => serve::run(a),
        Command::Fetch(a) => fetch::run(a),
    }
}

/// Loads `--config FILE` over the defaults.
pub fn load_config(path: Option<&std::path::Path>) -> anyhow::Result<salsa::config::Config> {
    use anyhow::Context;
    Ok(match path {
        None => salsa::config::Config::default(),
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading config {}", p.display()))?;
            salsa::config::Config::from_toml(&text).with_context(|| format!("config {}", p.display()))?
        }
    })
}

/// The Python interpreter that has `salsa_workers`: `[build] python`, else `$SALSA_PYTHON`,
/// else the project's `.venv` beside this binary, else `python3`.
pub fn python(config: &salsa::config::Config) -> std::path::PathBuf {
    if !config.build.python.is_empty() {
        return config.build.python.clone().into();
    }
    if let Ok(p) = std::env::var("SALSA_PYTHON") {
        return p.into();
    }
    // target/release/salsa -> the project's .venv
    if let Ok(exe) = std::env::current_exe() {
        if let Some(root) = exe.parent().and_then(std::path::Path::parent).and_then(std::path::Path::parent) {
            let venv = root.join(".venv/bin/python");
            if venv.exists() {
                return venv;
            }
        }
    }
    "python3".into()
}
