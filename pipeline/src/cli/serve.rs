//! `salsa serve`: datasets over zenoh queries.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use clap::Args;

/// Serve datasets over zenoh: `salsa/<name>/pair/<pair_id>`, `salsa/<name>/frame/<bag>/<index>`
/// and `salsa/<name>/pairs?kind=..;category=..;attribute=..;tier=..;bag=..;limit=..;offset=..`
/// (dataset_schema/SPEC.md, "Serving"). <name> is the dataset folder's name unless --name
/// says otherwise. Runs until Ctrl-C or SIGTERM.
#[derive(Debug, Args)]
pub struct ServeArgs {
    #[arg(required = true)]
    pub datasets: Vec<PathBuf>,
    /// Endpoint to listen on.
    #[arg(long, default_value = "tcp/127.0.0.1:7448")]
    pub listen: Vec<String>,
    /// Endpoints to connect to (a router).
    #[arg(long)]
    pub connect: Vec<String>,
    /// The key-space name of the dataset (only with one dataset).
    #[arg(long)]
    pub name: Option<String>,
    /// A zenoh JSON5 configuration file (TLS, authentication, access control).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
}

pub fn run(a: ServeArgs) -> anyhow::Result<ExitCode> {
    if a.name.is_some() && a.datasets.len() > 1 {
        anyhow::bail!("--name names one dataset; {} were given", a.datasets.len());
    }
    let mut served = Vec::new();
    for d in &a.datasets {
        let s = salsa::serve::Served::open(d, a.name.as_deref())?;
        eprintln!("serving {} as salsa/{}/**: {} frames, {} pairs", d.display(), s.name, s.frame_count(), s.pair_count());
        served.push(Arc::new(s));
    }
    let mut names: Vec<&str> = served.iter().map(|s| s.name.as_str()).collect();
    names.sort();
    if names.windows(2).any(|w| w[0] == w[1]) {
        anyhow::bail!("two datasets have the same name; serve them apart or give --name");
    }
    let config = salsa::net::zenoh_config("peer", &a.listen, &a.connect, a.zenoh_config.as_deref())?;
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let listen = a.listen.join(", ");
    runtime.block_on(salsa::serve::serve(served, config, |zid| eprintln!("ready: zenoh {zid} listening on {listen}")))?;
    Ok(ExitCode::SUCCESS)
}
