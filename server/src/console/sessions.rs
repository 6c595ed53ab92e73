//! Sessions as the console sees them: list, create, open (kept open once
//! read), and everything about one ([`SessionView`]).

use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use super::check::report_of;
use super::{ActiveLandmark, Console, ConsoleError, blocking, lock, now_unix_ms};
use crate::check::CheckReport;
use crate::devices::default_phi_deg;
use crate::session::{
    AutoTouchRecord, Calibration3dRecord, CalibrationRecord, CaptureRecord, DriftRecord,
    PenFitRecord, PenStart, PenTouchRecord, QualityRecord, Session, SessionInfo, TouchRecord,
};

/// Request body of a new session.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewSession {
    /// A name for it.
    #[serde(default)]
    pub label: Option<String>,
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
    /// Every calibration of the paper's planar model.
    pub calibrations: Vec<CalibrationRecord>,
    /// Every 3-D calibration (numbered with the planar ones).
    pub calibrations_3d: Vec<Calibration3dRecord>,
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
    /// The touches the robot collected by itself.
    pub auto_touches: Vec<AutoTouchRecord>,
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

impl Console {
    /// Every session.
    ///
    /// # Errors
    /// No data directory, or it cannot be read.
    pub async fn list_sessions(&self) -> Result<Vec<SessionInfo>, ConsoleError> {
        let store = self.store()?.clone();
        blocking(move || Ok(store.list()?)).await
    }

    /// Creates a session with the hub's layout and screen.
    ///
    /// # Errors
    /// No data directory, or it cannot be written.
    pub async fn new_session(&self, req: NewSession) -> Result<SessionInfo, ConsoleError> {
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
    pub async fn view(&self, id: &str) -> Result<SessionView, ConsoleError> {
        let s = self.session(id)?;
        blocking(move || Ok(view_of(&lock(&s)))).await
    }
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
        calibrations_3d: session.calibrations_3d().cloned().collect(),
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
        auto_touches: session.auto_touches().copied().collect(),
        info,
    }
}
