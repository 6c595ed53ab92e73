//! Durable calibration sessions: one directory per session under the data
//! directory, holding
//!
//! | file | content |
//! |---|---|
//! | `session.json` | [`SessionInfo`]: id, label, creation time, layout and screen |
//! | `log.jsonl` | every [`Entry`] (captures, touches, automatic touches, calibrations, quality reports, check trials, pen re-calibrations, drift checks), one JSON line each, fsynced before it is acknowledged ([`log`]) |
//! | `captures/NNN/` | each capture's frame in the `camera::file` layout (`colour.png`, `depth.png`, `camera.json`) plus `overlay.png` |
//! | `calibration-NNN.json` | each [`Calibration`]: fitted, pen re-calibrated or imported |
//! | `calibration-NNN-3d.json` | each [`Calibration3d`] (the 3-D model, fitted on automatic touches; numbered with the others) |
//! | `quality-NNN.json`, `quality-NNN-map.svg` | calibration NNN's quality report (held-out error, standard errors, warnings) and its predicted touching-error map |
//! | `dataset.json` | the export: the `dataset` format `tabletcal calibrate` reads (version 2 once the session has automatic touches) |
//!
//! Nothing is overwritten or deleted: a redo of a landmark appends a new touch
//! that supersedes the earlier one (the history stays in the log), a new
//! capture supersedes the earlier capture. A restarted daemon replays the log
//! and resumes where it stopped. The export is a pure function of the current
//! samples, so the same samples always give the same bytes.
//!
//! Blocking file I/O and no tasks: the console calls it from blocking threads.
//!
//! Long because the log's record types and the store that writes and replays
//! them are one format, read together; the records are to move to their own
//! file once the automatic-touch records have landed.

pub mod log;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use protocol::layout::{Layout, Screen};
use protocol::tablet::Delta;
use serde::{Deserialize, Serialize};

use crate::calibration::Calibration;
use crate::calibration::model::ModelKind;
use crate::calibration::quality::rigid::Quality3d;
use crate::calibration::rigid::{Calibration3d, NoiseLevels, Residuals3d, RigidParams};
use crate::camera::Frame;
use crate::check::{CheckSettings, Trial};
use crate::dataset::{self, Dataset, ImagePoint, LandmarkRecord, PagePoint};
use crate::geometry::{DensoPose, Intrinsics};
use crate::usage::drift::{DriftReport, PlannedTouch};
use crate::usage::pen::{PenFit, PenTouch};
pub use log::{Log, LogError};

/// Name of the session description file.
pub const INFO_FILE: &str = "session.json";
/// Name of the session log.
pub const LOG_FILE: &str = "log.jsonl";
/// Name of the exported dataset.
pub const DATASET_FILE: &str = "dataset.json";

/// What a session is: fixed when it is created.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionInfo {
    /// The directory name: `001`, `002`, …
    pub id: String,
    /// The operator's name for it, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// When it was created, ms since the Unix epoch.
    pub created_at_unix_ms: u64,
    /// The landmarks the tablet shows.
    pub layout: Layout,
    /// The tablet screen (Δ in mm, px ↔ mm).
    pub screen: Screen,
}

/// One landmark as the capture saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeenLandmark {
    /// The landmark id.
    pub id: u32,
    /// Blob centre column, px.
    pub u: f64,
    /// Blob centre row, px.
    pub v: f64,
    /// Depth at the centre, mm.
    pub depth_mm: f64,
    /// Blob quality.
    pub blob: dataset::BlobQuality,
}

/// A capture: the frame (saved beside the log), the hand pose read from the
/// robot and what the detector found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureRecord {
    /// 1, 2, … in the session.
    pub n: u32,
    /// The folder with the frame files, relative to the session directory.
    pub dir: String,
    /// The hand pose when the frame was taken, read from the controller.
    pub capture_pose: DensoPose,
    /// The camera's intrinsics.
    pub intrinsics: Intrinsics,
    /// Every landmark found, in layout order.
    pub landmarks: Vec<SeenLandmark>,
    /// What the detector could not do, in words (empty: the capture is usable).
    pub problems: Vec<String>,
    /// RMS blob-to-grid distance, px.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit_residual_px: Option<f64>,
    /// When the frame was taken, ms since the Unix epoch.
    pub captured_at_unix_ms: u64,
}

impl CaptureRecord {
    /// True if every landmark was found (the capture can be used).
    pub fn is_usable(&self) -> bool {
        self.problems.is_empty()
    }

    /// The observation of landmark `id`.
    pub fn get(&self, id: u32) -> Option<&SeenLandmark> {
        self.landmarks.iter().find(|l| l.id == id)
    }
}

/// A recorded touch: the hand pose read from the robot while the pen rested
/// on the landmark, and the tablet's Δ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TouchRecord {
    /// 1, 2, … in the session (redos get new numbers).
    pub n: u32,
    /// The landmark touched.
    pub landmark_id: u32,
    /// The hand yaw the operator was asked to use, degrees (the paper's φ).
    pub phi_deg: f64,
    /// The hand pose read from the controller.
    pub hand: DensoPose,
    /// Δ = contact − landmark, CSS px and mm.
    pub delta: Delta,
    /// The tablet connection and contact sequence number the Δ came from.
    pub tablet_id: u64,
    /// The page's sequence number of the contact.
    pub touch_seq: u64,
    /// When it was recorded, ms since the Unix epoch.
    pub recorded_at_unix_ms: u64,
}

