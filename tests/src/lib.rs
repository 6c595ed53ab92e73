//! Shared helpers of the integration tests: fixture paths, deadlines, the CLI
//! run in-process, and the datasets and simulated cells of the calibration
//! tests ([`cells`]).
//! Each topic module of the test binary (`it/`) uses these instead of its own copy.

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

/// The repository's `fixtures/` folder.
pub fn fixtures_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .join("fixtures")
}

/// A path inside `fixtures/`.
pub fn fixture(relative: &str) -> PathBuf {
    fixtures_dir().join(relative)
}

/// Awaits `fut`, failing the test with `what` if it takes longer than `limit`.
/// Every wait in these tests has a deadline; none sleeps to "let a server start".
pub async fn within<T>(limit: Duration, what: &str, fut: impl Future<Output = T>) -> T {
    match tokio::time::timeout(limit, fut).await {
        Ok(value) => value,
        Err(_) => panic!("timed out after {limit:?} waiting for {what}"),
    }
}

/// Runs `tabletcal ARGS…` in-process (the real argument parser and command
/// code): its exit status and what it wrote to standard output.
pub fn cli(args: &[&str]) -> (std::process::ExitCode, String) {
    use clap::Parser;
    let argv = std::iter::once("tabletcal").chain(args.iter().copied());
    let parsed = tabletcal::cli::Cli::try_parse_from(argv).expect("arguments parse");
    let mut out = Vec::new();
    let code = tabletcal::cli::run(parsed, &mut out);
    (code, String::from_utf8(out).expect("the CLI writes UTF-8"))
}

pub mod browser;
pub mod cells;
pub mod daemon;
