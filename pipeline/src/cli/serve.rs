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
    /// Zenoh mode: peer, or client of a router (`--connect ROUTER`); a router does not relay
    /// between two of its peers, so behind a router use client.
    #[arg(long, default_value = "peer", value_parser = ["peer", "client"])]
    pub mode: String,
    /// TOML with [serve]: threads (streaming answers at once; 0 = four per core), queue (how
    /// many more may wait; beyond that a query gets a "server busy" error reply),
    /// default_limit and max_limit (of a filter's limit, and of what a wildcard may match).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

pub fn run(a: ServeArgs) -> anyhow::Result<ExitCode> {
    if a.name.is_some() && a.datasets.len() > 1 {
        anyhow::bail!("--name names one dataset; {} were given", a.datasets.len());
    }
    let config = super::load_config(a.config.as_deref())?.serve;
    let mut served = Vec::new();
    for d in &a.datasets {
        let s = salsa::serve::Served::open(d, a.name.as_deref())?.with_limits(config.default_limit, config.max_limit);
        eprintln!("serving {} as salsa/{}/**: {} frames, {} pairs", d.display(), s.name, s.frame_count(), s.pair_count());
        served.push(Arc::new(s));
    }
    let mut names: Vec<&str> = served.iter().map(|s| s.name.as_str()).collect();
    names.sort();
    if names.windows(2).any(|w| w[0] == w[1]) {
        anyhow::bail!("two datasets have the same name; serve them apart or give --name");
    }
    let pool = Arc::new(salsa::serve::StreamPool::new(config.threads(), config.queue));
    // A client reaches the network through its router only: it listens on nothing.
    let listen = if a.mode == "client" { Vec::new() } else { a.listen.clone() };
    let zenoh = salsa::net::zenoh_config(&a.mode, &listen, &a.connect, a.zenoh_config.as_deref())?;
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let listen = if listen.is_empty() { a.connect.join(", ") } else { listen.join(", ") };
    let threads = pool.thread_count();
    runtime.block_on(salsa::serve::serve(served, zenoh, pool.clone(), |zid| {
        eprintln!("ready: zenoh {zid} listening on {listen}; {threads} streaming threads, queue {}", config.queue)
    }))?;
    let busy = pool.overloaded.load(std::sync::atomic::Ordering::Relaxed);
    if busy > 0 {
        eprintln!("{busy} queries were answered \"server busy\"");
    }
    Ok(ExitCode::SUCCESS)
}