/// A touch the robot collected by itself (issue 15): aimed at any page point,
/// not necessarily a landmark, so it is kept as the hand pose and the contact
/// the tablet measured (a version-2 dataset's touch).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutoTouchRecord {
    /// 1, 2, … among the session's automatic touches.
    pub n: u32,
    /// The collection run it belongs to (1, 2, …).
    pub run: u32,
    /// One of the run's bootstrap touches (finding the screen).
    pub bootstrap: bool,
    /// The page point it aimed at, CSS px.
    pub aim: PagePoint,
    /// The hand yaw it used, degrees (the paper's φ).
    pub phi_deg: f64,
    /// How far the hand leaned from straight down, degrees.
    pub tilt_deg: f64,
    /// The hand pose read from the controller, pen on the glass.
    pub hand: DensoPose,
    /// The contact the tablet measured, CSS px.
    pub contact: PagePoint,
    /// The tablet connection the contact came from.
    pub tablet_id: u64,
    /// The page's sequence number of the contact.
    pub touch_seq: u64,
    /// When it was recorded, ms since the Unix epoch.
    pub recorded_at_unix_ms: u64,
}

/// A fitted calibration kept in the session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationRecord {
    /// 1, 2, … in the session.
    pub n: u32,
    /// The file with the whole [`Calibration`], relative to the session directory.
    pub file: String,
    /// The stage-1 model.
    pub model: ModelKind,
    /// Whether stage 2 ran.
    pub stage2: bool,
    /// The final fitness (F² or F¹), mm.
    pub final_total_mm: f64,
    /// The landmarks it was fitted on.
    pub landmarks: Vec<u32>,
    /// Where it came from when it was not fitted here (`None`: fitted on this
    /// session's samples).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origin: Option<CalibrationOrigin>,
}

/// A 3-D calibration kept in the session, with what the console shows of
/// it (the whole fit is in its file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration3dRecord {
    /// 1, 2, … in the session, numbered with the planar calibrations.
    pub n: u32,
    /// The file with the whole [`Calibration3d`], relative to the session
    /// directory.
    pub file: String,
    /// Where the fit started: `planar` (the paper's model on the landmark
    /// touches) or `touches` (the automatic touches alone).
    pub start: String,
    /// Camera points and touches it was fitted on.
    pub counts: [usize; 2],
    /// The fitted parameters.
    pub params: RigidParams,
    /// RMS residuals (in-sample).
    pub residuals: Residuals3d,
    /// The noise levels estimated from the data.
    pub noise: NoiseLevels,
    /// When the height gauge was open and how it was fixed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gauge: Option<String>,
    /// Its quality report (held-out touching error, standard errors,
    /// warnings); absent in logs written before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality: Option<Box<Quality3d>>,
    /// Why the quality report could not be made, when it could not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality_error: Option<String>,
}

/// How a calibration that was not fitted on the session's samples came about.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum CalibrationOrigin {
    /// Copied in from another session or a file (to re-calibrate its pen).
    Imported {
        /// The session it came from (`None`: a file).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        session: Option<String>,
        /// Its number there.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        calibration_n: Option<u32>,
    },
    /// Calibration `base` of this session with only the pen re-fitted
    /// (pen re-calibration `pen_no`).
    PenRefit {
        /// The calibration whose camera, tablet and stage 2 it keeps.
        base: u32,
        /// The pen re-calibration.
        pen_no: u32,
    },
}

/// A quality report kept beside calibration `calibration_n`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QualityRecord {
    /// The calibration assessed.
    pub calibration_n: u32,
    /// The whole report (`quality::QualityReport`), relative to the session directory.
    pub file: String,
    /// The predicted touching-error map as SVG, when one was made.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map_file: Option<String>,
    /// Held-out mean touching error, stage 1, mm.
    pub held_out_stage1_mm: f64,
    /// Held-out mean touching error, stages 1 + 2, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_out_stage2_mm: Option<f64>,
    /// Warnings that are not known model symmetries.
    pub problems: usize,
}

/// One step of a pen re-calibration: which landmark, at which hand yaw.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PenStep {
    /// The landmark to touch.
    pub landmark_id: u32,
    /// The hand yaw to touch it at, degrees (the paper's φ; DENSO RZ = 180 − φ).
    pub phi_deg: f64,
}

/// The start of a pen re-calibration after a tool change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PenStart {
    /// 1, 2, … in the session.
    pub pen_no: u32,
    /// The calibration (of this session) whose pen is replaced.
    pub base_calibration_n: u32,
    /// The touches to make.
    pub steps: Vec<PenStep>,
    /// When it started, ms since the Unix epoch.
    pub started_at_unix_ms: u64,
}

/// A touch of a pen re-calibration (redo: a later touch of the same step
/// supersedes it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PenTouchRecord {
    /// The pen re-calibration.
    pub pen_no: u32,
    /// 0-based step of its plan.
    pub step: usize,
    /// The touch: the landmark aimed at, the hand pose read from the
    /// controller, the tablet's Δ in CSS px.
    pub touch: PenTouch,
    /// The hand yaw asked for, degrees.
    pub phi_deg: f64,
    /// Δ = contact − landmark, CSS px and mm, as the tablet reported it.
    pub delta: Delta,
    /// When it was recorded, ms since the Unix epoch.
    pub recorded_at_unix_ms: u64,
}

