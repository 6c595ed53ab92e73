//! The operator console's back end: the [`Console`] that orchestrates a
//! calibration session (capture, record, calibrate, check, export) over the
//! devices, the tablet hub and the session store, and pushes [`Event`]s to
//! every connected console.
//!
//! - [`routes`]: the REST API and the console WebSocket (`/ws/console`).
//! - [`plots`]: SVG plots of landmarks and residuals (the paper's Figs. 3, 6, 7).
//! - [`assets`]: the embedded `web/console.*` files.
//! - [`quality_report`]: the calibrate step's quality report (held-out error,
//!   standard errors, warnings, the predicted touching-error map), kept
//!   beside each fitted calibration.
//! - [`pen_recal`]: re-calibrating only the pen after a tool change.
//! - [`drift_check`]: autonomous touches that say whether a calibration still
//!   holds and which part moved.
//!
//! Every refusal is an [`ApiError`] with a sentence for the operator. Sample
//! files are written (and fsynced) on blocking threads before a request is
//! answered. A running check holds a [`StopSignal`]: the stop button, the
//! last console disconnecting, or the daemon shutting down give it.

pub mod assets;
pub mod drift_check;
pub mod pen_recal;
pub mod plots;
pub mod quality_report;
pub mod routes;

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use protocol::layout::Layout;
use protocol::tablet::Phase;
use serde::{Deserialize, Serialize};
use tokio::sync::{broadcast, watch};
use tokio_util::sync::CancellationToken;

use crate::calibration::{self, Calibration, FitSettings, Model, ModelKind};
use crate::check::{
    self, Aim, CheckError, CheckJob, CheckReport, CheckSettings, Plan, StopSignal, Trial,
};
use crate::devices::{Devices, default_phi_deg};
use crate::geometry::DensoPose;
use crate::robot::{BoxFuture, MotionGuard, Robot};
use crate::session::{
    CalibrationRecord, CaptureRecord, CheckStart, DriftRecord, Entry, PenFitRecord, PenStart,
    PenTouchRecord, QualityRecord, SeenLandmark, Session, SessionError, SessionInfo, SessionStore,
    TouchRecord,
};
use crate::tablet::{TabletHub, Touch};
use crate::vision::{self, DetectorConfig};
use protocol::tablet::Delta;
use quality_report::QualityView;

/// How far from the landmark a touch may be and still be recorded, mm.
pub const MAX_TOUCH_DISTANCE_MM: f64 = 5.0;
/// How often the live hand pose is read while a console is connected.
pub const POSE_INTERVAL: Duration = Duration::from_millis(250);
/// How long a robot read may take before the console says so.
const ROBOT_READ_TIMEOUT: Duration = Duration::from_secs(3);

/// A refusal or failure, with the words the console shows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiError {
    /// The HTTP status.
    pub status: StatusCode,
    /// What is wrong and what to do.
    pub message: String,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }

    /// 409: the cell is not in a state to do this (device missing, no touch…).
    pub fn conflict(message: impl Into<String>) -> Self {
        Self::new(StatusCode::CONFLICT, message)
    }

    /// 400: the request itself is wrong.
    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, message)
    }

    /// 404.
    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, message)
    }

    /// 500: a file or device failed.
    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, message)
    }

    /// 503: a device is not connected.
    pub fn unavailable(message: impl Into<String>) -> Self {
        Self::new(StatusCode::SERVICE_UNAVAILABLE, message)
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl From<SessionError> for ApiError {
    fn from(e: SessionError) -> Self {
        match e {
            SessionError::NoSuchSession(_) => ApiError::not_found(e.to_string()),
            SessionError::NotReady(_) => ApiError::conflict(e.to_string()),
            _ => ApiError::internal(e.to_string()),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if self.status.is_server_error() {
            tracing::error!(status = %self.status, error = %self.message, "console request failed");
        }
        (
            self.status,
            axum::Json(serde_json::json!({ "error": self.message })),
        )
            .into_response()
    }
}

/// What the console is told as it happens.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Event {
    /// The live hand pose (or why it cannot be read).
    Pose {
        /// The flange pose, when read.
        pose: Option<DensoPose>,
        /// Why not.
        error: Option<String>,
    },
    /// A pen contact arrived from a tablet.
    Touch {
        /// The touch (Δ in px and mm when a landmark is active).
        touch: Touch,
    },
    /// The landmark being recorded changed.
    Landmark {
        /// The session.
        session: String,
        /// The landmark, its index and hand yaw.
        landmark: ActiveLandmark,
    },
    /// A capture was saved.
    Captured {
        /// The session.
        session: String,
        /// The capture.
        capture: CaptureRecord,
    },
    /// A touch was recorded (durably).
    Recorded {
        /// The session.
        session: String,
        /// The touch.
        touch: TouchRecord,
    },
    /// Progress of a running fit.
    Progress {
        /// The session.
        session: String,
        /// 1 or 2.
        stage: u8,
        /// DE generation.
        generation: usize,
        /// Best fitness so far, mm.
        best: f64,
    },
    /// The quality report of a fresh fit is being computed (held-out refits).
    Assessing {
        /// The session.
        session: String,
        /// The calibration assessed.
        calibration_n: u32,
    },
    /// The quality report was kept.
    Assessed {
        /// The session.
        session: String,
        /// What was kept.
        quality: QualityRecord,
    },
    /// A pen re-calibration began.
    PenStarted {
        /// The session.
        session: String,
        /// Its plan.
        start: PenStart,
    },
    /// A pen re-calibration touch was recorded (durably).
    PenRecorded {
        /// The session.
        session: String,
        /// The touch.
        touch: PenTouchRecord,
    },
    /// A pen re-calibration was fitted and its calibration kept.
    PenFitted {
        /// The session.
        session: String,
        /// The fit.
        record: PenFitRecord,
    },
    /// A drift-check touch ended.
    DriftTrial {
        /// The session.
        session: String,
        /// The touch.
        trial: Trial,
    },
    /// A drift check ended (and was kept).
    DriftDone {
        /// The session.
        session: String,
        /// The record with the verdict.
        record: DriftRecord,
    },
    /// A fit finished.
    Calibrated {
        /// The session.
        session: String,
        /// What was kept.
        calibration: CalibrationRecord,
    },
    /// A check trial ended (and was kept).
    CheckTrial {
        /// The session.
        session: String,
        /// The trial.
        trial: Trial,
    },
    /// A check ended.
    CheckDone {
        /// The session.
        session: String,
        /// The report.
        report: CheckReport,
    },
    /// Something went wrong outside a request.
    Error {
        /// In words.
        message: String,
    },
}

/// The landmark the record step is on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActiveLandmark {
    /// Its id.
    pub id: u32,
    /// Its 0-based position in the layout (m).
    pub index: usize,
    /// The hand yaw to use, degrees (90° down to −90° in equal steps over the layout: φ_m = 90 − 22.5·m for nine).
    pub phi_deg: f64,
    /// The DENSO RZ that yaw means (180 − φ).
    pub rz_deg: f64,
}

