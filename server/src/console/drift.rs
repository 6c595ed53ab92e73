//! The drift check as a console button: two or three autonomous
//! touches of landmarks at the calibration's own hand targets, at yaws far
//! apart ([`crate::usage::drift::plan`]), run by the touch-error check's
//! machinery ([`crate::check::run`]: every pose through the motion guard,
//! halted at once by the stop button, a lost console or a lost tablet), then
//! [`crate::usage::drift::check`] on the touches and, when a capture was
//! taken since the calibration, on the fresh image: whether the calibration
//! still holds and which part moved (tablet, camera, pen).
//!
//! The whole run (plan, every touch, the verdict or why there is none) is
//! kept in the session log as one [`DriftRecord`] when it ends.

use std::sync::Arc;

use serde::Deserialize;

use super::{Console, ConsoleError, Event, Job, blocking, lock, now_unix_ms};
use crate::calibration::Calibration;
use crate::check::{self, CheckLandmark, CheckSettings, Plan, PlannedTarget, Trial, TrialOutcome};
use crate::robot::BoxFuture;
use crate::session::{DriftRecord, Entry, Session};
use crate::usage::TargetMap;
use crate::usage::drift::{self, DriftThresholds, PlannedTouch, Sighting};
use crate::usage::pen::{PenTouch, TouchTarget};

/// Request body of a drift check.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriftRequest {
    /// Which calibration (default: the latest).
    pub calibration: Option<u32>,
    /// Touches: 2 or 3 (default 3).
    pub touches: Option<usize>,
    /// The capture to compare with the calibration's image (default: the
    /// latest usable capture taken after the calibration; none: the camera
    /// is not checked).
    pub capture: Option<u32>,
    /// Heights, speeds and margin of the touches (trials is always 1).
    pub settings: Option<CheckSettings>,
    /// Flag limits (default: [`DriftThresholds::default`]).
    pub thresholds: Option<DriftThresholds>,
}

/// The landmarks of the capture `n`, or of the latest usable capture logged
/// after calibration `calibration_n` (`None`: there is none).
fn fresh_image(
    session: &Session,
    calibration_n: u32,
    n: Option<u32>,
    map: &TargetMap,
) -> Result<Option<(u32, Vec<Sighting>)>, ConsoleError> {
    let capture = match n {
        Some(n) => Some(
            session
                .captures()
                .find(|c| c.n == n)
                .ok_or_else(|| ConsoleError::not_found(format!("there is no capture {n}")))?,
        ),
        None => {
            let after = session
                .entries()
                .iter()
                .position(|e| matches!(e, Entry::Calibration(c) if c.n == calibration_n))
                .unwrap_or(0);
            session.entries()[after..]
                .iter()
                .rev()
                .find_map(|e| match e {
                    Entry::Capture(c) if c.is_usable() => Some(c),
                    _ => None,
                })
        }
    };
    Ok(capture.map(|c| {
        let seen = c
            .landmarks
            .iter()
            .filter(|l| map.landmark(l.id).is_some())
            .map(|l| Sighting {
                id: l.id,
                u: l.u,
                v: l.v,
                depth: l.depth_mm,
            })
            .collect();
        (c.n, seen)
    }))
}

/// The check plan for the drift touches: the contact plane and the box from
/// the session's recorded touches (as the touch-error check), the targets at
/// the drift plan's hand positions and yaws.
fn drift_plan(
    base: &Plan,
    calibration: &Calibration,
    touches: &[PlannedTouch],
    settings: &CheckSettings,
) -> Plan {
    let targets = touches
        .iter()
        .map(|p| {
            PlannedTarget::on_plane(
                &base.plane,
                calibration,
                p.id,
                p.hand_xy,
                p.yaw_deg,
                settings,
            )
        })
        .collect();
    Plan {
        targets,
        workspace: base.workspace,
        plane: base.plane,
    }
}

