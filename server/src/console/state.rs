//! What the console holds between requests: the landmark being recorded, the
//! last touch, the live hand pose, the one long job that may run (and the
//! signal that stops it); and the status the console's header shows. Plain
//! data: the console ([`super::Console`]) holds and reads it.

use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::check::StopSignal;
use crate::geometry::DensoPose;
use crate::tablet::Touch;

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
    /// The arm goes back to the capture pose.
    Returning,
    /// The robot collects touches by itself.
    Collecting,
    /// A coded capture: the tablet shows its pages while the camera grabs.
    Capturing,
}

impl Job {
    /// What runs, in words ("busy: a fit is running").
    pub fn describe(self) -> &'static str {
        match self {
            Job::Calibrating => "a fit",
            Job::Checking => "the check",
            Job::Jogging => "a jog",
            Job::DriftChecking => "the drift check",
            Job::Returning => "the move to the capture pose",
            Job::Collecting => "the automatic touch collection",
            Job::Capturing => "a capture",
        }
    }
}

#[derive(Debug, Default)]
pub(super) struct Live {
    pub(super) last_touch: Option<(Touch, Instant)>,
    pub(super) active: Option<(String, ActiveLandmark)>,
    pub(super) pose: Option<Result<DensoPose, String>>,
    pub(super) job: Option<Job>,
    /// The console page that started the job, as it named itself.
    pub(super) job_console: Option<u64>,
    pub(super) check_stop: Option<StopSignal>,
    /// The last camera check's overlay, PNG.
    pub(super) camera_check_png: Option<Arc<Vec<u8>>>,
}

/// Live status for the console's header.
#[derive(Debug, Clone, Serialize)]
pub struct ConsoleStatus {
    /// A robot is configured.
    pub robot_configured: bool,
    /// The configured robot answers: its link's last round trip succeeded,
    /// and recently ([`crate::robot::Robot::is_connected`]).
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
    /// The console page that started it, by the number it named itself
    /// with (`console` in a fit's request); `None`: not named. A page tells
    /// its own job from another console's by it, whichever of its request's
    /// answer and the job's events reaches it first.
    pub job_console: Option<u64>,
    /// Consoles connected to `/ws/console`.
    pub consoles: usize,
    /// Hand yaws to use: 90° down to −90° in equal steps (φ_m = 90 − 22.5·m for nine).
    pub phi_rule: &'static str,
}
