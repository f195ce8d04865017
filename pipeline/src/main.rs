//! The `salsa` command line. One file per verb under `cli/`.

mod cli;

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = cli::Cli::parse();
    // zenoh's own diagnostics (RUST_LOG=zenoh=debug, access-control decisions, ...); errors only by default.
    zenoh::init_log_from_env_or("error");
    match cli::run(args) {
        Ok(code) => code,
        // A reader that stopped reading (`salsa inspect ... | head`) is not an error.
        Err(e) if e.chain().any(|c| c.downcast_ref::<std::io::Error>().is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)) => {
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}
