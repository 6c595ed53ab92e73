//! The check's motion: for each planned target, travel above it, descend
//! slowly until the tablet reports the touch (or the depth limit), halt at
//! once on the touch, keep the trial, lift; repeat.
//!
//! Every pose is checked against the motion guard before the first command is
//! sent, and every command then goes through that guard. A [`StopSignal`]
//! (the stop button, a lost console) or a lost tablet halts the arm at once
//! and ends the check with the trial marked incomplete; the arm then stays
//! where it halted.

use std::sync::{Arc, Mutex};

use tokio::sync::broadcast::error::RecvError;
use tokio::sync::{broadcast, watch};
use tokio_util::sync::CancellationToken;

use super::{CheckError, CheckReport, CheckSettings, Plan, Trial, TrialOutcome, report};
use crate::geometry::DensoPose;
use crate::robot::{BoxFuture, MotionGuard, Robot, RobotError, Speed};
use crate::tablet::{TabletHub, Touch};
use protocol::tablet::Phase;

/// Stops a running check from anywhere, with a reason in words.
#[derive(Debug, Clone, Default)]
pub struct StopSignal {
    token: CancellationToken,
    reason: Arc<Mutex<Option<String>>>,
}

impl StopSignal {
    /// A signal not yet given.
    pub fn new() -> Self {
        Self::default()
    }

    /// Gives the signal (the first reason wins).
    pub fn stop(&self, reason: impl Into<String>) {
        {
            let mut r = self.reason.lock().unwrap_or_else(|e| e.into_inner());
            if r.is_none() {
                *r = Some(reason.into());
            }
        }
        self.token.cancel();
    }

    /// True once given.
    pub fn is_stopped(&self) -> bool {
        self.token.is_cancelled()
    }

    /// Why it was given.
    pub fn reason(&self) -> String {
        self.reason
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
            .unwrap_or_else(|| "stopped".into())
    }

    /// The token the signal cancels (for loops that take one).
    pub fn token(&self) -> &CancellationToken {
        &self.token
    }

    async fn stopped(&self) {
        self.token.cancelled().await;
    }
}

/// Where a trial's result goes before the next trial starts (the session log).
pub type Persist<'a> = dyn Fn(Trial) -> BoxFuture<'static, Result<(), String>> + Send + Sync + 'a;

enum Interrupt {
    Stop(String),
    Robot(RobotError),
}

impl Interrupt {
    fn reason(&self) -> String {
        match self {
            Interrupt::Stop(r) => r.clone(),
            Interrupt::Robot(e) => format!("robot error: {e}"),
        }
    }
}

async fn next_touch(touches: &mut broadcast::Receiver<Touch>) -> Touch {
    loop {
        match touches.recv().await {
            Ok(t) => return t,
            Err(RecvError::Lagged(_)) => {}
            Err(RecvError::Closed) => std::future::pending::<()>().await,
        }
    }
}

async fn tablet_lost(connected: &mut watch::Receiver<usize>) {
    loop {
        if *connected.borrow_and_update() == 0 {
            return;
        }
        if connected.changed().await.is_err() {
            std::future::pending::<()>().await;
        }
    }
}

struct Mover<'a, R: Robot> {
    guard: &'a MotionGuard<R>,
    stop: &'a StopSignal,
    connected: watch::Receiver<usize>,
}