/// The result of a pen re-calibration: the fit and the calibration it made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PenFitRecord {
    /// The pen re-calibration.
    pub pen_no: u32,
    /// The calibration whose pen was replaced.
    pub base_calibration_n: u32,
    /// The new calibration (same camera, tablet and stage 2; the new pen).
    pub calibration_n: u32,
    /// The fit: new and old pen, standard errors, per-touch residuals.
    pub fit: PenFit,
}

/// A drift check: the autonomous touches and what they say.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriftRecord {
    /// 1, 2, … in the session.
    pub drift_no: u32,
    /// The calibration checked.
    pub calibration_n: u32,
    /// The capture compared with the calibration's image (`None`: the camera
    /// was not checked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capture_n: Option<u32>,
    /// The planned touches (landmark, yaw, the calibration's hand target).
    pub planned: Vec<PlannedTouch>,
    /// Every touch as it ran (per-touch Δ, where the arm stopped); the
    /// trials' `check_no` is this drift check's number.
    pub trials: Vec<Trial>,
    /// The verdict, when the touches allowed one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub report: Option<DriftReport>,
    /// Why there is no verdict.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// When it ended, ms since the Unix epoch.
    pub finished_at_unix_ms: u64,
}

/// The start of a touch-error check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckStart {
    /// 1, 2, … in the session.
    pub check_no: u32,
    /// The calibration checked.
    pub calibration_n: u32,
    /// How it runs.
    pub settings: CheckSettings,
    /// The landmarks it aims at (`None` in logs from before it was kept:
    /// then the touched landmarks of the current capture).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub targets: Option<u32>,
    /// When it started, ms since the Unix epoch.
    pub started_at_unix_ms: u64,
}

/// One line of the session log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Entry {
    /// A capture (redo: a later capture supersedes it).
    Capture(CaptureRecord),
    /// A touch (redo: a later touch of the same landmark supersedes it).
    Touch(TouchRecord),
    /// A fitted calibration.
    Calibration(CalibrationRecord),
    /// A check began.
    CheckStart(CheckStart),
    /// One check trial, whatever its outcome.
    CheckTrial(Trial),
    /// A calibration's quality report (kept beside it).
    Quality(QualityRecord),
    /// A pen re-calibration began.
    PenStart(PenStart),
    /// One of its touches.
    PenTouch(PenTouchRecord),
    /// It was fitted.
    PenFit(PenFitRecord),
    /// A drift check ended.
    Drift(DriftRecord),
    /// A touch the robot collected by itself.
    AutoTouch(AutoTouchRecord),
    /// A fitted 3-D calibration.
    Calibration3d(Calibration3dRecord),
}

