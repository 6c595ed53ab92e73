//! Shared helpers of the integration tests: fixture paths, deadlines, and the
//! datasets and simulated cells of the calibration tests ([`cells`]).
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

pub mod browser;
pub mod cells;
pub mod daemon;
