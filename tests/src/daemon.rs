//! A real daemon on 127.0.0.1 port 0 for a test: started from a `Config`, its
//! hub exposed, shut down (and awaited) on drop of the handle's token.

use std::net::SocketAddr;
use std::time::Duration;

use tabletcal::daemon::{Config, Daemon};
use tabletcal::tablet::TabletHub;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

/// A running daemon.
#[derive(Debug)]
pub struct TestDaemon {
    /// Where it listens.
    pub addr: SocketAddr,
    /// Its tablet hub.
    pub hub: TabletHub,
    /// Cancel to shut it down.
    pub shutdown: CancellationToken,
    /// The serving task; resolves once it has shut down.
    pub task: JoinHandle<Result<(), tabletcal::daemon::DaemonError>>,
}

impl TestDaemon {
    /// Binds 127.0.0.1:0 and serves `config` there.
    pub async fn start(config: Config) -> anyhow::Result<Self> {
        Self::start_on("127.0.0.1:0".parse()?, config).await
    }

    /// Serves `config` on `addr` (a restarted daemon on the port a page knows).
    pub async fn start_on(addr: SocketAddr, config: Config) -> anyhow::Result<Self> {
        let listener = tokio::net::TcpListener::bind(addr).await?;
        let addr = listener.local_addr()?;
        let shutdown = CancellationToken::new();
        let daemon = Daemon::new(config, shutdown.clone())?;
        let hub = daemon.hub();
        let task = tokio::spawn(daemon.serve(listener));
        Ok(Self {
            addr,
            hub,
            shutdown,
            task,
        })
    }

    /// `http://127.0.0.1:PORT{path}`.
    pub fn http(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    /// `ws://127.0.0.1:PORT{path}`.
    pub fn ws(&self, path: &str) -> String {
        format!("ws://{}{path}", self.addr)
    }

    /// Waits (at most `limit`, failing the test as `what`) until exactly `n`
    /// tablets are connected to the hub.
    pub async fn wait_for_tablets(&self, n: usize, limit: Duration, what: &str) {
        let mut connected = self.hub.watch_connected();
        crate::within(limit, what, connected.wait_for(|c| *c == n))
            .await
            .expect("the hub outlives the daemon handle");
    }
}

impl Drop for TestDaemon {
    fn drop(&mut self) {
        self.shutdown.cancel();
    }
}