/// What runs now (one long job at a time).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Job {
    /// A fit.
    Calibrating,
    /// A touch-error check.
    Checking,
    /// The simulated operator jogs.
    Jogging,
    /// A drift check's autonomous touches.
    DriftChecking,
}

#[derive(Debug, Default)]
struct Live {
    last_touch: Option<(Touch, Instant)>,
    active: Option<(String, ActiveLandmark)>,
    pose: Option<Result<DensoPose, String>>,
    job: Option<Job>,
    check_stop: Option<StopSignal>,
}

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
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::internal(format!("a background task failed: {e}")))?
}

/// Request body of a new session.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewSession {
    /// A name for it.
    #[serde(default)]
    pub label: Option<String>,
}

/// Request body of a fit.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrateRequest {
    /// `htm` (six-DoF, default) or `dh`.
    pub model: ModelKind,
    /// Run stage 2 (default on).
    pub stage2: bool,
    /// The DE seed.
    pub seed: u64,
    /// Compute the quality report after the fit (default on).
    pub quality: bool,
    /// Seeds per held-out refit (the best is kept; default
    /// [`crate::calibration::quality::DEFAULT_RESTARTS`]).
    pub quality_restarts: usize,
}

impl Default for CalibrateRequest {
    fn default() -> Self {
        Self {
            model: ModelKind::Htm,
            stage2: true,
            seed: 1,
            quality: true,
            quality_restarts: crate::calibration::quality::DEFAULT_RESTARTS,
        }
    }
}

/// What a fit answers: the calibration kept and, unless it was switched off
/// or could not be made, its quality report.
#[derive(Debug, Clone, Serialize)]
pub struct Calibrated {
    /// The log record.
    pub record: CalibrationRecord,
    /// The calibration.
    pub calibration: Calibration,
    /// The quality report.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quality: Option<QualityView>,
    /// Why there is no quality report, in words.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quality_error: Option<String>,
}

/// Request body of a check.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckRequest {
    /// Which calibration (default: the latest).
    pub calibration: Option<u32>,
    /// How to run it.
    pub settings: CheckSettings,
}

/// Everything the console shows about one session.
#[derive(Debug, Clone, Serialize)]
pub struct SessionView {
    /// What it is.
    pub info: SessionInfo,
    /// Every capture.
    pub captures: Vec<CaptureRecord>,
    /// The capture in force.
    pub current_capture: Option<u32>,
    /// Every touch, superseded ones included.
    pub touch_history: Vec<TouchRecord>,
    /// The touch in force per landmark, in layout order.
    pub touches: Vec<TouchRecord>,
    /// Per landmark of the layout: its index, yaw and whether it is recorded.
    pub landmarks: Vec<LandmarkRow>,
    /// Every calibration.
    pub calibrations: Vec<CalibrationRecord>,
    /// Every check's report.
    pub checks: Vec<CheckReport>,
    /// Every quality report's summary.
    pub qualities: Vec<QualityRecord>,
    /// Every pen re-calibration's plan.
    pub pen_starts: Vec<PenStart>,
    /// The touches in force of the latest pen re-calibration, by step.
    pub pen_touches: Vec<PenTouchRecord>,
    /// Every pen re-calibration's fit.
    pub pen_fits: Vec<PenFitRecord>,
    /// Every drift check.
    pub drifts: Vec<DriftRecord>,
}

/// One row of the record step.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LandmarkRow {
    /// The landmark.
    pub id: u32,
    /// Page position, CSS px.
    pub x: f64,
    /// Page position, CSS px.
    pub y: f64,
    /// Hand yaw and index.
    pub active: ActiveLandmark,
    /// The touch in force, if any.
    pub recorded: Option<u32>,
}

