//! What the handlers share ([`AppState`]) and the limits they enforce
//! ([`Limits`]). Handlers take only the parts they use, as axum sub-state
//! (`FromRef`): the console's handlers the [`Console`], the target
//! endpoint's the [`ActiveCalibration`], auth the [`Access`] policy.

use std::sync::Arc;
use std::time::Duration;

use axum::extract::FromRef;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;

use super::auth::Access;
use super::origin::HostNames;
use super::target::ActiveCalibration;
use crate::console::Console;
use crate::tablet::TabletHub;

/// Request, message and connection limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Tablet WebSocket connections served at once (one or two is normal).
    pub max_tablets: usize,
    /// Largest WebSocket message or frame, bytes.
    pub max_message_bytes: usize,
    /// Largest HTTP request body, bytes.
    pub max_body_bytes: usize,
    /// TCP connections served at once (browsers keep several open per
    /// page); beyond it the longest-idle one is closed ([`super::listener`]).
    pub max_connections: usize,
    /// TCP connections one peer address may hold at once; beyond it that
    /// peer's longest-idle one is closed.
    pub max_connections_per_peer: usize,
    /// How long a connection may take to send a request's header, from
    /// opening or from its previous response (so also the idle timeout).
    pub header_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_tablets: 4,
            max_message_bytes: protocol::tablet::MAX_MESSAGE_BYTES,
            max_body_bytes: 64 * 1024,
            max_connections: 128,
            max_connections_per_peer: 32,
            header_timeout: Duration::from_secs(10),
        }
    }
}

/// Everything the handlers share. Cheap to clone.
#[derive(Debug, Clone)]
pub struct AppState {
    /// The tablets and what they show.
    pub hub: TabletHub,
    /// Token policy.
    pub access: Arc<Access>,
    /// Limits.
    pub limits: Limits,
    /// Cancelled when the daemon shuts down: WebSocket sessions close then.
    pub shutdown: CancellationToken,
    /// The calibration the target endpoint aims with (empty until loaded).
    pub calibration: ActiveCalibration,
    /// The operator console (sessions, capture, record, calibrate, check).
    pub console: Arc<Console>,
    /// The Host names besides its own address that name this daemon.
    pub hosts: Arc<HostNames>,
    pub(super) tablet_slots: Arc<Semaphore>,
}

impl AppState {
    /// State for a daemon serving `hub` and `console` (built over the same
    /// hub) under `access` with `limits`.
    pub fn new(
        hub: TabletHub,
        console: Arc<Console>,
        access: Access,
        limits: Limits,
        shutdown: CancellationToken,
    ) -> Self {
        Self {
            console,
            hub,
            access: Arc::new(access),
            limits,
            shutdown,
            calibration: ActiveCalibration::default(),
            hosts: Arc::default(),
            tablet_slots: Arc::new(Semaphore::new(limits.max_tablets)),
        }
    }

    /// The same state answering to `hosts` too (see [`super::origin`]).
    pub fn with_hosts(mut self, hosts: HostNames) -> Self {
        self.hosts = Arc::new(hosts);
        self
    }
}

impl FromRef<AppState> for Arc<Access> {
    fn from_ref(state: &AppState) -> Self {
        state.access.clone()
    }
}

impl FromRef<AppState> for ActiveCalibration {
    fn from_ref(state: &AppState) -> Self {
        state.calibration.clone()
    }
}

impl FromRef<AppState> for Arc<Console> {
    fn from_ref(state: &AppState) -> Self {
        state.console.clone()
    }
}
