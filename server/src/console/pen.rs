//! Pen re-calibration after a tool change, as a console flow:
//!
//! 1. [`Console::start_pen`]: pick the calibration whose camera, tablet and
//!    stage 2 stay (this session's, another session's, or a calibration file,
//!    which is then copied into this session) and get the plan: which
//!    landmark to touch at which hand yaw (≥ 2, default 3, yaws far apart).
//! 2. Per step, [`Console::select_pen_step`] (the tablet marks the landmark),
//!    the operator jogs the pen onto it at the asked yaw (in the simulated
//!    cell [`Console::jog_pen_step`] does), and [`Console::record_pen_step`]
//!    keeps the hand pose read over b-CAP and the tablet's Δ, durably, as the
//!    record step does.
//! 3. [`Console::fit_pen`]: [`crate::usage::pen::refit_pen`] fits only the new
//!    pen offset; the calibration with the new pen is kept in the session as
//!    a new calibration (so the check and the target endpoint can use it),
//!    with the fit (new and old pen, per-touch residuals).
//!
//! Refusals name what is wrong: fewer than two touches, touches whose yaws
//! span less than [`crate::usage::pen::MIN_YAW_SPREAD_DEG`], a calibration the
//! mapping cannot use.

use serde::{Deserialize, Serialize};

use super::{ActiveLandmark, Console, ConsoleError, Event, blocking, lock, now_unix_ms};
use crate::calibration::Calibration;
use crate::calibration::fit::TouchError;
use crate::session::{
    CalibrationOrigin, CalibrationRecord, Entry, PenFitRecord, PenStart, PenStep, PenTouchRecord,
    Session,
};
use crate::usage::pen::{PenFit, PenTouch, TouchTarget, refit_pen};
use crate::usage::{TargetMap, drift};

/// Touches a pen re-calibration plans when not told.
pub const DEFAULT_PEN_TOUCHES: usize = 3;

/// Request body of [`Console::start_pen`]: which calibration, how many touches.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PenStartRequest {
    /// The calibration's number (in `session`, or in this session); `None`:
    /// the latest.
    pub calibration: Option<u32>,
    /// Another session to take the calibration from (it is copied in).
    pub session: Option<String>,
    /// A calibration file's content (what `calibration.json` downloads);
    /// copied in.
    pub calibration_json: Option<Box<Calibration>>,
    /// How many touches to plan (2 or more; default 3).
    pub touches: Option<usize>,
    /// The steps to take instead of the planned ones.
    pub steps: Option<Vec<PenStep>>,
}

/// Request body of the per-step endpoints.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PenStepRequest {
    /// 0-based step of the plan.
    pub step: Option<usize>,
}

/// What a pen fit answers.
#[derive(Debug, Clone, Serialize)]
pub struct PenFitted {
    /// The fit as logged.
    pub record: PenFitRecord,
    /// The new calibration's log record.
    pub calibration: CalibrationRecord,
}

/// `n` steps over the calibration's landmarks at yaws far apart: for 2 or 3,
/// the drift check's choice (the farthest pair at 90° and −90°, then the
/// centre at 0°); for more, landmarks evenly through the calibration's list
/// with yaws from 90° down to −90°.
pub fn plan_steps(map: &TargetMap, n: usize) -> Vec<PenStep> {
    if n <= 3 {
        return drift::plan(map, n)
            .into_iter()
            .map(|p| PenStep {
                landmark_id: p.id,
                phi_deg: p.yaw_deg,
            })
            .collect();
    }
    let count = map.landmarks.len();
    let n = n.min(count);
    (0..n)
        .map(|i| PenStep {
            landmark_id: map.landmarks[i * (count - 1) / (n - 1).max(1)].id,
            // From 90° down to −90° in equal steps, as the record step does.
            phi_deg: 90.0 - 180.0 * i as f64 / (n - 1) as f64,
        })
        .collect()
}

/// `c` with the pen `pen` and the touching errors of the fit's touches:
/// the camera, tablet and stage 2 stay as they are.
///
/// # Errors
/// The model has no pen parameters.
pub fn with_pen(
    c: &Calibration,
    fit: &PenFit,
    map: &TargetMap,
) -> Result<Calibration, ConsoleError> {
    let mut out = c.clone();
    let model = c.settings.model;
    let index = |name: &str| model.params().iter().position(|p| p.name == name);
    let (Some(ix), Some(iy)) = (index("xp"), index("yp")) else {
        return Err(ConsoleError::conflict(
            "this calibration's model has no pen parameters (xp, yp)",
        ));
    };
    out.stage1.vector[ix] = fit.pen[0];
    out.stage1.vector[iy] = fit.pen[1];
    for p in &mut out.stage1.parameters {
        match p.name.as_str() {
            "xp" => p.value = fit.pen[0],
            "yp" => p.value = fit.pen[1],
            _ => {}
        }
    }
    out.stage1.kinematics = model.kinematics(&c.capture, &out.stage1.vector);
    let k = c.mm_per_css_px;
    let te = |mm: f64| TouchError { mm, px: mm / k };
    let errors = &map.touch_errors;
    out.touch_error_stage1 = te(errors.stage1_mean);
    out.touch_error_stage2 = errors.stage2_mean.map(te);
    Ok(out)
}

