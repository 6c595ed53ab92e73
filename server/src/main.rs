//! The `tabletcal` binary: parse the command line, set up logging (colours
//! only on a terminal), dispatch.
//! Everything else lives in the library (`tabletcal::cli`).

use std::io::IsTerminal;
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
        // Colours only for a person at a terminal: the log goes to stderr,
        // so a file, a pipe or journald gets plain text (and NO_COLOR is
        // honoured).
        .with_ansi(std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none())
        .init();
    tabletcal::cli::run(cli, &mut std::io::stdout().lock())
}