/// Live status for the console's header.
#[derive(Debug, Clone, Serialize)]
pub struct ConsoleStatus {
    /// A robot is configured.
    pub robot_connected: bool,
    /// The last live pose read (or why not).
    pub hand_pose: Option<DensoPose>,
    /// Why the pose could not be read.
    pub robot_error: Option<String>,
    /// A camera is configured, with its description.
    pub camera: Option<String>,
    /// Tablets connected now.
    pub tablets: usize,
    /// The simulated operator is present (shows the jog button).
    pub simulated_operator: bool,
    /// Sessions can be kept (a data directory is set).
    pub data_dir: Option<String>,
    /// The landmark being recorded.
    pub active: Option<ActiveLandmark>,
    /// The session it belongs to.
    pub active_session: Option<String>,
    /// The long job running, if any.
    pub job: Option<Job>,
    /// Consoles connected to `/ws/console`.
    pub consoles: usize,
    /// Hand yaws to use: 90° down to −90° in equal steps (φ_m = 90 − 22.5·m for nine).
    pub phi_rule: &'static str,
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

impl Console {
    /// A console over `hub` and `devices`, keeping sessions in `store`; its
    /// background tasks (touch listener, live pose) end with `shutdown`.
    /// Must be called inside a tokio runtime for the tasks to start.
    pub fn new(
        hub: TabletHub,
        devices: Devices,
        store: Option<SessionStore>,
        shutdown: CancellationToken,
    ) -> Arc<Self> {
        let (events, _) = broadcast::channel(256);
        let console = Arc::new(Self {
            hub,
            devices,
            store,
            sessions: Mutex::new(HashMap::new()),
            events,
            live: Mutex::new(Live::default()),
            consoles: watch::channel(0).0,
            detector: DetectorConfig::default(),
            shutdown,
        });
        if tokio::runtime::Handle::try_current().is_ok() {
            tokio::spawn(listen_touches(
                Arc::downgrade(&console),
                console.hub.subscribe(),
                console.shutdown.clone(),
            ));
            tokio::spawn(publish_pose(
                Arc::downgrade(&console),
                console.consoles.subscribe(),
                console.shutdown.clone(),
            ));
        }
        console
    }

    /// The devices.
    pub fn devices(&self) -> &Devices {
        &self.devices
    }

    /// The events every console receives.
    pub fn subscribe(&self) -> broadcast::Receiver<Event> {
        self.events.subscribe()
    }

    /// Counts a connected console until the guard is dropped; when the last
    /// one goes, a running check stops.
    pub fn console_connected(self: &Arc<Self>) -> ConsoleGuard {
        self.consoles.send_modify(|n| *n += 1);
        ConsoleGuard {
            console: self.clone(),
        }
    }

    fn emit(&self, e: Event) {
        // No console listening is fine.
        let _ = self.events.send(e);
    }

    fn store(&self) -> Result<&SessionStore, ApiError> {
        self.store.as_ref().ok_or_else(|| {
            ApiError::unavailable(
                "no data directory: start the daemon with --data-dir to keep sessions",
            )
        })
    }

    fn robot(&self) -> Result<Arc<dyn crate::robot::Robot>, ApiError> {
        self.devices.robot.clone().ok_or_else(|| {
            ApiError::unavailable("robot not connected: start the daemon with --robot ADDR")
        })
    }

    fn tablet_connected(&self) -> Result<(), ApiError> {
        if self.hub.status().tablets.is_empty() {
            Err(ApiError::unavailable(
                "tablet not connected: open the tablet page on the tablet",
            ))
        } else {
            Ok(())
        }
    }

    fn busy(&self) -> Result<(), ApiError> {
        match lock(&self.live).job {
            Some(job) => Err(ApiError::conflict(format!(
                "busy: {} is running; wait for it or press stop",
                match job {
                    Job::Calibrating => "a fit",
                    Job::Checking => "the check",
                    Job::Jogging => "a jog",
                    Job::DriftChecking => "the drift check",
                }
            ))),
            None => Ok(()),
        }
    }

    fn begin(&self, job: Job) -> Result<JobGuard<'_>, ApiError> {
        let mut live = lock(&self.live);
        if let Some(running) = live.job {
            return Err(ApiError::conflict(format!(
                "busy: {running:?} is running; wait for it or press stop"
            )));
        }
        live.job = Some(job);
        Ok(JobGuard { console: self })
    }

    /// Opens (or finds open) session `id`.
    fn session(&self, id: &str) -> Result<Arc<Mutex<Session>>, ApiError> {
        let store = self.store()?;
        let mut open = lock(&self.sessions);
        if let Some(s) = open.get(id) {
            return Ok(s.clone());
        }
        let s = Arc::new(Mutex::new(store.open_session(id)?));
        open.insert(id.to_owned(), s.clone());
        Ok(s)
    }