impl<R: Robot> Mover<'_, R> {
    /// Halts and says why.
    async fn halt(&self, why: Interrupt) -> Interrupt {
        if let Err(e) = self.guard.halt().await {
            tracing::error!(cause = %e, "halt failed");
        }
        let _ = self.guard.wait_idle().await;
        why
    }

    /// A move that the stop signal or a lost tablet interrupts.
    async fn move_to(&mut self, target: DensoPose, speed: Speed) -> Result<(), Interrupt> {
        tokio::select! {
            biased;
            () = self.stop.stopped() => Err(self.halt(Interrupt::Stop(self.stop.reason())).await),
            () = tablet_lost(&mut self.connected) => {
                Err(self.halt(Interrupt::Stop("the tablet disconnected".into())).await)
            }
            r = self.guard.move_to(target, speed) => r.map_err(Interrupt::Robot),
        }
    }

    /// The descent: `Ok(Some(touch))` halted on a touch, `Ok(None)` reached
    /// the depth limit.
    async fn descend(
        &mut self,
        bottom: DensoPose,
        speed: Speed,
        touches: &mut broadcast::Receiver<Touch>,
    ) -> Result<Option<Touch>, Interrupt> {
        self.guard
            .start_move(bottom, speed)
            .await
            .map_err(Interrupt::Robot)?;
        tokio::select! {
            biased;
            () = self.stop.stopped() => Err(self.halt(Interrupt::Stop(self.stop.reason())).await),
            t = next_touch(touches) => {
                if let Err(e) = self.guard.halt().await {
                    return Err(Interrupt::Robot(e));
                }
                self.guard.wait_idle().await.map_err(Interrupt::Robot)?;
                Ok(Some(t))
            }
            () = tablet_lost(&mut self.connected) => {
                Err(self.halt(Interrupt::Stop("the tablet disconnected".into())).await)
            }
            r = self.guard.wait_idle() => r.map(|()| None).map_err(Interrupt::Robot),
        }
    }
}

fn speed(p: f64, name: &'static str) -> Result<Speed, CheckError> {
    Speed::percent(p).ok_or(CheckError::Setting {
        name,
        message: format!("{p} is not a speed in (0, 100] %"),
    })
}

fn speeds(settings: &CheckSettings) -> Result<(Speed, Speed), CheckError> {
    Ok((
        speed(settings.travel_speed_percent, "travel_speed_percent")?,
        speed(settings.descent_speed_percent, "descent_speed_percent")?,
    ))
}

/// Checks every pose of `plan` against `guard` without moving: the lift from
/// `current` (returned when one is needed), and above and at the depth limit
/// of every target, at the plan's speeds.
///
/// # Errors
/// [`CheckError::Guard`] naming the landmark and the guard's words, or a bad speed.
pub fn verify<R: Robot>(
    guard: &MotionGuard<R>,
    plan: &Plan,
    settings: &CheckSettings,
    current: &DensoPose,
) -> Result<Option<DensoPose>, CheckError> {
    let (travel, descent) = speeds(settings)?;
    let first_above = plan
        .targets
        .first()
        .ok_or(CheckError::NothingToCheck)?
        .above;
    // A straight move between two points above the contact plane stays above
    // it, so only a start below the safe height needs a vertical lift first.
    let lift = (current.z < first_above.z).then_some(DensoPose {
        z: first_above.z,
        ..*current
    });
    if let Some(l) = &lift {
        guard.check(l, travel).map_err(|e| CheckError::Guard {
            landmark_id: u32::MAX,
            reason: format!("lifting the pen from where the arm is now: {e}"),
        })?;
    }
    let refuse = |id: u32, e: crate::robot::GuardError| CheckError::Guard {
        landmark_id: id,
        reason: e.to_string(),
    };
    for t in &plan.targets {
        guard
            .check(&t.above, travel)
            .map_err(|e| refuse(t.landmark_id, e))?;
        guard
            .check(&t.bottom, descent)
            .map_err(|e| refuse(t.landmark_id, e))?;
    }
    Ok(lift)
}

/// What a check run needs besides the stop signal and the persistence.
#[derive(Debug)]
pub struct CheckJob<'a> {
    /// The arm (wrapped in the guard here).
    pub robot: Arc<dyn Robot>,
    /// The tablets: touches, phase, active landmark, connection count.
    pub hub: &'a TabletHub,
    /// The targets and their box.
    pub plan: &'a Plan,
    /// Trials and speeds.
    pub settings: &'a CheckSettings,
    /// The guard's speed cap.
    pub max_speed: Speed,
    /// The check's number in the session.
    pub check_no: u32,
}