/// `report` with the touches that found no contact: the pen went the whole
/// depth limit below the expected height without touching, so the screen is
/// lower (or the pen shorter) there than calibrated, which the x, y fit of the
/// other touches cannot see — the calibration does not hold.
fn with_missed_contacts(
    mut report: drift::DriftReport,
    trials: &[Trial],
    settings: &CheckSettings,
) -> drift::DriftReport {
    for t in trials {
        if matches!(t.outcome, TrialOutcome::NoTouch) {
            report.holds = false;
            report.verdict.push(format!(
                "landmark {}: no contact within {:.1} mm below the expected height: the \
                 tablet moved (lower or tilted) or the pen is shorter; recalibrate",
                t.landmark_id, settings.depth_limit_mm
            ));
        }
    }
    report
}

/// The touches as [`drift::check`] takes them: the landmark, where the arm
/// stopped on the contact, the tablet's Δ.
fn pen_touches(trials: &[Trial]) -> Vec<PenTouch> {
    trials
        .iter()
        .filter_map(|t| match (&t.outcome, t.stopped_at) {
            (TrialOutcome::Touched { delta, .. }, Some(hand)) => Some(PenTouch {
                target: TouchTarget::Landmark(t.landmark_id),
                hand,
                delta_css: [delta.dx, delta.dy],
            }),
            _ => None,
        })
        .collect()
}