    async fn read_pose(&self) -> Result<DensoPose, ApiError> {
        let robot = self.robot()?;
        match tokio::time::timeout(ROBOT_READ_TIMEOUT, robot.current_pose()).await {
            Ok(Ok(p)) => Ok(p),
            Ok(Err(e)) => Err(ApiError::unavailable(format!(
                "cannot read the hand pose from the robot: {e}"
            ))),
            Err(_) => Err(ApiError::unavailable(format!(
                "the robot did not report its pose within {ROBOT_READ_TIMEOUT:?}"
            ))),
        }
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
            robot_connected: self.devices.robot.is_some(),
            hand_pose,
            robot_error,
            camera: self.devices.camera.as_ref().map(|c| lock(c).describe()),
            tablets: self.hub.status().tablets.len(),
            simulated_operator: self.devices.operator.is_some(),
            data_dir: self.store.as_ref().map(|s| s.root().display().to_string()),
            active: live.active.as_ref().map(|(_, a)| *a),
            active_session: live.active.as_ref().map(|(s, _)| s.clone()),
            job: live.job,
            consoles: *self.consoles.borrow(),
            phi_rule: "φ from 90° down to −90° in equal steps over the layout (90 − 22.5·m for nine); DENSO RZ = 180 − φ",
        }
    }

    /// Every session.
    ///
    /// # Errors
    /// No data directory, or it cannot be read.
    pub async fn list_sessions(&self) -> Result<Vec<SessionInfo>, ApiError> {
        let store = self.store()?.clone();
        blocking(move || Ok(store.list()?)).await
    }

    /// Creates a session with the hub's layout and screen.
    ///
    /// # Errors
    /// No data directory, or it cannot be written.
    pub async fn new_session(&self, req: NewSession) -> Result<SessionInfo, ApiError> {
        let store = self.store()?.clone();
        let layout = self.hub.show().layout;
        let screen = self.hub.screen();
        let session =
            blocking(move || Ok(store.create(req.label, layout, screen, now_unix_ms())?)).await?;
        let info = session.info().clone();
        lock(&self.sessions).insert(info.id.clone(), Arc::new(Mutex::new(session)));
        Ok(info)
    }

    /// Everything about a session.
    ///
    /// # Errors
    /// No such session.
    pub async fn view(&self, id: &str) -> Result<SessionView, ApiError> {
        let s = self.session(id)?;
        blocking(move || Ok(view_of(&lock(&s)))).await
    }

    fn active_landmark(layout: &Layout, id: u32) -> Result<ActiveLandmark, ApiError> {
        let index = layout
            .landmarks
            .iter()
            .position(|l| l.id == id)
            .ok_or_else(|| ApiError::bad_request(format!("the layout has no landmark {id}")))?;
        let phi = default_phi_deg(index, layout.len());
        Ok(ActiveLandmark {
            id,
            index,
            phi_deg: phi,
            rz_deg: 180.0 - phi,
        })
    }

    /// The record step moves to landmark `id`: the tablet marks it, Δ is
    /// measured against it, earlier touches no longer count.
    ///
    /// # Errors
    /// No such session or landmark.
    pub async fn select_landmark(
        &self,
        session: &str,
        id: u32,
    ) -> Result<ActiveLandmark, ApiError> {
        let s = self.session(session)?;
        let layout = lock(&s).info().layout.clone();
        let active = Self::active_landmark(&layout, id)?;
        self.activate(session, &layout, active)
    }

    /// Makes `active` the landmark the tablet marks and Δ is measured
    /// against (earlier touches no longer count) and tells every console.
    fn activate(
        &self,
        session: &str,
        layout: &Layout,
        active: ActiveLandmark,
    ) -> Result<ActiveLandmark, ApiError> {
        let id = active.id;
        let layout = layout.clone();
        if self.hub.show().layout != layout {
            self.hub
                .set_layout(layout)
                .map_err(|e| ApiError::internal(e.to_string()))?;
        }
        self.hub.set_phase(Phase::Touch);
        self.hub
            .set_active_landmark(Some(id))
            .map_err(|e| ApiError::bad_request(e.to_string()))?;
        {
            let mut live = lock(&self.live);
            live.last_touch = None;
            live.active = Some((session.to_owned(), active));
        }
        self.emit(Event::Landmark {
            session: session.to_owned(),
            landmark: active,
        });
        Ok(active)
    }

    /// Grabs a frame at the capture pose (read from the robot), detects the
    /// landmarks, saves frame + overlay and logs the capture.
    ///
    /// # Errors
    /// Camera or robot not connected, the camera failed, or the files could
    /// not be written. A frame in which landmarks are missing is kept and
    /// returned with its problems in words.
    pub async fn capture(&self, session: &str) -> Result<CaptureRecord, ApiError> {
        let s = self.session(session)?;
        let camera = self.devices.camera.clone().ok_or_else(|| {
            ApiError::unavailable("camera not connected: start the daemon with --camera")
        })?;
        self.busy()?;
        let pose = self.read_pose().await?;
        self.hub.set_phase(Phase::Capture);
        lock(&self.live).active = None;
        let detector = self.detector.clone();
        let record = blocking(move || {
            let frame = lock(&camera)
                .capture()
                .map_err(|e| ApiError::unavailable(format!("the camera failed: {e}")))?;
            let mut session = lock(&s);
            let layout = session.info().layout.clone();
            let analysis = vision::analyse(&frame, &layout, &detector);
            let overlay = vision::overlay::overlay(&frame.colour, &analysis);
            let n = session.next_capture_no();
            let dir = session.save_frame(n, &frame, &overlay)?;
            let problems: Vec<String> = match analysis.detection() {
                Ok(_) => Vec::new(),
                Err(vision::VisionError::Landmarks(ps)) => {
                    ps.iter().map(ToString::to_string).collect()
                }
                Err(e) => vec![e.to_string()],
            };
            let landmarks = analysis
                .landmarks
                .iter()
                .filter_map(|l| l.observation)
                .map(|o| SeenLandmark {
                    id: o.id,
                    u: o.u,
                    v: o.v,
                    depth_mm: o.depth_mm,
                    blob: crate::dataset::BlobQuality {
                        area_px: f64::from(o.quality.area_px),
                        contrast: o.quality.contrast,
                        depth_spread_mm: o.quality.depth_spread_mm,
                    },
                })
                .collect();
            let record = CaptureRecord {
                n,
                dir,
                capture_pose: pose,
                intrinsics: frame.intrinsics,
                landmarks,
                problems,
                fit_residual_px: analysis.fit_residual_px,
                captured_at_unix_ms: frame.captured_at_unix_ms(),
            };
            match session.append(Entry::Capture(record))? {
                Entry::Capture(c) => Ok(c.clone()),
                _ => unreachable!("append returns what was appended"),
            }
        })
        .await?;
        self.emit(Event::Captured {
            session: session.to_owned(),
            capture: record.clone(),
        });
        Ok(record)
    }

    /// Records landmark `id`: the hand pose from the robot and the last
    /// touch's Δ, durably, then tells every console.
    ///
    /// # Errors
    /// In words: robot or tablet not connected, landmark not selected, no
    /// touch yet, touch too far, the pose cannot be read, the log cannot be
    /// written.
    pub async fn record(&self, session: &str, id: u32) -> Result<TouchRecord, ApiError> {
        let s = self.session(session)?;
        let (active, touch, delta) = self.touch_on(session, id, None)?;
        let hand = self.read_pose().await?;
        let record = blocking(move || {
            let mut session = lock(&s);
            let record = TouchRecord {
                n: session.next_touch_no(),
                landmark_id: id,
                phi_deg: active.phi_deg,
                hand,
                delta,
                tablet_id: touch.tablet_id,
                touch_seq: touch.seq,
                recorded_at_unix_ms: now_unix_ms(),
            };
            match session.append(Entry::Touch(record))? {
                Entry::Touch(t) => Ok(*t),
                _ => unreachable!("append returns what was appended"),
            }
        })
        .await?;
        self.emit(Event::Recorded {
            session: session.to_owned(),
            touch: record,
        });
        Ok(record)
    }

    /// The last touch on landmark `id`, the one being recorded in `session`
    /// (at hand yaw `phi_deg` when given), and its Δ, when it is close enough
    /// to record.
    ///
    /// # Errors
    /// In words: robot or tablet not connected, another landmark (or yaw)
    /// selected, no touch yet, touch too far.
    fn touch_on(
        &self,
        session: &str,
        id: u32,
        phi_deg: Option<f64>,
    ) -> Result<(ActiveLandmark, Touch, Delta), ApiError> {
        self.robot()?;
        self.tablet_connected()?;
        let (active, touch) = {
            let live = lock(&self.live);
            (live.active.clone(), live.last_touch.clone())
        };
        let active = match active {
            Some((sid, a))
                if sid == session
                    && a.id == id
                    && phi_deg.is_none_or(|p| (p - a.phi_deg).abs() < 1e-9) =>
            {
                a
            }
            _ => {
                return Err(ApiError::conflict(format!(
                    "landmark {id} is not the one being recorded: select it first (the tablet then marks it)"
                )));
            }
        };
        let no_touch = || {
            ApiError::conflict(format!(
                "no touch on landmark {id} yet: jog the pen onto it until the tablet reports the contact"
            ))
        };
        let (touch, _) = touch.ok_or_else(no_touch)?;
        let delta = touch
            .delta
            .filter(|d| d.landmark_id == id)
            .ok_or_else(no_touch)?;
        let dist_mm = delta.dx_mm.hypot(delta.dy_mm);
        if dist_mm > MAX_TOUCH_DISTANCE_MM {
            return Err(ApiError::conflict(format!(
                "touch too far from landmark {id}: Δ = ({:.1}, {:.1}) px = {dist_mm:.1} mm, more than {MAX_TOUCH_DISTANCE_MM} mm; jog closer and touch again",
                delta.dx, delta.dy
            )));
        }
        Ok((active, touch, delta))
    }

    /// The simulated operator jogs the pen onto landmark `id` (simulated cell).
    ///
    /// # Errors
    /// No simulated operator, busy, or the jog failed.
    pub async fn jog(&self, session: &str, id: u32) -> Result<ActiveLandmark, ApiError> {
        let operator = self.devices.operator.clone().ok_or_else(|| {
            ApiError::conflict("there is no simulated operator (only in the simulated cell): jog with the teach pendant")
        })?;
        let active = self.select_landmark(session, id).await?;
        let _job = self.begin(Job::Jogging)?;
        operator
            .jog_to(id, active.phi_deg)
            .await
            .map_err(|e| ApiError::conflict(format!("the simulated jog failed: {e}")))?;
        Ok(active)
    }

    /// Fits the session's current samples, streaming progress; keeps the
    /// calibration, then (unless switched off) computes and keeps its quality
    /// report, all on a blocking thread while the console shows the job.
    ///
    /// # Errors
    /// Busy, not enough samples, the fit failed, or the file cannot be
    /// written. A quality report that cannot be made does not fail the fit:
    /// the answer says why in `quality_error`.
    pub async fn calibrate(
        self: &Arc<Self>,
        session: &str,
        req: CalibrateRequest,
    ) -> Result<Calibrated, ApiError> {
        let s = self.session(session)?;
        if req.quality && req.quality_restarts == 0 {
            return Err(ApiError::bad_request("quality_restarts must be at least 1"));
        }
        let _job = self.begin(Job::Calibrating)?;
        let console = self.clone();
        let sid = session.to_owned();
        let result = blocking(move || {
            let dataset = lock(&s).dataset()?;
            dataset
                .validate()
                .map_err(|e| ApiError::conflict(format!("the samples cannot be fitted: {e}")))?;
            let problem = dataset.problem();
            let mut settings = FitSettings::fast(
                Model {
                    kind: req.model,
                    dh_compat: false,
                },
                req.seed,
            );
            settings.run_stage2 = req.stage2;
            let started = Instant::now();
            let mut last = Instant::now() - Duration::from_secs(1);
            let calibration =
                calibration::calibrate(&problem, &dataset.intrinsics, &settings, &mut |p| {
                    if last.elapsed() >= Duration::from_millis(100) {
                        last = Instant::now();
                        console.emit(Event::Progress {
                            session: sid.clone(),
                            stage: p.stage,
                            generation: p.de.generation,
                            best: p.de.best,
                        });
                    }
                    if console.shutdown.is_cancelled() {
                        ControlFlow::Break(())
                    } else {
                        ControlFlow::Continue(())
                    }
                })
                .map_err(|e| ApiError::conflict(format!("the fit failed: {e}")))?;
            let fit_seconds = started.elapsed().as_secs_f64();
            let record = {
                let mut session = lock(&s);
                let n = session.next_calibration_no();
                let file = session.save_calibration(n, &calibration)?;
                let record = CalibrationRecord {
                    n,
                    file,
                    model: req.model,
                    stage2: calibration.stage2.is_some(),
                    final_total_mm: calibration.final_score().total,
                    landmarks: dataset.landmarks.iter().map(|l| l.id).collect(),
                    origin: None,
                };
                match session.append(Entry::Calibration(record))? {
                    Entry::Calibration(c) => c.clone(),
                    _ => unreachable!("append returns what was appended"),
                }
            };
            console.emit(Event::Calibrated {
                session: sid.clone(),
                calibration: record.clone(),
            });
            let (quality, quality_error) = if req.quality {
                console.emit(Event::Assessing {
                    session: sid.clone(),
                    calibration_n: record.n,
                });
                let job = quality_report::Assessment {
                    session_id: &sid,
                    calibration_n: record.n,
                    problem: &problem,
                    intrinsics: &dataset.intrinsics,
                    calibration: &calibration,
                    fit_seconds,
                    restarts: req.quality_restarts,
                };
                match quality_report::assess_and_keep(&s, &job) {
                    Ok(view) => {
                        console.emit(Event::Assessed {
                            session: sid.clone(),
                            quality: view.record.clone(),
                        });
                        (Some(view), None)
                    }
                    Err(e) => (None, Some(e.message)),
                }
            } else {
                (None, None)
            };
            Ok(Calibrated {
                record,
                calibration,
                quality,
                quality_error,
            })
        })
        .await?;
        Ok(result)
    }

    /// Calibration `n` of a session (`None`: the latest).
    ///
    /// # Errors
    /// No such session or calibration.
    pub async fn calibration(
        &self,
        session: &str,
        n: Option<u32>,
    ) -> Result<(CalibrationRecord, Calibration), ApiError> {
        let s = self.session(session)?;
        blocking(move || {
            let session = lock(&s);
            let rec = session
                .calibrations()
                .filter(|c| n.is_none_or(|n| c.n == n))
                .last()
                .cloned()
                .ok_or_else(|| match n {
                    Some(n) => ApiError::not_found(format!("there is no calibration {n}")),
                    None => ApiError::not_found("no calibration yet: run the calibrate step"),
                })?;
            let c = session.load_calibration(&rec)?;
            Ok((rec, c))
        })
        .await
    }

    /// Starts the touch-error check; returns its number and the planned
    /// targets once every pose has passed the guard. The trials run in the
    /// background and arrive as events.
    ///
    /// # Errors
    /// Robot or tablet not connected, no console watching, busy, no
    /// calibration, nothing recorded, a bad setting, or a target outside the
    /// motion guard's box (then nothing is sent to the robot).
    pub async fn start_check(
        self: &Arc<Self>,
        session: &str,
        req: CheckRequest,
    ) -> Result<(u32, Vec<check::PlannedTarget>), ApiError> {
        let robot = self.robot()?;
        self.tablet_connected()?;
        if *self.consoles.borrow() == 0 {
            return Err(ApiError::conflict(
                "no console is connected: the check only runs while a console watches it (it halts if the console goes)",
            ));
        }
        let s = self.session(session)?;
        let (_, calibration) = self.calibration(session, req.calibration).await?;
        let (aims, check_no, calibration_n) = {
            let session = lock(&s);
            let capture = session
                .current_capture()
                .ok_or_else(|| ApiError::conflict("no usable capture: take one first"))?;
            let touches = session.current_touches();
            let aims: Vec<Aim> = session
                .info()
                .layout
                .landmarks
                .iter()
                .filter_map(|l| {
                    let seen = capture.get(l.id)?;
                    let t = touches.get(&l.id)?;
                    Some(Aim {
                        landmark_id: l.id,
                        u: seen.u,
                        v: seen.v,
                        depth_mm: seen.depth_mm,
                        phi_deg: t.phi_deg,
                        touched_hand: t.hand,
                    })
                })
                .collect();
            let calibration_n = session
                .calibrations()
                .filter(|c| req.calibration.is_none_or(|n| c.n == n))
                .last()
                .map_or(0, |c| c.n);
            (aims, session.next_check_no(), calibration_n)
        };
        let plan = check::plan(&calibration, &aims, &req.settings, &self.devices.workspace)
            .map_err(|e| ApiError::conflict(e.to_string()))?;
        let stop = self
            .claim_touches(&robot, &plan, &req.settings, Job::Checking)
            .await?;
        let start = CheckStart {
            check_no,
            calibration_n,
            settings: req.settings,
            started_at_unix_ms: now_unix_ms(),
        };
        let logged = {
            let s = s.clone();
            let start = start.clone();
            blocking(move || {
                lock(&s).append(Entry::CheckStart(start))?;
                Ok(())
            })
            .await
        };
        if let Err(e) = logged {
            self.end_check();
            return Err(e);
        }
        let console = self.clone();
        let sid = session.to_owned();
        let targets = plan.targets.clone();
        let settings = req.settings;
        tokio::spawn(async move {
            let persist_session = s.clone();
            let persist_console = console.clone();
            let persist_sid = sid.clone();
            let persist = move |trial: Trial| -> BoxFuture<'static, Result<(), String>> {
                let s = persist_session.clone();
                let console = persist_console.clone();
                let sid = persist_sid.clone();
                Box::pin(async move {
                    let t = trial.clone();
                    blocking(move || {
                        lock(&s).append(Entry::CheckTrial(t))?;
                        Ok(())
                    })
                    .await
                    .map_err(|e| e.message)?;
                    console.emit(Event::CheckTrial {
                        session: sid,
                        trial,
                    });
                    Ok(())
                })
            };
            let outcome = console
                .run_touches(robot, &plan, &settings, check_no, &stop, &persist)
                .await;
            match outcome {
                Ok(report) => {
                    // The report as kept (from the trials read back from the
                    // log), so that it equals what GET …/checks/N returns.
                    let kept = blocking(move || Ok(report_of(&lock(&s), &start)))
                        .await
                        .unwrap_or(report);
                    console.emit(Event::CheckDone {
                        session: sid,
                        report: kept,
                    });
                }
                Err(e) => console.emit(Event::Error {
                    message: format!("the check did not start: {e}"),
                }),
            }
        });
        Ok((check_no, targets))
    }

    fn end_check(&self) {
        let mut live = lock(&self.live);
        live.job = None;
        live.check_stop = None;
    }

    /// Before a check's or a drift check's touches: every pose of `plan`
    /// passes the guard here, before anything is sent, so that a refusal is
    /// the request's answer (`run` checks again); then `job` takes the
    /// console's one job slot. The signal that stops it.
    async fn claim_touches(
        &self,
        robot: &Arc<dyn Robot>,
        plan: &Plan,
        settings: &CheckSettings,
        job: Job,
    ) -> Result<StopSignal, ApiError> {
        let current = self.read_pose().await?;
        let guard = MotionGuard::new(robot.clone(), plan.workspace, self.devices.max_speed);
        check::verify(&guard, plan, settings, &current)
            .map_err(|e| ApiError::conflict(format!("nothing was sent to the robot: {e}")))?;
        drop(guard);
        let stop = StopSignal::new();
        let mut live = lock(&self.live);
        if let Some(running) = live.job {
            return Err(ApiError::conflict(format!(
                "busy: {running:?} is running; wait for it or press stop"
            )));
        }
        live.job = Some(job);
        live.check_stop = Some(stop.clone());
        live.active = None;
        Ok(stop)
    }

    /// Runs `plan`'s touches (a check's or a drift check's) as check number
    /// `check_no`: stopped by `stop` or the daemon's shutdown, each trial to
    /// `persist`; the running job ends with it.
    async fn run_touches(
        &self,
        robot: Arc<dyn Robot>,
        plan: &Plan,
        settings: &CheckSettings,
        check_no: u32,
        stop: &StopSignal,
        persist: &check::Persist<'_>,
    ) -> Result<CheckReport, CheckError> {
        let shutdown_stop = {
            let stop = stop.clone();
            let token = self.shutdown.clone();
            tokio::spawn(async move {
                token.cancelled().await;
                stop.stop("the daemon is shutting down");
            })
        };
        let job = CheckJob {
            robot,
            hub: &self.hub,
            plan,
            settings,
            max_speed: self.devices.max_speed,
            check_no,
        };
        let outcome = check::run(job, stop, persist).await;
        shutdown_stop.abort();
        self.end_check();
        outcome
    }

    /// The report of check `n` (`None`: the latest).
    ///
    /// # Errors
    /// No such session or check.
    pub async fn check_report(
        &self,
        session: &str,
        n: Option<u32>,
    ) -> Result<CheckReport, ApiError> {
        let s = self.session(session)?;
        blocking(move || {
            let session = lock(&s);
            let start = session
                .checks()
                .filter(|c| n.is_none_or(|n| c.check_no == n))
                .last()
                .cloned()
                .ok_or_else(|| ApiError::not_found("no check yet"))?;
            Ok(report_of(&session, &start))
        })
        .await
    }

    /// Halts the arm at once and stops a running check.
    ///
    /// # Errors
    /// Robot not connected, or the halt failed.
    pub async fn stop(&self) -> Result<bool, ApiError> {
        let running = lock(&self.live).check_stop.clone();
        if let Some(stop) = &running {
            stop.stop("stopped by the operator");
        }
        let robot = self.robot()?;
        robot
            .halt()
            .await
            .map_err(|e| ApiError::internal(format!("the halt failed: {e}")))?;
        Ok(running.is_some())
    }

    /// Writes `dataset.json` beside the captures and returns its text.
    ///
    /// # Errors
    /// No such session, nothing to export, or the file cannot be written.
    pub async fn export(&self, session: &str) -> Result<String, ApiError> {
        let s = self.session(session)?;
        blocking(move || Ok(lock(&s).export()?)).await
    }

    /// The bytes of a file of capture `n` (`colour.png`, `overlay.png`, `depth.png`, `camera.json`).
    ///
    /// # Errors
    /// No such session, capture or file.
    pub async fn capture_file(
        &self,
        session: &str,
        n: u32,
        file: &str,
    ) -> Result<Vec<u8>, ApiError> {
        use crate::camera::file::{CAMERA_FILE, COLOUR_FILE, DEPTH_FILE, OVERLAY_FILE};
        if ![COLOUR_FILE, DEPTH_FILE, CAMERA_FILE, OVERLAY_FILE].contains(&file) {
            return Err(ApiError::not_found(format!(
                "a capture has no file {file:?}"
            )));
        }
        let s = self.session(session)?;
        let file = file.to_owned();
        blocking(move || {
            let session = lock(&s);
            let c = session
                .captures()
                .find(|c| c.n == n)
                .ok_or_else(|| ApiError::not_found(format!("there is no capture {n}")))?;
            let path = session.dir().join(&c.dir).join(&file);
            std::fs::read(&path)
                .map_err(|e| ApiError::not_found(format!("{}: {e}", path.display())))
        })
        .await
    }
}