/// Runs `job`: every pose guarded by the plan's box and the speed cap; each
/// trial goes to `persist` before the next starts. Returns the report
/// (incomplete when stopped).
///
/// # Errors
/// Before any motion: a pose or speed the guard refuses, no tablet, or the
/// robot refusing TakeArm/motor on. Once trials run, failures end the check
/// and are reported as incomplete trials instead.
pub async fn run(
    job: CheckJob<'_>,
    stop: &StopSignal,
    persist: &Persist<'_>,
) -> Result<CheckReport, CheckError> {
    let CheckJob {
        robot,
        hub,
        plan,
        settings,
        max_speed,
        check_no,
    } = job;
    let (travel, descent) = speeds(settings)?;
    let guard = MotionGuard::new(robot, plan.workspace, max_speed);
    let current = guard
        .current_pose()
        .await
        .map_err(|e| CheckError::Robot(e.to_string()))?;
    let lift = verify(&guard, plan, settings, &current)?;
    if hub.status().tablets.is_empty() {
        return Err(CheckError::NoTablet);
    }
    guard
        .take_arm()
        .await
        .map_err(|e| CheckError::Robot(e.to_string()))?;
    guard
        .set_motor(true)
        .await
        .map_err(|e| CheckError::Robot(e.to_string()))?;
    hub.set_phase(Phase::Check);
    let mut mover = Mover {
        guard: &guard,
        stop,
        connected: hub.watch_connected(),
    };
    let planned = plan.targets.len() * settings.trials as usize;
    let mut trials: Vec<Trial> = Vec::with_capacity(planned);
    let mut interrupted = false;
    if let Some(l) = lift {
        if let Err(why) = mover.move_to(l, travel).await {
            tracing::warn!(reason = %why.reason(), "check interrupted before the first trial");
            interrupted = true;
        }
    }
    'targets: for t in plan.targets.iter().filter(|_| !interrupted) {
        let _ = hub.set_active_landmark(Some(t.landmark_id));
        for n in 0..settings.trials {
            let mut touches = hub.subscribe();
            let result = async {
                mover.move_to(t.above, travel).await?;
                // Touches before the descent (the pen was up) do not count.
                while touches.try_recv().is_ok() {}
                mover.descend(t.bottom, descent, &mut touches).await
            }
            .await;
            let stopped_at = guard.current_pose().await.ok();
            let outcome = match &result {
                Ok(Some(touch)) => match touch.delta {
                    Some(d) => TrialOutcome::Touched {
                        delta: d,
                        error_px: d.dx.hypot(d.dy),
                        error_mm: d.dx_mm.hypot(d.dy_mm),
                    },
                    None => TrialOutcome::Incomplete {
                        reason: "the tablet reported a touch without an active landmark".into(),
                    },
                },
                Ok(None) => TrialOutcome::NoTouch,
                Err(why) => TrialOutcome::Incomplete {
                    reason: why.reason(),
                },
            };
            let trial = Trial {
                check_no,
                landmark_id: t.landmark_id,
                trial: n,
                target: *t,
                outcome,
                stopped_at,
            };
            if let Err(e) = persist(trial.clone()).await {
                // Stop rather than move on with a trial that is not kept.
                tracing::error!(cause = %e, "cannot keep a check trial");
                trials.push(trial);
                break 'targets;
            }
            trials.push(trial);
            if result.is_err() {
                break 'targets;
            }
            if let Err(why) = mover.move_to(t.above, travel).await {
                tracing::warn!(reason = %why.reason(), "check interrupted while lifting");
                break 'targets;
            }
        }
    }
    let _ = hub.set_active_landmark(None);
    Ok(report(check_no, &trials, planned))
}
