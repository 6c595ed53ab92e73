//! The daemon: [`Config`] in, an HTTP/WebSocket server on a listener the caller
//! bound, until the caller's [`CancellationToken`] fires. Binds nothing itself,
//! so tests bind port 0 and never race; refuses to serve a non-loopback address
//! without tokens.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use protocol::layout::{Layout, Screen};
use protocol::tablet::{InputFilter, LandmarkSize};
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::console::Console;
use crate::devices::Devices;
use crate::http::{self, Access, AppState, Limits};
use crate::session::{SessionError, SessionStore};
use crate::tablet::{HubError, TabletHub};

/// What the daemon serves and how.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// The landmarks the tablet shows, CSS px.
    pub layout: Layout,
    /// The tablet's panel: PPI and devicePixelRatio, for Δ in mm.
    pub screen: Screen,
    /// One CSS px (default) or one device px per landmark.
    pub landmark_size: LandmarkSize,
    /// Which pointer types count as contacts (pen only by default).
    pub input: InputFilter,
    /// Tokens (required on a non-loopback address) or open.
    pub access: Access,
    /// Size and connection limits.
    pub limits: Limits,
    /// Where sessions are kept (one directory each); `None` → the console
    /// refuses to record ("no data directory").
    pub data_dir: Option<PathBuf>,
    /// A name this daemon is reached by besides its address (`--public-host`):
    /// requests whose Host names neither are refused ([`http::origin`]).
    pub public_host: Option<String>,
}

impl Default for Config {
    /// The paper's set-up: 3×3 grid, Surface Pro 7, one CSS px, pen only, open
    /// (loopback), default limits.
    fn default() -> Self {
        Self {
            layout: Layout::paper(),
            screen: Screen::SURFACE_PRO_7,
            landmark_size: LandmarkSize::CssPixel,
            input: InputFilter::PEN_ONLY,
            access: Access::Open,
            limits: Limits::default(),
            data_dir: None,
            public_host: None,
        }
    }
}

/// Why the daemon could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The configuration is unusable.
    #[error("bad configuration: {0}")]
    Config(#[from] HubError),
    /// Serving a LAN address without tokens would let anyone on the network in.
    #[error("refusing to serve {0} without access tokens: only loopback addresses may be open")]
    OpenOnNetwork(SocketAddr),
    /// The data directory cannot be used.
    #[error("the data directory cannot be used: {0}")]
    DataDir(#[from] SessionError),
    /// The listener failed.
    #[error("the HTTP server failed: {0}")]
    Io(#[from] std::io::Error),
}

/// How long [`Daemon::serve`] waits, after the server stopped, for the tasks
/// the daemon spawned (a check halting the arm, the console's background
/// tasks) to end.
pub const TASK_GRACE: Duration = Duration::from_secs(10);

/// A configured daemon, before it serves: tests and the simulated cell take its
/// [`TabletHub`] first.
#[derive(Debug)]
pub struct Daemon {
    state: AppState,
    tasks: TaskTracker,
}

impl Daemon {
    /// Builds the daemon's state; `shutdown` ends [`Daemon::serve`].
    ///
    /// # Errors
    /// [`DaemonError::Config`] for a layout with duplicate ids.
    pub fn new(config: Config, shutdown: CancellationToken) -> Result<Self, DaemonError> {
        Self::with_devices(config, Devices::none(), shutdown)
    }

    /// Builds the daemon's state driving `devices` (robot, camera, guard box);
    /// `shutdown` ends [`Daemon::serve`].
    ///
    /// # Errors
    /// [`DaemonError::Config`] for a layout with duplicate ids,
    /// [`DaemonError::DataDir`] when the data directory cannot be created.
    pub fn with_devices(
        config: Config,
        devices: Devices,
        shutdown: CancellationToken,
    ) -> Result<Self, DaemonError> {
        let hub = TabletHub::new(
            config.layout,
            config.screen,
            config.landmark_size,
            config.input,
        )?;
        let store = config
            .data_dir
            .as_deref()
            .map(SessionStore::open)
            .transpose()?;
        let tasks = TaskTracker::new();
        let console = Console::start(hub.clone(), devices, store, shutdown.clone(), tasks.clone());
        Ok(Self {
            state: AppState::new(hub, console, config.access, config.limits, shutdown).with_hosts(
                http::origin::HostNames {
                    public_host: config.public_host,
                },
            ),
            tasks,
        })
    }

    /// The tablet hub (set the phase and landmark, subscribe to touches).
    pub fn hub(&self) -> TabletHub {
        self.state.hub.clone()
    }

    /// The handlers' shared state (to build a router with more routes).
    pub fn state(&self) -> AppState {
        self.state.clone()
    }

    /// Serves on `listener` until the shutdown token is cancelled; tablet
    /// sessions get a Close frame, in-flight requests finish, then the tasks
    /// the daemon spawned get [`TASK_GRACE`] to end (a running check halts
    /// the arm first).
    ///
    /// # Errors
    /// [`DaemonError::OpenOnNetwork`] for an open daemon on a non-loopback
    /// address; [`DaemonError::Io`] when the listener fails.
    pub async fn serve(self, listener: TcpListener) -> Result<(), DaemonError> {
        let addr = listener.local_addr()?;
        if !addr.ip().is_loopback() && *self.state.access == Access::Open {
            return Err(DaemonError::OpenOnNetwork(addr));
        }
        let shutdown = self.state.shutdown.clone();
        let limits = self.state.limits;
        let app = http::router(self.state);
        tracing::info!(%addr, "serving");
        http::listener::serve(listener, app, limits, shutdown).await?;
        // The shutdown token fired: every tracked task is ending.
        self.tasks.close();
        if tokio::time::timeout(TASK_GRACE, self.tasks.wait())
            .await
            .is_err()
        {
            tracing::warn!(
                left = self.tasks.len(),
                "tasks still running {TASK_GRACE:?} after shutdown"
            );
        }
        Ok(())
    }
}

/// Builds the daemon from `config` and serves on `listener` until `shutdown`.
///
/// # Errors
/// As [`Daemon::new`] and [`Daemon::serve`].
pub async fn run(
    config: Config,
    listener: TcpListener,
    shutdown: CancellationToken,
) -> Result<(), DaemonError> {
    Daemon::new(config, shutdown)?.serve(listener).await
}
