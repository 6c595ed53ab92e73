//! The check step: the robot touches every recorded landmark by itself at the
//! calibration's targets, every pose through the motion guard, while the
//! tablet measures the error; the trials run in a tracked task and arrive as
//! events, and the stop button, a lost console or tablet, or the daemon
//! shutting down halt them. The drift check ([`super::drift`]) runs its
//! touches through the same machinery.

use std::sync::Arc;

use serde::Deserialize;

use super::{Console, ConsoleError, Event, Job, blocking, lock, now_unix_ms};
use crate::check::{
    self, CheckError, CheckJob, CheckLandmark, CheckReport, CheckSettings, Plan, StopSignal, Trial,
};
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
        let (_, calibration) = self.calibration(session, req.calibration).await?;
        let (aims, check_no, calibration_n) = {
            let session = lock(&s);
            let capture = session
                .current_capture()
                .ok_or_else(|| ConsoleError::conflict("no usable capture: take one first"))?;
            let touches = session.current_touches();
            let aims: Vec<CheckLandmark> = session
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
                .collect();
            let calibration_n = session
                .calibrations()
                .filter(|c| req.calibration.is_none_or(|n| c.n == n))
                .last()
                .map_or(0, |c| c.n);
            (aims, session.next_check_no(), calibration_n)
        };
        let plan = check::plan(&calibration, &aims, &req.settings, &self.devices.workspace)
            .map_err(|e| ConsoleError::conflict(e.to_string()))?;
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
            live.check_stop = None;
        }
        self.emit(Event::Job { job: None });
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
        live.check_stop = Some(stop.clone());
        live.active = None;
        drop(live);
        self.emit(Event::Job { job: Some(job) });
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

pub(super) fn report_of(session: &Session, start: &CheckStart) -> CheckReport {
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