fn latest_start(session: &Session) -> Result<PenStart, ConsoleError> {
    session
        .pen_starts()
        .last()
        .cloned()
        .ok_or_else(|| ConsoleError::conflict("no pen re-calibration started: start one first"))
}

fn step_of(start: &PenStart, step: Option<usize>) -> Result<(usize, PenStep), ConsoleError> {
    let k = step.ok_or_else(|| ConsoleError::invalid("say which step: {\"step\": k}"))?;
    start.steps.get(k).map(|s| (k, *s)).ok_or_else(|| {
        ConsoleError::invalid(format!(
            "pen re-calibration {} has {} steps: there is no step {k}",
            start.pen_no,
            start.steps.len()
        ))
    })
}

fn map_of(c: &Calibration) -> Result<TargetMap, ConsoleError> {
    TargetMap::from_calibration(c)
        .map_err(|e| ConsoleError::conflict(format!("this calibration cannot aim: {e}")))
}

fn append_calibration(
    session: &mut Session,
    calibration: &Calibration,
    origin: CalibrationOrigin,
) -> Result<CalibrationRecord, ConsoleError> {
    let n = session.next_calibration_no();
    let file = session.save_calibration(n, calibration)?;
    let record = CalibrationRecord {
        n,
        file,
        model: calibration.settings.model.kind,
        stage2: calibration.stage2.is_some(),
        final_total_mm: calibration.final_score().total,
        landmarks: calibration.stage1.residuals.iter().map(|r| r.id).collect(),
        origin: Some(origin),
    };
    match session.append(Entry::Calibration(record))? {
        Entry::Calibration(c) => Ok(c.clone()),
        _ => unreachable!("append returns what was appended"),
    }
}

impl Console {
    /// Starts a pen re-calibration of a calibration (copied into this session
    /// when it comes from elsewhere) and returns its plan.
    ///
    /// # Errors
    /// No such session or calibration, fewer than 2 touches asked for, a step
    /// naming a landmark the calibration does not have, a calibration the
    /// mapping cannot use, or the log cannot be written.
    pub async fn start_pen(
        &self,
        session: &str,
        req: PenStartRequest,
    ) -> Result<PenStart, ConsoleError> {
        let s = self.session(session)?;
        let n = req.touches.unwrap_or(DEFAULT_PEN_TOUCHES);
        if req.steps.as_ref().map_or(n, Vec::len) < 2 {
            return Err(ConsoleError::invalid(
                "a pen re-calibration needs at least 2 touches, at different hand yaws",
            ));
        }
        // The calibration and either its number here or how to copy it in.
        let (base, here, import) = match (req.calibration_json, &req.session) {
            (Some(c), _) => (
                *c,
                None,
                Some(CalibrationOrigin::Imported {
                    session: None,
                    calibration_n: None,
                }),
            ),
            (None, Some(other)) if other != session => {
                let (rec, c) = self.calibration(other, req.calibration).await?;
                (
                    c,
                    None,
                    Some(CalibrationOrigin::Imported {
                        session: Some(other.clone()),
                        calibration_n: Some(rec.n),
                    }),
                )
            }
            (None, _) => {
                let (rec, c) = self.calibration(session, req.calibration).await?;
                (c, Some(rec.n), None)
            }
        };
        let map = map_of(&base)?;
        let steps = match req.steps {
            Some(steps) => {
                if let Some(bad) = steps
                    .iter()
                    .find(|st| map.landmark(st.landmark_id).is_none())
                {
                    return Err(ConsoleError::invalid(format!(
                        "the calibration has no landmark {}",
                        bad.landmark_id
                    )));
                }
                steps
            }
            None => plan_steps(&map, n),
        };
        let start = blocking(move || {
            let mut session = lock(&s);
            let base_calibration_n = match (here, import) {
                (Some(n), _) => n,
                (None, Some(origin)) => append_calibration(&mut session, &base, origin)?.n,
                (None, None) => unreachable!("either this session's or imported"),
            };
            let start = PenStart {
                pen_no: session.next_pen_no(),
                base_calibration_n,
                steps,
                started_at_unix_ms: now_unix_ms(),
            };
            match session.append(Entry::PenStart(start))? {
                Entry::PenStart(p) => Ok(p.clone()),
                _ => unreachable!("append returns what was appended"),
            }
        })
        .await?;
        self.emit(Event::PenStarted {
            session: session.to_owned(),
            start: start.clone(),
        });
        Ok(start)
    }