/// Clears the job when a request-scoped job ends (or its future is dropped).
struct JobGuard<'a> {
    console: &'a Console,
}

impl Drop for JobGuard<'_> {
    fn drop(&mut self) {
        lock(&self.console.live).job = None;
    }
}

fn report_of(session: &Session, start: &CheckStart) -> CheckReport {
    let trials: Vec<Trial> = session.check_trials().cloned().collect();
    let landmarks = session
        .current_touches()
        .keys()
        .filter(|id| {
            session
                .current_capture()
                .is_some_and(|c| c.get(**id).is_some())
        })
        .count();
    check::report(
        start.check_no,
        &trials,
        landmarks * start.settings.trials as usize,
    )
}

fn view_of(session: &Session) -> SessionView {
    let info = session.info().clone();
    let current = session.current_touches();
    let landmarks = info
        .layout
        .landmarks
        .iter()
        .enumerate()
        .map(|(index, l)| {
            let phi = default_phi_deg(index, info.layout.len());
            LandmarkRow {
                id: l.id,
                x: l.x,
                y: l.y,
                active: ActiveLandmark {
                    id: l.id,
                    index,
                    phi_deg: phi,
                    rz_deg: 180.0 - phi,
                },
                recorded: current.get(&l.id).map(|t| t.n),
            }
        })
        .collect();
    let touches = info
        .layout
        .landmarks
        .iter()
        .filter_map(|l| current.get(&l.id).map(|t| **t))
        .collect();
    SessionView {
        captures: session.captures().cloned().collect(),
        current_capture: session.current_capture().map(|c| c.n),
        touch_history: session.touch_history().copied().collect(),
        touches,
        landmarks,
        calibrations: session.calibrations().cloned().collect(),
        checks: session
            .checks()
            .map(|start| report_of(session, start))
            .collect(),
        qualities: session.qualities().cloned().collect(),
        pen_starts: session.pen_starts().cloned().collect(),
        pen_touches: session
            .pen_starts()
            .last()
            .map(|p| {
                session
                    .pen_touches(p.pen_no)
                    .into_values()
                    .copied()
                    .collect()
            })
            .unwrap_or_default(),
        pen_fits: session.pen_fits().cloned().collect(),
        drifts: session.drifts().cloned().collect(),
        info,
    }
}

