//! `salsa router`: a zenoh router for builds across hosts, for machines without `zenohd`.

use std::process::ExitCode;

use clap::Args;

/// Run a zenoh router: the orchestrator and the workers of other hosts connect to it
/// (`salsa build --workers 0 --connect ENDPOINT`, `python -m salsa_workers worker --mode
/// client --connect ENDPOINT`). The same as `zenohd --listen ENDPOINT --no-multicast-scouting`.
/// Runs until Ctrl-C or SIGTERM.
#[derive(Debug, Args)]
pub struct RouterArgs {
    /// Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long, required = true)]
    pub listen: Vec<String>,
    /// A zenoh JSON5 configuration file (TLS, access control, ...) under the settings above.
    #[arg(long)]
    pub zenoh_config: Option<std::path::PathBuf>,
}

pub fn run(a: RouterArgs) -> anyhow::Result<ExitCode> {
    let config = salsa::net::zenoh_config("router", &a.listen, &[], a.zenoh_config.as_deref())?;
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    runtime.block_on(async {
        let session = zenoh::open(config).await.map_err(|e| anyhow::anyhow!("opening the router: {e}"))?;
        eprintln!("router {} listening on {}", session.zid(), a.listen.join(", "));
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
        let _ = session.close().await;
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
}
