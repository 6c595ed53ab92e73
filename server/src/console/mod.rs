//! The operator console's back end: the [`Console`] that orchestrates a
//! calibration session over the devices, the tablet hub and the session
//! store, and pushes [`Event`]s to every connected console. This file holds
//! the console itself and what every flow shares (the session opened once,
//! the devices, the one job slot, the console count); one file per flow
//! builds on it:
//!
//! - [`sessions`]: list, create, everything about one session;
//! - [`capture`]: grab, detect, save frame + overlay;
//! - [`record`]: the landmark being recorded, the touch, the simulated jog;
//! - [`autotouch`]: the robot collects touches by itself, each kept as it
//!   lands;
//! - [`calibrate`]: the fit, with progress, kept in the session;
//! - [`quality`]: the calibrate step's quality report (held-out error,
//!   standard errors, warnings, the predicted touching-error map), kept
//!   beside each fitted calibration;
//! - [`check`]: the touch-error check (autonomous touches, stop);
//! - [`pen`]: re-calibrating only the pen after a tool change;
//! - [`drift`]: autonomous touches that say whether a calibration still
//!   holds and which part moved;
//! - [`export`]: the session as a dataset file;
//! - [`pose`]: back to the capture pose (guarded, slow);
//! - [`tasks`]: [`Console::start`] and the background tasks;
//!
//! with plain data in [`state`] (the landmark being recorded, the job, the
//! status), [`events`] (what consoles are told) and [`error`] (refusals in
//! words). The flows depend on this file, never the other way round.
//!
//! No HTTP here: the REST API and the console WebSocket are
//! `crate::http::console`, which maps a [`ConsoleError`] to a status code.
//! Sample files are written (and fsynced) on blocking threads before a
//! request is answered. Every task the console spawns is on the daemon's
//! [`TaskTracker`] and ends with its shutdown token. A running check holds a
//! [`crate::check::StopSignal`]: the stop button, the last console disconnecting, or the
//! daemon shutting down give it.

pub mod autotouch;
pub mod calibrate;
pub mod camera_check;
pub mod capture;
pub mod check;
pub mod drift;
pub mod error;
pub mod events;
pub mod export;
pub mod pen;
pub mod pose;
pub mod quality;
pub mod record;
pub mod sessions;
pub mod state;
pub mod tasks;

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use tokio::sync::{broadcast, watch};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::devices::Devices;
use crate::geometry::DensoPose;
use crate::session::{Session, SessionStore};
use crate::tablet::TabletHub;
use crate::vision::DetectorConfig;
use state::Live;

pub use calibrate::{AnyCalibration, CalibrateRequest, Calibrated, Calibrated3d, FitKind, Fitted};
pub use check::CheckRequest;
pub use error::{ConsoleError, ErrorKind};
pub use events::Event;
pub use record::MAX_TOUCH_DISTANCE_MM;
pub use sessions::{LandmarkRow, NewSession, SessionView};
pub use state::{ActiveLandmark, ConsoleStatus, Job};
pub use tasks::POSE_INTERVAL;

/// How long a robot read may take before the console says so.
const ROBOT_READ_TIMEOUT: Duration = Duration::from_secs(3);

/// The console's state: cheap to share behind an `Arc`.
#[derive(Debug)]
pub struct Console {
    hub: TabletHub,
    devices: Devices,
    store: Option<SessionStore>,
    sessions: Mutex<HashMap<String, Arc<Mutex<Session>>>>,
    events: broadcast::Sender<Event>,
    live: Mutex<Live>,
    consoles: watch::Sender<usize>,
    detector: DetectorConfig,
    shutdown: CancellationToken,
    tasks: TaskTracker,
}

/// Keeps the console count up while a console is connected.
#[derive(Debug)]
pub struct ConsoleGuard {
    console: Arc<Console>,
}

impl Drop for ConsoleGuard {
    fn drop(&mut self) {
        let mut left = 0;
        self.console.consoles.send_modify(|n| {
            *n = n.saturating_sub(1);
            left = *n;
        });
        if left == 0 {
            if let Some(stop) = &lock(&self.console.live).check_stop {
                stop.stop("the console disconnected");
            }
        }
    }
}

/// Clears the job when a request-scoped job ends (or its future is dropped).
struct JobGuard<'a> {
    console: &'a Console,
}

impl Drop for JobGuard<'_> {
    fn drop(&mut self) {
        let mut live = lock(&self.console.live);
        live.job = None;
        live.job_console = None;
        drop(live);
        self.console.emit(Event::Job {
            job: None,
            console: None,
        });
    }
}

fn now_unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // Plain data behind the lock: a panic elsewhere leaves it usable.
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Runs blocking session I/O on a blocking thread.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ConsoleError> + Send + 'static,
) -> Result<T, ConsoleError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ConsoleError::internal(format!("a background task failed: {e}")))?
}