async fn listen_touches(
    console: std::sync::Weak<Console>,
    mut touches: broadcast::Receiver<Touch>,
    shutdown: CancellationToken,
) {
    loop {
        let touch = tokio::select! {
            () = shutdown.cancelled() => return,
            t = touches.recv() => t,
        };
        let Some(console) = console.upgrade() else {
            return;
        };
        match touch {
            Ok(touch) => {
                lock(&console.live).last_touch = Some((touch.clone(), Instant::now()));
                console.emit(Event::Touch { touch });
            }
            Err(broadcast::error::RecvError::Lagged(_)) => {}
            Err(broadcast::error::RecvError::Closed) => return,
        }
    }
}

async fn publish_pose(
    console: std::sync::Weak<Console>,
    mut consoles: watch::Receiver<usize>,
    shutdown: CancellationToken,
) {
    let mut tick = tokio::time::interval(POSE_INTERVAL);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            () = shutdown.cancelled() => return,
            _ = tick.tick() => {}
        }
        if *consoles.borrow_and_update() == 0 {
            // Nobody watches: wait for a console rather than poll the arm.
            tokio::select! {
                () = shutdown.cancelled() => return,
                r = consoles.changed() => if r.is_err() { return },
            }
            continue;
        }
        let Some(console) = console.upgrade() else {
            return;
        };
        if console.devices.robot.is_none() {
            continue;
        }
        let pose = console.read_pose().await.map_err(|e| e.message);
        lock(&console.live).pose = Some(pose.clone());
        let (pose, error) = match pose {
            Ok(p) => (Some(p), None),
            Err(e) => (None, Some(e)),
        };
        console.emit(Event::Pose { pose, error });
    }
}
