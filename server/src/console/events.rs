//! What every connected console is told as it happens: the [`Event`]s the
//! console WebSocket sends as JSON text messages (`{"type": "pose", …}`).
//! This is `web/console.js`'s wire format: change it only with the page.

use serde::Serialize;

use super::autotouch::AutoTouchProgress;
use super::state::{ActiveLandmark, Job};
use crate::check::{CheckReport, Trial};
use crate::geometry::DensoPose;
use crate::session::{
    Calibration3dRecord, CalibrationRecord, CaptureRecord, DriftRecord, PenFitRecord, PenStart,
    PenTouchRecord, QualityRecord, TouchRecord,
};
use crate::tablet::Touch;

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
    /// A 3-D fit finished.
    Calibrated3d {
        /// The session.
        session: String,
        /// What was kept.
        calibration: Calibration3dRecord,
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
    /// The automatic touch collection's progress.
    AutoTouch {
        /// The session.
        session: String,
        /// What happened.
        progress: AutoTouchProgress,
    },
    /// The one long job began or ended (whichever console started it).
    Job {
        /// What runs now; `None`: nothing.
        job: Option<Job>,
        /// The console page that started it, as it named itself (see
        /// [`super::ConsoleStatus::job_console`]).
        console: Option<u64>,
    },
    /// Something went wrong outside a request.
    Error {
        /// In words.
        message: String,
    },
}
