//! The `tabletcal` binary: parse the command line, set up logging, dispatch.
//! Everything else lives in the library (`tabletcal::cli`).

use std::process::ExitCode;

use clap::Parser;
use tracing_subscriber::EnvFilter;

fn main() -> ExitCode {
    let cli = tabletcal::cli::Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("tabletcal=info")),
        )
        .with_writer(std::io::stderr)
        .init();
    tabletcal::cli::run(cli, &mut std::io::stdout().lock())
}