    /// The pen step `step` of the latest pen re-calibration becomes the
    /// landmark being recorded, at the step's yaw.
    ///
    /// # Errors
    /// No pen re-calibration, no such step.
    pub async fn select_pen_step(
        &self,
        session: &str,
        step: Option<usize>,
    ) -> Result<ActiveLandmark, ConsoleError> {
        let s = self.session(session)?;
        let (layout, start) = {
            let session = lock(&s);
            (session.info().layout.clone(), latest_start(&session)?)
        };
        let (_, st) = step_of(&start, step)?;
        let mut active = Self::active_landmark(&layout, st.landmark_id)?;
        active.phi_deg = st.phi_deg;
        active.rz_deg = 180.0 - st.phi_deg;
        self.activate(session, &layout, active)
    }

    /// The simulated operator jogs the pen onto step `step`'s landmark at its
    /// yaw (simulated cell).
    ///
    /// # Errors
    /// No simulated operator, busy, no such step, or the jog failed.
    pub async fn jog_pen_step(
        &self,
        session: &str,
        step: Option<usize>,
    ) -> Result<ActiveLandmark, ConsoleError> {
        let operator = self.devices.operator.clone().ok_or_else(|| {
            ConsoleError::conflict("there is no simulated operator (only in the simulated cell): jog with the teach pendant")
        })?;
        let active = self.select_pen_step(session, step).await?;
        let _job = self.begin(super::Job::Jogging)?;
        operator
            .jog_to(active.id, active.phi_deg)
            .await
            .map_err(|e| ConsoleError::conflict(format!("the simulated jog failed: {e}")))?;
        Ok(active)
    }

    /// Records step `step`: the hand pose from the robot and the last touch's
    /// Δ, durably.
    ///
    /// # Errors
    /// As the record step: robot or tablet not connected, the step not
    /// selected, no touch yet, touch too far; no such step.
    pub async fn record_pen_step(
        &self,
        session: &str,
        step: Option<usize>,
    ) -> Result<PenTouchRecord, ConsoleError> {
        let s = self.session(session)?;
        let start = latest_start(&lock(&s))?;
        let (k, st) = step_of(&start, step)?;
        let (_, _, delta) = self.touch_on(session, st.landmark_id, Some(st.phi_deg))?;
        let hand = self.read_pose().await?;
        let record = PenTouchRecord {
            pen_no: start.pen_no,
            step: k,
            touch: PenTouch {
                target: TouchTarget::Landmark(st.landmark_id),
                hand,
                delta_css: [delta.dx, delta.dy],
            },
            phi_deg: st.phi_deg,
            delta,
            recorded_at_unix_ms: now_unix_ms(),
        };
        let record = blocking(move || match lock(&s).append(Entry::PenTouch(record))? {
            Entry::PenTouch(t) => Ok(*t),
            _ => unreachable!("append returns what was appended"),
        })
        .await?;
        self.emit(Event::PenRecorded {
            session: session.to_owned(),
            touch: record,
        });
        Ok(record)
    }

    /// Fits the new pen to the latest pen re-calibration's touches and keeps
    /// the calibration with it; returns the fit and the new calibration, and
    /// the calibration itself.
    ///
    /// # Errors
    /// 409 naming what is wrong: no pen re-calibration, fewer than 2 touches,
    /// touches all at (nearly) one yaw; or the files cannot be written.
    pub async fn fit_pen(&self, session: &str) -> Result<(PenFitted, Calibration), ConsoleError> {
        let s = self.session(session)?;
        let start = latest_start(&lock(&s))?;
        let (_, base) = self
            .calibration(session, Some(start.base_calibration_n))
            .await?;
        let result = blocking(move || {
            let mut session = lock(&s);
            let touches: Vec<PenTouch> = session
                .pen_touches(start.pen_no)
                .values()
                .map(|t| t.touch)
                .collect();
            let map = map_of(&base)?;
            let (fit, new_map) = refit_pen(&map, &touches).map_err(|e| {
                ConsoleError::conflict(format!(
                    "the pen cannot be re-fitted from {} recorded touch(es): {e}",
                    touches.len()
                ))
            })?;
            let calibration = with_pen(&base, &fit, &new_map)?;
            let pen_no = start.pen_no;
            let record = append_calibration(
                &mut session,
                &calibration,
                CalibrationOrigin::PenRefit {
                    base: start.base_calibration_n,
                    pen_no,
                },
            )?;
            let fit = PenFitRecord {
                pen_no,
                base_calibration_n: start.base_calibration_n,
                calibration_n: record.n,
                fit,
            };
            let fit = match session.append(Entry::PenFit(fit))? {
                Entry::PenFit(f) => f.clone(),
                _ => unreachable!("append returns what was appended"),
            };
            Ok((
                PenFitted {
                    record: fit,
                    calibration: record,
                },
                calibration,
            ))
        })
        .await?;
        self.emit(Event::PenFitted {
            session: session.to_owned(),
            record: result.0.record.clone(),
        });
        Ok(result)
    }
}