impl Console {
    /// Runs a drift check and answers with its record once it has ended and
    /// is kept. The touches run in a task of their own: a dropped request
    /// does not stop them, the stop button, a lost console or tablet do.
    ///
    /// # Errors
    /// Robot or tablet not connected, no console watching, busy, no
    /// calibration or recorded touches, a bad setting, or a target outside
    /// the motion guard's box (then nothing is sent to the robot).
    pub async fn drift_check(
        self: &Arc<Self>,
        session: &str,
        req: DriftRequest,
    ) -> Result<DriftRecord, ConsoleError> {
        let robot = self.robot()?;
        self.tablet_connected()?;
        if *self.consoles.borrow() == 0 {
            return Err(ConsoleError::conflict(
                "no console is connected: the drift check only runs while a console watches it (it halts if the console goes)",
            ));
        }
        let n_touches = req.touches.unwrap_or(3);
        if !(2..=3).contains(&n_touches) {
            return Err(ConsoleError::invalid(format!(
                "a drift check makes 2 or 3 touches, not {n_touches}"
            )));
        }
        let s = self.session(session)?;
        let (record, calibration) = self.calibration(session, req.calibration).await?;
        let map = TargetMap::from_calibration(&calibration)
            .map_err(|e| ConsoleError::conflict(format!("this calibration cannot aim: {e}")))?;
        let settings = CheckSettings {
            trials: 1,
            ..req.settings.unwrap_or_default()
        };
        let (aims, drift_no, image) = {
            let session = lock(&s);
            let touches = session.current_touches();
            let aims: Vec<CheckLandmark> = touches
                .values()
                .map(|t| CheckLandmark {
                    landmark_id: t.landmark_id,
                    u: 0.0,
                    v: 0.0,
                    depth_mm: 1.0,
                    phi_deg: t.phi_deg,
                    touched_hand: t.hand,
                })
                .collect();
            let image = fresh_image(&session, record.n, req.capture, &map)?;
            (aims, session.next_drift_no(), image)
        };
        // The recorded touches give the contact plane and the box.
        let base = check::plan(&calibration, &aims, &settings, &self.devices.workspace)
            .map_err(|e| ConsoleError::conflict(e.to_string()))?;
        let planned = drift::plan(&map, n_touches);
        let plan = drift_plan(&base, &calibration, &planned, &settings);
        let stop = self
            .claim_touches(&robot, &plan, &settings, Job::DriftChecking)
            .await?;
        let console = self.clone();
        let sid = session.to_owned();
        let thresholds = req.thresholds.unwrap_or_default();
        let calibration_n = record.n;
        let task = self.tasks.spawn(async move {
            let persist_console = console.clone();
            let persist_sid = sid.clone();
            let persist = move |trial: Trial| -> BoxFuture<'static, Result<(), String>> {
                persist_console.emit(Event::DriftTrial {
                    session: persist_sid.clone(),
                    trial,
                });
                Box::pin(async { Ok(()) })
            };
            let outcome = console
                .run_touches(robot, &plan, &settings, drift_no, &stop, &persist)
                .await;
            let (trials, verdict) = match outcome {
                Ok(report) => {
                    let touches = pen_touches(&report.trials);
                    let image = image.as_ref().map_or(&[][..], |(_, i)| i.as_slice());
                    let verdict = if report.complete {
                        drift::check(&map, &touches, image, &thresholds)
                            .map(|r| with_missed_contacts(r, &report.trials, &settings))
                            .map_err(|e| format!("no verdict from these touches: {e}"))
                    } else {
                        Err(format!(
                            "the drift check did not finish ({}): no verdict",
                            report
                                .trials
                                .iter()
                                .find_map(|t| match &t.outcome {
                                    TrialOutcome::Incomplete { reason } => Some(reason.as_str()),
                                    _ => None,
                                })
                                .unwrap_or("a touch found no contact")
                        ))
                    };
                    (report.trials, verdict)
                }
                Err(e) => (
                    Vec::new(),
                    Err(format!("the drift check did not start: {e}")),
                ),
            };
            let (report, error) = match verdict {
                Ok(r) => (Some(r), None),
                Err(e) => (None, Some(e)),
            };
            let record = DriftRecord {
                drift_no,
                calibration_n,
                capture_n: image.map(|(n, _)| n),
                planned,
                trials,
                report,
                error,
                finished_at_unix_ms: now_unix_ms(),
            };
            let kept = {
                let record = record.clone();
                blocking(move || match lock(&s).append(Entry::Drift(record))? {
                    Entry::Drift(d) => Ok(d.clone()),
                    _ => unreachable!("append returns what was appended"),
                })
                .await
            };
            match kept {
                Ok(record) => {
                    console.emit(Event::DriftDone {
                        session: sid,
                        record: record.clone(),
                    });
                    Ok(record)
                }
                Err(e) => {
                    console.emit(Event::Error {
                        message: format!("the drift check's record could not be kept: {e}"),
                    });
                    Err(e)
                }
            }
        });
        task.await
            .map_err(|e| ConsoleError::internal(format!("the drift check's task failed: {e}")))?
    }

    /// Drift check `n` (`None`: the latest).
    ///
    /// # Errors
    /// No such session or drift check.
    pub async fn drift_record(
        &self,
        session: &str,
        n: Option<u32>,
    ) -> Result<DriftRecord, ConsoleError> {
        let s = self.session(session)?;
        blocking(move || {
            lock(&s)
                .drifts()
                .filter(|d| n.is_none_or(|n| d.drift_no == n))
                .last()
                .cloned()
                .ok_or_else(|| ConsoleError::not_found("no drift check yet"))
        })
        .await
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::DensoPose;

    fn trial(id: u32, outcome: TrialOutcome) -> Trial {
        let pose = DensoPose::downward(300.0, 0.0, 200.0, 90.0);
        Trial {
            check_no: 1,
            landmark_id: id,
            trial: 0,
            target: PlannedTarget {
                landmark_id: id,
                phi_deg: 90.0,
                xy: [300.0, 0.0],
                contact_z: 200.0,
                above: pose,
                bottom: pose,
            },
            outcome,
            stopped_at: Some(pose),
        }
    }

    #[test]
    fn a_touch_without_contact_means_the_calibration_does_not_hold() {
        let quiet = drift::DriftReport {
            holds: true,
            tablet_shift_mm: [0.01, 0.0],
            tablet_moved: false,
            tool_change_mm: [0.0, 0.01],
            tool_changed: false,
            camera: None,
            touch_residual_mm: 0.0,
            thresholds: DriftThresholds::default(),
            verdict: vec!["calibration holds".into()],
        };
        let touched = TrialOutcome::Incomplete {
            reason: "stand-in for a touch".into(),
        };
        let settings = CheckSettings::default();
        let kept = with_missed_contacts(quiet.clone(), &[trial(0, touched.clone())], &settings);
        assert_eq!(kept, quiet);
        let missed = with_missed_contacts(
            quiet,
            &[trial(0, touched), trial(8, TrialOutcome::NoTouch)],
            &settings,
        );
        assert!(!missed.holds);
        assert_eq!(missed.verdict.len(), 2);
        assert!(
            missed.verdict[1].starts_with("landmark 8: no contact within 3.0 mm"),
            "{:?}",
            missed.verdict
        );
    }
}