/// Why a session operation failed.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// A file could not be read or written.
    #[error(transparent)]
    Log(#[from] LogError),
    /// A file is not what it should be.
    #[error("{}: {message}", path.display())]
    Bad {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// There is no session with this id.
    #[error("there is no session {0:?}: pick one from the session list or create one")]
    NoSuchSession(String),
    /// The session has not the samples asked for yet (to export or fit):
    /// the message names the step that makes them.
    #[error("{0}")]
    NotReady(String),
    /// The frame files could not be written.
    #[error("cannot save the frame: {0}")]
    Frame(String),
}

/// The data directory: one subdirectory per session.
#[derive(Debug, Clone)]
pub struct SessionStore {
    root: PathBuf,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SessionError + '_ {
    move |source| {
        SessionError::Log(LogError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}

/// A session id is what [`SessionStore::create`] makes: digits only (so no
/// path tricks reach the file system).
pub fn is_valid_id(id: &str) -> bool {
    !id.is_empty() && id.len() <= 12 && id.bytes().all(|b| b.is_ascii_digit())
}

impl SessionStore {
    /// Opens (creating it if needed) the data directory `root`.
    ///
    /// # Errors
    /// [`SessionError::Log`] when it cannot be created.
    pub fn open(root: &Path) -> Result<Self, SessionError> {
        std::fs::create_dir_all(root).map_err(io(root))?;
        Ok(Self {
            root: root.to_path_buf(),
        })
    }

    /// The data directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Every session, oldest first.
    ///
    /// # Errors
    /// The data directory or a `session.json` cannot be read.
    pub fn list(&self) -> Result<Vec<SessionInfo>, SessionError> {
        let mut out = Vec::new();
        for entry in std::fs::read_dir(&self.root).map_err(io(&self.root))? {
            let entry = entry.map_err(io(&self.root))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if !is_valid_id(&name) || !entry.path().join(INFO_FILE).exists() {
                continue;
            }
            out.push(read_info(&entry.path())?);
        }
        out.sort_by(|a, b| a.id.cmp(&b.id));
        Ok(out)
    }

    /// Creates the next session (`001`, `002`, …) and opens it.
    ///
    /// # Errors
    /// The directory or its files cannot be written.
    pub fn create(
        &self,
        label: Option<String>,
        layout: Layout,
        screen: Screen,
        now_unix_ms: u64,
    ) -> Result<Session, SessionError> {
        let mut next = self
            .list()?
            .iter()
            .filter_map(|s| s.id.parse::<u32>().ok())
            .max()
            .unwrap_or(0)
            + 1;
        let (id, dir) = loop {
            let id = format!("{next:03}");
            let dir = self.root.join(&id);
            match std::fs::create_dir(&dir) {
                Ok(()) => break (id, dir),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => next += 1,
                Err(e) => return Err(io(&dir)(e)),
            }
        };
        let info = SessionInfo {
            id,
            label: label.filter(|l| !l.trim().is_empty()),
            created_at_unix_ms: now_unix_ms,
            layout,
            screen,
        };
        let bytes = serde_json::to_vec_pretty(&info).expect("session info serialises");
        log::write_atomic(&dir.join(INFO_FILE), &bytes)?;
        log::sync_dir(&self.root)?;
        Session::open(&dir)
    }

    /// Opens session `id`, replaying its log.
    ///
    /// # Errors
    /// [`SessionError::NoSuchSession`], or its files cannot be read.
    pub fn open_session(&self, id: &str) -> Result<Session, SessionError> {
        let dir = self.root.join(id);
        if !is_valid_id(id) || !dir.join(INFO_FILE).exists() {
            return Err(SessionError::NoSuchSession(id.to_owned()));
        }
        Session::open(&dir)
    }
}

fn read_info(dir: &Path) -> Result<SessionInfo, SessionError> {
    let path = dir.join(INFO_FILE);
    let text = std::fs::read(&path).map_err(io(&path))?;
    serde_json::from_slice(&text).map_err(|e| SessionError::Bad {
        path,
        message: e.to_string(),
    })
}

/// An open session: its description, its log and everything in it.
#[derive(Debug)]
pub struct Session {
    dir: PathBuf,
    info: SessionInfo,
    log: Log,
    entries: Vec<Entry>,
}

impl Session {
    fn open(dir: &Path) -> Result<Self, SessionError> {
        let info = read_info(dir)?;
        let (log, entries) = Log::open(&dir.join(LOG_FILE))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            info,
            log,
            entries,
        })
    }

    /// The session directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// What the session is.
    pub fn info(&self) -> &SessionInfo {
        &self.info
    }

    /// Everything recorded, in order.
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// Appends `entry` durably (written and fsynced) and returns it as stored.
    ///
    /// # Errors
    /// [`SessionError::Log`]; the entry is then not recorded.
    pub fn append(&mut self, entry: Entry) -> Result<&Entry, SessionError> {
        let stored = self.log.append(&entry)?;
        self.entries.push(stored);
        Ok(self.entries.last().expect("just pushed"))
    }

    /// Every capture, oldest first.
    pub fn captures(&self) -> impl Iterator<Item = &CaptureRecord> {
        self.entries.iter().filter_map(|e| match e {
            Entry::Capture(c) => Some(c),
            _ => None,
        })
    }

    /// The capture in force: the latest usable one.
    pub fn current_capture(&self) -> Option<&CaptureRecord> {
        self.captures().filter(|c| c.is_usable()).last()
    }

    /// Every touch ever recorded, superseded ones included, oldest first.
    pub fn touch_history(&self) -> impl Iterator<Item = &TouchRecord> {
        self.entries.iter().filter_map(|e| match e {
            Entry::Touch(t) => Some(t),
            _ => None,
        })
    }

    /// The touch in force for each landmark (the latest), by landmark id.
    pub fn current_touches(&self) -> BTreeMap<u32, &TouchRecord> {
        let mut out = BTreeMap::new();
        for t in self.touch_history() {
            out.insert(t.landmark_id, t);
        }
        out
    }

    /// Every calibration, oldest first.
    pub fn calibrations(&self) -> impl Iterator<Item = &CalibrationRecord> {
        self.entries.iter().filter_map(|e| match e {
            Entry::Calibration(c) => Some(c),
            _ => None,
        })
    }

    /// Every 3-D calibration, oldest first.
    pub fn calibrations_3d(&self) -> impl Iterator<Item = &Calibration3dRecord> {
        self.entries.iter().filter_map(|e| match e {
            Entry::Calibration3d(c) => Some(c),
            _ => None,
        })
    }

    /// Every check trial, oldest first.
    pub fn check_trials(&self) -> impl Iterator<Item = &Trial> {
        self.entries.iter().filter_map(|e| match e {
            Entry::CheckTrial(t) => Some(t),
            _ => None,
        })
    }

    /// Every check start, oldest first.
    pub fn checks(&self) -> impl Iterator<Item = &CheckStart> {
        self.entries.iter().filter_map(|e| match e {
            Entry::CheckStart(c) => Some(c),
            _ => None,
        })
    }

    /// Every quality report, oldest first.
    pub fn qualities(&self) -> impl Iterator<Item = &QualityRecord> {
        self.entries.iter().filter_map(|e| match e {
            Entry::Quality(q) => Some(q),
            _ => None,
        })
    }

    /// Every pen re-calibration start, oldest first.
    pub fn pen_starts(&self) -> impl Iterator<Item = &PenStart> {
        self.entries.iter().filter_map(|e| match e {
            Entry::PenStart(p) => Some(p),
            _ => None,
        })
    }

    /// The touch in force for each step of pen re-calibration `pen_no` (the
    /// latest per step), by step.
    pub fn pen_touches(&self, pen_no: u32) -> BTreeMap<usize, &PenTouchRecord> {
        let mut out = BTreeMap::new();
        for e in &self.entries {
            if let Entry::PenTouch(t) = e {
                if t.pen_no == pen_no {
                    out.insert(t.step, t);
                }
            }
        }
        out
    }

    /// Every pen re-calibration fit, oldest first.
    pub fn pen_fits(&self) -> impl Iterator<Item = &PenFitRecord> {
        self.entries.iter().filter_map(|e| match e {
            Entry::PenFit(p) => Some(p),
            _ => None,
        })
    }

    /// Every drift check, oldest first.
    pub fn drifts(&self) -> impl Iterator<Item = &DriftRecord> {
        self.entries.iter().filter_map(|e| match e {
            Entry::Drift(d) => Some(d),
            _ => None,
        })
    }

    /// The number the next pen re-calibration gets.
    pub fn next_pen_no(&self) -> u32 {
        self.pen_starts().map(|p| p.pen_no).max().unwrap_or(0) + 1
    }

    /// The number the next drift check gets.
    pub fn next_drift_no(&self) -> u32 {
        self.drifts().map(|d| d.drift_no).max().unwrap_or(0) + 1
    }

    /// Writes `bytes` durably as `name` in the session directory (a report
    /// beside a calibration); returns the name.
    ///
    /// # Errors
    /// [`SessionError::Log`].
    pub fn save_file(&self, name: &str, bytes: &[u8]) -> Result<String, SessionError> {
        log::write_atomic(&self.dir.join(name), bytes)?;
        Ok(name.to_owned())
    }

    /// Reads a file of the session directory (as [`Session::save_file`] wrote it).
    ///
    /// # Errors
    /// [`SessionError::Log`] naming the file.
    pub fn read_file(&self, name: &str) -> Result<Vec<u8>, SessionError> {
        let path = self.dir.join(name);
        std::fs::read(&path).map_err(io(&path))
    }

    /// Every automatic touch, oldest first.
    pub fn auto_touches(&self) -> impl Iterator<Item = &AutoTouchRecord> {
        self.entries.iter().filter_map(|e| match e {
            Entry::AutoTouch(t) => Some(t),
            _ => None,
        })
    }

    /// The number the next automatic touch gets, and the next run's.
    pub fn next_auto_touch_no(&self) -> (u32, u32) {
        let last = self.auto_touches().last();
        (last.map_or(1, |t| t.n + 1), last.map_or(1, |t| t.run + 1))
    }

    /// The number the next capture gets.
    pub fn next_capture_no(&self) -> u32 {
        self.captures().map(|c| c.n).max().unwrap_or(0) + 1
    }

    /// The number the next touch gets.
    pub fn next_touch_no(&self) -> u32 {
        self.touch_history().map(|t| t.n).max().unwrap_or(0) + 1
    }

    /// The number the next calibration gets.
    pub fn next_calibration_no(&self) -> u32 {
        let planar = self.calibrations().map(|c| c.n);
        planar
            .chain(self.calibrations_3d().map(|c| c.n))
            .max()
            .unwrap_or(0)
            + 1
    }

    /// The number the next check gets.
    pub fn next_check_no(&self) -> u32 {
        self.checks().map(|c| c.check_no).max().unwrap_or(0) + 1
    }

    /// Writes capture `n`'s frame and overlay into `captures/NNN/` durably and
    /// returns the folder relative to the session directory.
    ///
    /// # Errors
    /// [`SessionError::Frame`] or [`SessionError::Log`] naming the file.
    pub fn save_frame(
        &self,
        n: u32,
        frame: &Frame,
        overlay: &image::RgbImage,
    ) -> Result<String, SessionError> {
        use crate::camera::file::{CAMERA_FILE, COLOUR_FILE, DEPTH_FILE, OVERLAY_FILE};
        let rel = format!("captures/{n:03}");
        let dir = self.dir.join(&rel);
        crate::camera::file::save(frame, &dir).map_err(|e| SessionError::Frame(e.to_string()))?;
        let overlay_path = dir.join(OVERLAY_FILE);
        overlay
            .save_with_format(&overlay_path, image::ImageFormat::Png)
            .map_err(|e| SessionError::Frame(format!("{}: {e}", overlay_path.display())))?;
        for f in [COLOUR_FILE, DEPTH_FILE, CAMERA_FILE, OVERLAY_FILE] {
            log::sync_file(&dir.join(f))?;
        }
        log::sync_dir(&dir)?;
        log::sync_dir(&self.dir.join("captures"))?;
        log::sync_dir(&self.dir)?;
        Ok(rel)
    }

    /// Writes a coded capture's pages (one summed image each and the page
    /// list, [`crate::camera::pages`]) beside capture `n`'s frame files,
    /// durably: the capture then detects offline as it did.
    ///
    /// # Errors
    /// [`SessionError::Frame`] naming the file that could not be written.
    pub fn save_pages(&self, n: u32, pages: &crate::vision::Pages) -> Result<(), SessionError> {
        let dir = self.dir.join(format!("captures/{n:03}"));
        let written = crate::camera::pages::save_pages(&dir, pages)
            .map_err(|e| SessionError::Frame(e.to_string()))?;
        for f in &written {
            log::sync_file(f)?;
        }
        log::sync_dir(&dir)?;
        Ok(())
    }

    /// Writes calibration `n` durably and returns its file name.
    ///
    /// # Errors
    /// [`SessionError::Log`].
    pub fn save_calibration(&self, n: u32, c: &Calibration) -> Result<String, SessionError> {
        let name = format!("calibration-{n:03}.json");
        let bytes = serde_json::to_vec_pretty(c).expect("a calibration serialises");
        log::write_atomic(&self.dir.join(&name), &bytes)?;
        Ok(name)
    }

    /// Writes 3-D calibration `n` durably; returns its file name.
    ///
    /// # Errors
    /// The file cannot be written.
    pub fn save_calibration_3d(&self, n: u32, c: &Calibration3d) -> Result<String, SessionError> {
        let name = format!("calibration-{n:03}-3d.json");
        let bytes = serde_json::to_vec_pretty(c).expect("a 3-D calibration serialises");
        log::write_atomic(&self.dir.join(&name), &bytes)?;
        Ok(name)
    }

    /// Reads a saved 3-D calibration.
    ///
    /// # Errors
    /// The file is missing or not a 3-D calibration.
    pub fn load_calibration_3d(
        &self,
        rec: &Calibration3dRecord,
    ) -> Result<Calibration3d, SessionError> {
        let path = self.dir.join(&rec.file);
        let text = std::fs::read(&path).map_err(io(&path))?;
        serde_json::from_slice(&text).map_err(|e| SessionError::Bad {
            path,
            message: e.to_string(),
        })
    }

    /// Reads a saved calibration.
    ///
    /// # Errors
    /// The file is missing or not a calibration.
    pub fn load_calibration(&self, rec: &CalibrationRecord) -> Result<Calibration, SessionError> {
        let path = self.dir.join(&rec.file);
        let text = std::fs::read(&path).map_err(io(&path))?;
        serde_json::from_slice(&text).map_err(|e| SessionError::Bad {
            path,
            message: e.to_string(),
        })
    }

    /// The current samples as a dataset: the current capture's intrinsics and
    /// pose, and every landmark with both an observation and a touch, in
    /// layout order.
    ///
    /// # Errors
    /// [`SessionError::NotReady`] without a usable capture or any touch.
    pub fn dataset(&self) -> Result<Dataset, SessionError> {
        let capture = self.current_capture().ok_or_else(|| {
            SessionError::NotReady(
                "no usable capture yet: take one in the capture step (every landmark found)".into(),
            )
        })?;
        let touches = self.current_touches();
        let landmarks: Vec<LandmarkRecord> = self
            .info
            .layout
            .landmarks
            .iter()
            .filter_map(|l| {
                let seen = capture.get(l.id)?;
                let touch = touches.get(&l.id)?;
                Some(LandmarkRecord {
                    id: l.id,
                    page: PagePoint { x: l.x, y: l.y },
                    image: ImagePoint {
                        u: seen.u,
                        v: seen.v,
                    },
                    depth_mm: seen.depth_mm,
                    blob: Some(seen.blob),
                    touch: dataset::LandmarkTouch {
                        hand: touch.hand,
                        delta: dataset::TouchDelta {
                            dx: touch.delta.dx,
                            dy: touch.delta.dy,
                        },
                    },
                })
            })
            .collect();
        if landmarks.is_empty() {
            return Err(SessionError::NotReady(
                "no landmark has been recorded yet: record the landmarks in the record step first"
                    .into(),
            ));
        }
        Ok(Dataset {
            format: dataset::FORMAT.into(),
            version: dataset::VERSION,
            screen: self.info.screen,
            intrinsics: capture.intrinsics,
            capture_pose: capture.capture_pose,
            landmarks,
            bounds: None,
            meta: Some(self.export_meta(capture)),
        })
    }

    /// The session, its label and capture, and where the file came from.
    fn export_meta(&self, capture: &CaptureRecord) -> serde_json::Value {
        let mut meta = serde_json::Map::new();
        meta.insert("session".into(), self.info.id.clone().into());
        if let Some(label) = &self.info.label {
            meta.insert("label".into(), label.clone().into());
        }
        meta.insert("capture".into(), capture.dir.clone().into());
        meta.insert("source".into(), "tabletcal console".into());
        serde_json::Value::Object(meta)
    }

    /// The current samples as a version-2 dataset: the current capture with
    /// every landmark it found (touched or not, in layout order), the
    /// landmark touches (each aimed at its landmark), then the automatic
    /// touches (the bootstrap's included), each aimed at no landmark. The 3-D
    /// model fits it, also with automatic touches only.
    ///
    /// # Errors
    /// [`SessionError::NotReady`] without a usable capture or any touch.
    pub fn dataset_v2(&self) -> Result<dataset::v2::DatasetV2, SessionError> {
        use dataset::v2;
        let capture = self.current_capture().ok_or_else(|| {
            SessionError::NotReady(
                "no usable capture yet: take one in the capture step (every landmark found)".into(),
            )
        })?;
        let layout = &self.info.layout.landmarks;
        let seen = layout
            .iter()
            .filter_map(|l| {
                let s = capture.get(l.id)?;
                Some(v2::SeenLandmark {
                    id: l.id,
                    page: PagePoint { x: l.x, y: l.y },
                    image: ImagePoint { u: s.u, v: s.v },
                    depth_mm: s.depth_mm,
                    blob: Some(s.blob),
                })
            })
            .collect();
        let current = self.current_touches();
        let mut touches: Vec<v2::TouchRecord> = layout
            .iter()
            .filter_map(|l| {
                let t = current.get(&l.id)?;
                Some(v2::TouchRecord {
                    hand: t.hand,
                    contact: PagePoint {
                        x: l.x + t.delta.dx,
                        y: l.y + t.delta.dy,
                    },
                    landmark: Some(l.id),
                })
            })
            .collect();
        touches.extend(self.auto_touches().map(|t| v2::TouchRecord {
            hand: t.hand,
            contact: t.contact,
            landmark: None,
        }));
        if touches.is_empty() {
            return Err(SessionError::NotReady(
                "no touch has been recorded yet: record landmarks or collect touches \
                 automatically first"
                    .into(),
            ));
        }
        Ok(v2::DatasetV2 {
            format: dataset::FORMAT.to_string(),
            version: v2::VERSION_2,
            screen: self.info.screen,
            page: None,
            intrinsics: capture.intrinsics,
            captures: vec![v2::CaptureRecord {
                hand: capture.capture_pose,
                landmarks: seen,
            }],
            touches,
            bounds: None,
            meta: Some(self.export_meta(capture)),
        })
    }

    /// Writes the dataset as `dataset.json` in the session directory (beside
    /// `captures/`) and returns its text: version 1 ([`Session::dataset`]),
    /// or version 2 ([`Session::dataset_v2`]) once the session has automatic
    /// touches.
    ///
    /// # Errors
    /// As [`Session::dataset`], or the file cannot be written.
    pub fn export(&self) -> Result<String, SessionError> {
        let text = if self.auto_touches().next().is_some() {
            self.dataset_v2()?.to_json()
        } else {
            self.dataset()?.to_json()
        };
        log::write_atomic(&self.dir.join(DATASET_FILE), text.as_bytes())?;
        Ok(text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("tabletcal-session-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn capture(n: u32, layout: &Layout) -> CaptureRecord {
        CaptureRecord {
            n,
            dir: format!("captures/{n:03}"),
            capture_pose: DensoPose::new(320.0, -70.0, 290.0, 180.0, 0.0, 180.0),
            intrinsics: Intrinsics {
                width: 640,
                height: 480,
                fx: 617.7,
                fy: 617.7,
                cx: 316.5,
                cy: 242.3,
            },
            landmarks: layout
                .landmarks
                .iter()
                .map(|l| SeenLandmark {
                    id: l.id,
                    u: l.x / 3.0 + f64::from(n),
                    v: l.y / 3.0,
                    depth_mm: 168.0 + 0.1 * f64::from(l.id),
                    blob: dataset::BlobQuality {
                        area_px: 9.0,
                        contrast: 0.8,
                        depth_spread_mm: 0.3,
                    },
                })
                .collect(),
            problems: vec![],
            fit_residual_px: Some(0.1),
            captured_at_unix_ms: 1,
        }
    }

    fn touch(n: u32, id: u32, x: f64) -> TouchRecord {
        TouchRecord {
            n,
            landmark_id: id,
            phi_deg: 90.0 - 22.5 * f64::from(id),
            hand: DensoPose::downward(x, 0.1 * f64::from(id), 230.8, 90.0),
            delta: Delta {
                landmark_id: id,
                dx: -1.0,
                dy: 2.0,
                dx_mm: -0.19,
                dy_mm: 0.38,
            },
            tablet_id: 1,
            touch_seq: u64::from(n),
            recorded_at_unix_ms: u64::from(n) * 1000,
        }
    }

    fn auto_touch(n: u32) -> AutoTouchRecord {
        AutoTouchRecord {
            n,
            run: 1,
            bootstrap: n == 1,
            aim: PagePoint { x: 600.0, y: 400.0 },
            phi_deg: 30.0 * f64::from(n),
            tilt_deg: 0.0,
            hand: DensoPose::downward(300.0 + f64::from(n), -70.0, 228.5, 30.0 * f64::from(n)),
            contact: PagePoint {
                x: 600.0 + f64::from(n),
                y: 401.5,
            },
            tablet_id: 1,
            touch_seq: u64::from(n),
            recorded_at_unix_ms: 2000 + u64::from(n),
        }
    }

    #[test]
    fn a_reopened_session_has_every_entry_and_redo_supersedes() {
        let root = tmp("redo");
        let store = SessionStore::open(&root).unwrap();
        let layout = Layout::paper();
        let mut s = store
            .create(
                Some("bench".into()),
                layout.clone(),
                Screen::SURFACE_PRO_7,
                5,
            )
            .unwrap();
        assert_eq!(s.info().id, "001");
        s.append(Entry::Capture(capture(1, &layout))).unwrap();
        s.append(Entry::Touch(touch(1, 0, 289.0))).unwrap();
        s.append(Entry::Touch(touch(2, 1, 347.0))).unwrap();
        s.append(Entry::Touch(touch(3, 0, 289.5))).unwrap();
        let before = s.export().unwrap();
        drop(s);
        let s = store.open_session("001").unwrap();
        assert_eq!(s.touch_history().count(), 3);
        let current = s.current_touches();
        assert_eq!(current.len(), 2);
        assert_eq!(current[&0].n, 3, "the redo is the touch in force");
        assert!((current[&0].hand.x - 289.5).abs() < 1e-12);
        let ds = s.dataset().unwrap();
        assert_eq!(
            ds.landmarks.iter().map(|l| l.id).collect::<Vec<_>>(),
            [0, 1]
        );
        assert_eq!(s.export().unwrap(), before, "same samples, same bytes");
        assert_eq!(s.next_touch_no(), 4);
        let again = store
            .create(None, layout, Screen::SURFACE_PRO_7, 6)
            .unwrap();
        assert_eq!(again.info().id, "002");
        assert_eq!(store.list().unwrap().len(), 2);
    }

    #[test]
    fn automatic_touches_join_the_export_as_version_2() {
        use crate::dataset::v2::{AnyDataset, DatasetV2};
        let root = tmp("auto-export");
        let store = SessionStore::open(&root).unwrap();
        let layout = Layout::paper();
        let mut s = store
            .create(None, layout.clone(), Screen::SURFACE_PRO_7, 5)
            .unwrap();
        s.append(Entry::Capture(capture(1, &layout))).unwrap();
        for id in 0..4 {
            s.append(Entry::Touch(touch(
                id + 1,
                id,
                289.0 + 20.0 * f64::from(id),
            )))
            .unwrap();
        }
        let v1 = s.export().unwrap();
        assert_eq!(AnyDataset::from_json(&v1).unwrap().version(), 1);
        let (a, b) = (auto_touch(1), auto_touch(2));
        s.append(Entry::AutoTouch(a)).unwrap();
        s.append(Entry::AutoTouch(b)).unwrap();
        let text = s.export().unwrap();
        let d = DatasetV2::from_json(&text).unwrap();
        d.validate().unwrap();
        assert_eq!(d.version, 2);
        assert_eq!(d.captures.len(), 1);
        assert_eq!(d.touches.len(), 6);
        assert_eq!(d.touches[0].landmark, Some(0));
        for (t, r) in d.touches[4..].iter().zip([a, b]) {
            assert_eq!(t.landmark, None);
            assert_eq!((t.hand, t.contact), (r.hand, r.contact));
        }
        let on_disk = std::fs::read_to_string(s.dir().join(DATASET_FILE)).unwrap();
        assert_eq!(on_disk, text);
        // The same samples, the same bytes, after a restart too.
        drop(s);
        let s = store.open_session("001").unwrap();
        assert_eq!(s.export().unwrap(), text);
    }

    #[test]
    fn export_needs_a_capture_and_a_touch() {
        let root = tmp("notready");
        let store = SessionStore::open(&root).unwrap();
        let layout = Layout::paper();
        let mut s = store
            .create(None, layout.clone(), Screen::SURFACE_PRO_7, 5)
            .unwrap();
        let err = s.dataset().unwrap_err();
        assert!(err.to_string().contains("no usable capture"), "{err}");
        let mut bad = capture(1, &layout);
        bad.problems = vec!["landmark 4: no blob".into()];
        s.append(Entry::Capture(bad)).unwrap();
        assert!(s.current_capture().is_none());
        s.append(Entry::Capture(capture(2, &layout))).unwrap();
        let err = s.dataset().unwrap_err();
        assert!(err.to_string().contains("no landmark"), "{err}");
        assert!(matches!(
            store.open_session("../etc"),
            Err(SessionError::NoSuchSession(_))
        ));
    }

    #[test]
    fn a_3d_calibration_is_kept_and_numbered_with_the_planar_ones() {
        use crate::calibration::rigid::{NoiseLevels, Residuals3d, RigidParams};
        let root = tmp("three-d");
        let store = SessionStore::open(&root).unwrap();
        let mut s = store
            .create(None, Layout::paper(), Screen::SURFACE_PRO_7, 5)
            .unwrap();
        assert_eq!(s.next_calibration_no(), 1);
        let pose = DensoPose::new(1.0, 2.0, 3.0, 180.0, 0.0, 90.0);
        let record = Calibration3dRecord {
            n: 1,
            file: "calibration-001-3d.json".into(),
            start: "touches".into(),
            counts: [9, 12],
            params: RigidParams {
                hand_to_camera: pose,
                pen_tip: [0.0, -22.0, 150.0],
                base_to_tablet: pose,
            },
            residuals: Residuals3d {
                camera_rms_mm: 0.04,
                touch_rms_mm: 0.004,
                touch_plane_rms_mm: 0.001,
            },
            noise: NoiseLevels::START,
            gauge: None,
            quality: None,
            quality_error: Some("the quality report holds touches out".into()),
        };
        s.append(Entry::Calibration3d(record.clone())).unwrap();
        drop(s);
        let s = store.open_session("001").unwrap();
        assert_eq!(s.calibrations_3d().collect::<Vec<_>>(), [&record]);
        assert_eq!(s.calibrations().count(), 0);
        assert_eq!(s.next_calibration_no(), 2, "one numbering for both models");
    }
}