impl Console {
    /// A console over `hub` and `devices`, keeping sessions in `store`, its
    /// tasks on `tasks`, ended by `shutdown`; without its background tasks
    /// ([`Console::start`] starts them).
    fn new(
        hub: TabletHub,
        devices: Devices,
        store: Option<SessionStore>,
        shutdown: CancellationToken,
        tasks: TaskTracker,
    ) -> Self {
        Self {
            hub,
            devices,
            store,
            sessions: Mutex::new(HashMap::new()),
            events: broadcast::channel(256).0,
            live: Mutex::new(Live::default()),
            consoles: watch::channel(0).0,
            detector: DetectorConfig::default(),
            shutdown,
            tasks,
        }
    }

    /// The devices.
    pub fn devices(&self) -> &Devices {
        &self.devices
    }

    fn store(&self) -> Result<&SessionStore, ConsoleError> {
        self.store.as_ref().ok_or_else(|| {
            ConsoleError::unavailable(
                "no data directory: start the daemon with --data-dir to keep sessions",
            )
        })
    }

    fn robot(&self) -> Result<Arc<dyn crate::robot::Robot>, ConsoleError> {
        self.devices.robot.clone().ok_or_else(|| {
            ConsoleError::unavailable("robot not connected: start the daemon with --robot ADDR")
        })
    }

    fn tablet_connected(&self) -> Result<(), ConsoleError> {
        if self.hub.status().tablets.is_empty() {
            Err(ConsoleError::unavailable(
                "tablet not connected: open the tablet page on the tablet",
            ))
        } else {
            Ok(())
        }
    }

    async fn read_pose(&self) -> Result<DensoPose, ConsoleError> {
        let robot = self.robot()?;
        match tokio::time::timeout(ROBOT_READ_TIMEOUT, robot.current_pose()).await {
            Ok(Ok(p)) => Ok(p),
            Ok(Err(e)) => Err(ConsoleError::unavailable(format!(
                "cannot read the hand pose from the robot: {e}"
            ))),
            Err(_) => Err(ConsoleError::unavailable(format!(
                "the robot did not report its pose within {ROBOT_READ_TIMEOUT:?}"
            ))),
        }
    }

    /// The events every console receives.
    pub fn subscribe(&self) -> broadcast::Receiver<Event> {
        self.events.subscribe()
    }

    fn emit(&self, e: Event) {
        // No console listening is fine.
        let _ = self.events.send(e);
    }

    /// Opens (or finds open) session `id`.
    fn session(&self, id: &str) -> Result<Arc<Mutex<Session>>, ConsoleError> {
        let store = self.store()?;
        let mut open = lock(&self.sessions);
        if let Some(s) = open.get(id) {
            return Ok(s.clone());
        }
        let s = Arc::new(Mutex::new(store.open_session(id)?));
        open.insert(id.to_owned(), s.clone());
        Ok(s)
    }

    /// Counts a connected console until the guard is dropped; when the last
    /// one goes, a running check stops.
    pub fn console_connected(self: &Arc<Self>) -> ConsoleGuard {
        self.consoles.send_modify(|n| *n += 1);
        ConsoleGuard {
            console: self.clone(),
        }
    }

    fn busy(&self) -> Result<(), ConsoleError> {
        match lock(&self.live).job {
            Some(job) => Err(ConsoleError::conflict(format!(
                "busy: {} is running; wait for it or press stop",
                job.describe()
            ))),
            None => Ok(()),
        }
    }

    fn begin(&self, job: Job) -> Result<JobGuard<'_>, ConsoleError> {
        self.begin_for(job, None)
    }

    /// As [`Self::begin`], for the console page numbered `console` (its
    /// status and events name the page, so it knows the job is its own).
    fn begin_for(&self, job: Job, console: Option<u64>) -> Result<JobGuard<'_>, ConsoleError> {
        let mut live = lock(&self.live);
        if let Some(running) = live.job {
            return Err(ConsoleError::conflict(format!(
                "busy: {} is running; wait for it or press stop",
                running.describe()
            )));
        }
        live.job = Some(job);
        live.job_console = console;
        drop(live);
        self.emit(Event::Job {
            job: Some(job),
            console,
        });
        Ok(JobGuard { console: self })
    }

    /// Live status.
    pub fn status(&self) -> ConsoleStatus {
        let live = lock(&self.live);
        let (hand_pose, robot_error) = match &live.pose {
            Some(Ok(p)) => (Some(*p), None),
            Some(Err(e)) => (None, Some(e.clone())),
            None => (None, None),
        };
        ConsoleStatus {
            robot_configured: self.devices.robot.is_some(),
            robot_connected: self
                .devices
                .robot
                .as_ref()
                .is_some_and(|r| r.is_connected()),
            hand_pose,
            robot_error,
            camera: self.devices.camera.as_ref().map(|c| lock(c).describe()),
            tablets: self.hub.status().tablets.len(),
            simulated_operator: self.devices.operator.is_some(),
            data_dir: self.store.as_ref().map(|s| s.root().display().to_string()),
            active: live.active.as_ref().map(|(_, a)| *a),
            active_session: live.active.as_ref().map(|(s, _)| s.clone()),
            job: live.job,
            job_console: live.job_console,
            consoles: *self.consoles.borrow(),
            phi_rule: "φ from 90° down to −90° in equal steps over the layout (90 − 22.5·m for nine); DENSO RZ = 180 − φ",
        }
    }
}
