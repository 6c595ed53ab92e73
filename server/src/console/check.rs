//! The check step: the robot touches every recorded landmark (a 3-D
//! calibration: every landmark the current capture found) by itself at the
//! calibration's targets, every pose through the motion guard, while the
//! tablet measures the error; the trials run in a tracked task and arrive as
//! events, and the stop button, a lost console or tablet, or the daemon
//! shutting down halt them. The drift check ([`super::drift`]) runs its
//! touches through the same machinery.

use std::sync::Arc;

use serde::Deserialize;

use super::{AnyCalibration, Console, ConsoleError, Event, Job, blocking, lock, now_unix_ms};
use crate::check::{
    self, CheckError, CheckJob, CheckLandmark, CheckReport, CheckSettings, Plan, SeenAim,
    StopSignal, Trial,
};
use crate::geometry::DensoPose;
use crate::robot::{BoxFuture, MotionGuard, Robot};
use crate::session::{CheckStart, Entry, Session};

/// Request body of a check.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckRequest {
    /// Which calibration (default: the latest).
    pub calibration: Option<u32>,
    /// How to run it.
    pub settings: CheckSettings,
}

impl Console {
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
    ) -> Result<(u32, Vec<check::PlannedTarget>), ConsoleError> {
        let robot = self.robot()?;
        self.tablet_connected()?;
        if *self.consoles.borrow() == 0 {
            return Err(ConsoleError::conflict(
                "no console is connected: the check only runs while a console watches it (it halts if the console goes)",
            ));
        }
        let s = self.session(session)?;
        let calibration = self.any_calibration(session, req.calibration).await?;
        let calibration_n = calibration.n();
        let (plan, check_no) = {
            let session = lock(&s);
            let plan = match &calibration {
                AnyCalibration::Planar(_, c) => check::plan(
                    c,
                    &landmark_aims(&session)?,
                    &req.settings,
                    &self.devices.workspace,
                ),
                AnyCalibration::ThreeD(_, c) => {
                    let (aims, recorded) = seen_aims(&session)?;
                    check::plan_3d(
                        &c.fit.params,
                        &c.intrinsics,
                        &aims,
                        &recorded,
                        &req.settings,
                        &self.devices.workspace,
                    )
                }
            }
            .map_err(|e| ConsoleError::conflict(e.to_string()))?;
            (plan, session.next_check_no())
        };
        let stop = self
            .claim_touches(&robot, &plan, &req.settings, Job::Checking)
            .await?;
        let start = CheckStart {
            check_no,
            calibration_n,
            settings: req.settings,
            targets: Some(plan.targets.len() as u32),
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
        self.tasks.spawn(async move {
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

    pub(super) fn end_check(&self) {
        {
            let mut live = lock(&self.live);
            live.job = None;
            live.job_console = None;
            live.check_stop = None;
        }
        self.emit(Event::Job {
            job: None,
            console: None,
        });
    }

    /// Before a check's or a drift check's touches: every pose of `plan`
    /// passes the guard here, before anything is sent, so that a refusal is
    /// the request's answer (`run` checks again); then `job` takes the
    /// console's one job slot. The signal that stops it.
    pub(super) async fn claim_touches(
        &self,
        robot: &Arc<dyn Robot>,
        plan: &Plan,
        settings: &CheckSettings,
        job: Job,
    ) -> Result<StopSignal, ConsoleError> {
        let current = self.read_pose().await?;
        let guard = MotionGuard::new(robot.clone(), plan.workspace, self.devices.max_speed);
        check::verify(&guard, plan, settings, &current)
            .map_err(|e| ConsoleError::conflict(format!("nothing was sent to the robot: {e}")))?;
        drop(guard);
        self.claim_stoppable(job)
    }

    /// Takes the console's one job slot for `job`, which STOP, the last
    /// console going or [`Self::end_check`] ends: the signal that stops it.
    pub(super) fn claim_stoppable(&self, job: Job) -> Result<StopSignal, ConsoleError> {
        let stop = StopSignal::new();
        let mut live = lock(&self.live);
        if let Some(running) = live.job {
            return Err(ConsoleError::conflict(format!(
                "busy: {} is running; wait for it or press stop",
                running.describe()
            )));
        }
        live.job = Some(job);
        live.job_console = None;
        live.check_stop = Some(stop.clone());
        live.active = None;
        drop(live);
        self.emit(Event::Job {
            job: Some(job),
            console: None,
        });
        Ok(stop)
    }

    /// Runs `plan`'s touches (a check's or a drift check's) as check number
    /// `check_no`: stopped by `stop` or the daemon's shutdown, each trial to
    /// `persist`; the running job ends with it.
    pub(super) async fn run_touches(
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
            self.tasks.spawn(async move {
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
    ) -> Result<CheckReport, ConsoleError> {
        let s = self.session(session)?;
        blocking(move || {
            let session = lock(&s);
            let start = session
                .checks()
                .filter(|c| n.is_none_or(|n| c.check_no == n))
                .last()
                .cloned()
                .ok_or_else(|| ConsoleError::not_found("no check yet"))?;
            Ok(report_of(&session, &start))
        })
        .await
    }

    /// The reports of every check run on calibration `calibration_n`, in order.
    ///
    /// # Errors
    /// No such session.
    pub async fn checks_of(
        &self,
        session: &str,
        calibration_n: u32,
    ) -> Result<Vec<CheckReport>, ConsoleError> {
        let s = self.session(session)?;
        blocking(move || {
            let session = lock(&s);
            Ok(session
                .checks()
                .filter(|c| c.calibration_n == calibration_n)
                .map(|start| report_of(&session, start))
                .collect())
        })
        .await
    }

    /// Halts the arm at once and stops a running check.
    ///
    /// # Errors
    /// Robot not connected, or the halt failed.
    pub async fn stop(&self) -> Result<bool, ConsoleError> {
        let running = lock(&self.live).check_stop.clone();
        if let Some(stop) = &running {
            stop.stop("stopped by the operator");
        }
        let robot = self.robot()?;
        robot
            .halt()
            .await
            .map_err(|e| ConsoleError::internal(format!("the halt failed: {e}")))?;
        Ok(running.is_some())
    }
}

/// The landmarks a check of a planar calibration aims at: those of the
/// current capture that have a recorded touch, at its yaw.
fn landmark_aims(session: &Session) -> Result<Vec<CheckLandmark>, ConsoleError> {
    let capture = current_capture(session)?;
    let touches = session.current_touches();
    Ok(session
        .info()
        .layout
        .landmarks
        .iter()
        .filter_map(|l| {
            let seen = capture.get(l.id)?;
            let t = touches.get(&l.id)?;
            Some(CheckLandmark {
                landmark_id: l.id,
                u: seen.u,
                v: seen.v,
                depth_mm: seen.depth_mm,
                phi_deg: t.phi_deg,
                touched_hand: t.hand,
            })
        })
        .collect())
}

/// What a check of a 3-D calibration aims at: every landmark of the current
/// capture (taken from any pose), each touched at the yaws of the recorded
/// touches, the one that landed nearest to it first (yaws the arm reached
/// there); and the hands of every recorded touch, which bound where the
/// check may go.
fn seen_aims(session: &Session) -> Result<(Vec<SeenAim>, Vec<DensoPose>), ConsoleError> {
    let capture = current_capture(session)?;
    let touches = session.current_touches();
    // (page point, yaw, hand) of every touch in force, manual or automatic.
    let layout = &session.info().layout.landmarks;
    let recorded: Vec<([f64; 2], f64, DensoPose)> = layout
        .iter()
        .filter_map(|l| touches.get(&l.id).map(|t| ([l.x, l.y], t.phi_deg, t.hand)))
        .chain(
            session
                .auto_touches()
                .map(|t| ([t.contact.x, t.contact.y], t.phi_deg, t.hand)),
        )
        .collect();
    let aims = layout
        .iter()
        .filter_map(|l| {
            let seen = capture.get(l.id)?;
            let mut by_distance: Vec<&([f64; 2], f64, DensoPose)> = recorded.iter().collect();
            let d = |p: &[f64; 2]| (p[0] - l.x).hypot(p[1] - l.y);
            by_distance.sort_by(|a, b| d(&a.0).total_cmp(&d(&b.0)));
            Some(SeenAim {
                landmark_id: l.id,
                uv: [seen.u, seen.v],
                depth_mm: seen.depth_mm,
                image_pose: capture.capture_pose,
                yaws_deg: by_distance.iter().map(|r| r.1).collect(),
            })
        })
        .collect();
    Ok((aims, recorded.into_iter().map(|r| r.2).collect()))
}

fn current_capture(session: &Session) -> Result<&crate::session::CaptureRecord, ConsoleError> {
    session
        .current_capture()
        .ok_or_else(|| ConsoleError::conflict("no usable capture: take one first"))
}

pub(super) fn report_of(session: &Session, start: &CheckStart) -> CheckReport {
    let trials: Vec<Trial> = session.check_trials().cloned().collect();
    let landmarks = start.targets.map_or_else(
        || {
            session
                .current_touches()
                .keys()
                .filter(|id| {
                    session
                        .current_capture()
                        .is_some_and(|c| c.get(**id).is_some())
                })
                .count()
        },
        |n| n as usize,
    );
    check::report(
        start.check_no,
        &trials,
        landmarks * start.settings.trials as usize,
    )
}
