//! The automatic touches from the console: from the session's capture pose
//! the arm finds the screen and collects touches by itself
//! ([`crate::autotouch::driver`]), every pose through the motion guard, the
//! tablet measuring each contact. Each touch is kept in the session's log
//! (fsynced) before the arm moves on and arrives as an event; STOP, a lost
//! console or tablet, or the daemon shutting down halt the arm.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::{Console, ConsoleError, Event, Job, lock, now_unix_ms};
use crate::autotouch::driver::{self, RunConfig, RunEvent, Start};
use crate::autotouch::estimate::ContactSample;
use crate::autotouch::plan::{self, PageBox};
use crate::dataset::PagePoint;
use crate::robot::{MotionGuard, Robot};
use crate::session::{AutoTouchRecord, Entry};
use protocol::tablet::Phase;

/// Request body of an automatic collection.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutoTouchRequest {
    /// The operator's rough pen length, flange to tip along the flange
    /// axis, mm (± 20 mm is enough). Without it the session's latest
    /// recorded touch starts the run.
    pub pen_length_mm: Option<f64>,
    /// Touches after the four that find the screen (default 30).
    pub touches: usize,
    /// Whether the pen hovers (an active pen: the first descent is fast
    /// until the tablet reports it in range; default on).
    pub hover: bool,
}

impl Default for AutoTouchRequest {
    fn default() -> Self {
        Self {
            pen_length_mm: None,
            touches: plan::DEFAULT_TOUCHES,
            hover: true,
        }
    }
}

/// The most touches one run may plan.
pub const MAX_AUTO_TOUCHES: usize = 200;

/// What starting a collection answers.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct AutoTouchStarted {
    /// The run's number in the session.
    pub run: u32,
    /// Touches planned in all, the four that find the screen included.
    pub planned: usize,
    /// The page area the touches cover, CSS px (the landmarks the capture
    /// found).
    pub region: PageBox,
}

/// How the run is going, as consoles are told.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum AutoTouchProgress {
    /// A touch was recorded (durably).
    Touch {
        /// The record kept.
        record: AutoTouchRecord,
        /// Touches done.
        done: usize,
        /// Of how many planned.
        of: usize,
        /// Time left at the pace so far, s.
        eta_s: f64,
    },
    /// A descent met nothing down to its depth limit.
    Missed {
        /// The page point aimed at, CSS px.
        aim: PagePoint,
        /// How far below the expected glass it went, mm.
        depth_mm: f64,
        /// Whether it is tried again.
        retried: bool,
    },
    /// The fit left a touch out (its contact disagrees with the others).
    Dropped {
        /// The touch's number in the run.
        n: usize,
        /// How far off, mm.
        misfit_mm: f64,
    },
    /// The run ended.
    Done {
        /// Touches recorded.
        touches: usize,
        /// Descents that met nothing.
        missed: usize,
        /// Touches the fit left out.
        dropped: usize,
        /// Wall time, s.
        elapsed_s: f64,
        /// Wall time per touch after the bootstrap, s.
        per_touch_s: f64,
        /// The pen tip in the hand from the contacts, mm.
        pen_tip_mm: [f64; 3],
        /// The contacts' RMS misfit, mm.
        rms_mm: f64,
    },
    /// The run stopped early (the arm was halted); what was recorded stays.
    Stopped {
        /// Why, in words.
        reason: String,
    },
}

impl Console {
    /// Starts the automatic touch collection from the session's capture pose.
    /// Returns once every check before motion has passed; the touches arrive
    /// as [`Event::AutoTouch`] events.
    ///
    /// # Errors
    /// Robot or tablet not connected, no console watching, busy, no usable
    /// capture, the arm's speed unknown, a bad setting, or neither a pen
    /// length nor a recorded touch to start from.
    pub async fn start_autotouch(
        self: &Arc<Self>,
        session: &str,
        req: AutoTouchRequest,
    ) -> Result<AutoTouchStarted, ConsoleError> {
        if !(1..=MAX_AUTO_TOUCHES).contains(&req.touches) {
            return Err(ConsoleError::invalid(format!(
                "touches is {}: give 1 to {MAX_AUTO_TOUCHES}",
                req.touches
            )));
        }
        if let Some(l) = req.pen_length_mm {
            if !(l.is_finite() && (10.0..=600.0).contains(&l)) {
                return Err(ConsoleError::invalid(format!(
                    "pen_length_mm is {l}: give the flange-to-tip length, 10 to 600 mm"
                )));
            }
        }
        let robot = self.robot()?;
        self.tablet_connected()?;
        if *self.consoles.borrow() == 0 {
            return Err(ConsoleError::conflict(
                "no console is connected: the automatic touches only run while a console watches them (they halt if the console goes)",
            ));
        }
        let max_mm_s = self.devices.arm_mm_s.ok_or_else(|| {
            ConsoleError::conflict(
                "the arm's linear speed at 100 % is not known, so the slow descents cannot be set: start the daemon with --arm-speed MM_PER_S",
            )
        })?;
        let page = self
            .hub
            .status()
            .tablets
            .first()
            .map(|t| [t.hello.viewport.width, t.hello.viewport.height])
            .ok_or_else(|| {
                ConsoleError::conflict("no tablet is connected: open the tablet page")
            })?;
        let s = self.session(session)?;
        let (config, run) = {
            let session = lock(&s);
            let capture = session.current_capture().ok_or_else(|| {
                ConsoleError::conflict("no usable capture: take one first (step 2)")
            })?;
            let layout = &session.info().layout;
            let seen: Vec<[f64; 2]> = layout
                .landmarks
                .iter()
                .filter(|l| capture.get(l.id).is_some())
                .map(|l| [l.x, l.y])
                .collect();
            let region = page_box(&seen).ok_or_else(|| {
                ConsoleError::conflict("the capture found too few landmarks to span an area")
            })?;
            let start = match req.pen_length_mm {
                Some(length_mm) => Start::PenLength {
                    length_mm,
                    sigma_mm: 20.0,
                },
                None => {
                    // The latest hand-recorded touch: its contact is the
                    // landmark plus the Δ the tablet measured.
                    let manual = session.touch_history().last().and_then(|t| {
                        let l = layout.landmarks.iter().find(|l| l.id == t.landmark_id)?;
                        Some(ContactSample {
                            hand: t.hand,
                            contact: [l.x + t.delta.dx, l.y + t.delta.dy],
                        })
                    });
                    Start::ManualTouch(manual.ok_or_else(|| {
                        ConsoleError::conflict(
                            "give the pen's rough length (pen_length_mm), or record one touch by hand first",
                        )
                    })?)
                }
            };
            let mut config = RunConfig::new(
                start,
                capture.capture_pose,
                session.info().screen.mm_per_css_px(),
                page,
                region,
                max_mm_s,
            );
            config.plan.touches = req.touches;
            config.hover = req.hover;
            // Travel no faster than the guard allows.
            if config.speeds.travel.as_percent() > self.devices.max_speed.as_percent() {
                config.speeds.travel = self.devices.max_speed;
            }
            (config, session.next_auto_touch_no())
        };
        let planned = 4 + req.touches;
        let stop = self.claim_stoppable(Job::Collecting)?;
        self.hub.set_phase(Phase::Touch);
        let guarded: Arc<dyn Robot> = Arc::new(MotionGuard::new(
            robot,
            self.devices.workspace,
            self.devices.max_speed,
        ));
        let console = self.clone();
        let sid = session.to_owned();
        let started = AutoTouchStarted {
            run: run.1,
            planned,
            region: config.plan.region,
        };
        self.tasks.spawn(async move {
            let (mut no, run_no) = run;
            let token = stop.token().clone();
            // The daemon's shutdown halts the run too.
            let shutdown = console.shutdown.clone();
            let on_shutdown = {
                let stop = stop.clone();
                async move {
                    shutdown.cancelled().await;
                    stop.stop("the daemon is shutting down");
                }
            };
            let watch = tokio::spawn(on_shutdown);
            let result = driver::run(guarded, &console.hub, &config, &token, |e| {
                let progress = match e {
                    RunEvent::Touch {
                        touch,
                        done,
                        of,
                        eta_s,
                    } => {
                        let record = touch.record(no, run_no, now_unix_ms());
                        // Durable before the arm moves on (one fsynced line).
                        lock(&s)
                            .append(Entry::AutoTouch(record))
                            .map_err(|e| e.to_string())?;
                        no += 1;
                        AutoTouchProgress::Touch {
                            record,
                            done: *done,
                            of: *of,
                            eta_s: *eta_s,
                        }
                    }
                    RunEvent::Missed {
                        aim,
                        depth_mm,
                        retried,
                    } => AutoTouchProgress::Missed {
                        aim: PagePoint {
                            x: aim.page[0],
                            y: aim.page[1],
                        },
                        depth_mm: *depth_mm,
                        retried: *retried,
                    },
                    RunEvent::Dropped { n, misfit_mm } => AutoTouchProgress::Dropped {
                        n: *n,
                        misfit_mm: *misfit_mm,
                    },
                };
                console.emit(Event::AutoTouch {
                    session: sid.clone(),
                    progress,
                });
                Ok(())
            })
            .await;
            watch.abort();
            let progress = match result {
                Ok(r) => AutoTouchProgress::Done {
                    touches: r.touches.len(),
                    missed: r.missed,
                    dropped: r.dropped.len(),
                    elapsed_s: r.elapsed_s,
                    per_touch_s: r.per_touch_s,
                    pen_tip_mm: [
                        r.estimate.pen_tip.x,
                        r.estimate.pen_tip.y,
                        r.estimate.pen_tip.z,
                    ],
                    rms_mm: r.estimate.rms_mm,
                },
                Err(driver::RunError::Stopped) => AutoTouchProgress::Stopped {
                    reason: format!("{}: the arm was halted", stop.reason()),
                },
                Err(e) => AutoTouchProgress::Stopped {
                    reason: e.to_string(),
                },
            };
            console.end_check();
            console.emit(Event::AutoTouch {
                session: sid,
                progress,
            });
        });
        Ok(started)
    }
}

/// The box the landmarks the capture found span (their page points, CSS
/// px); `None` unless it has an area.
fn page_box(points: &[[f64; 2]]) -> Option<PageBox> {
    let (mut x, mut y) = (
        [f64::INFINITY, f64::NEG_INFINITY],
        [f64::INFINITY, f64::NEG_INFINITY],
    );
    for p in points {
        x = [x[0].min(p[0]), x[1].max(p[0])];
        y = [y[0].min(p[1]), y[1].max(p[1])];
    }
    (points.len() >= 3 && x[1] - x[0] > 1.0 && y[1] - y[0] > 1.0).then_some(PageBox { x, y })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_region_is_the_box_the_seen_landmarks_span() {
        let b = page_box(&[[100.0, 50.0], [700.0, 60.0], [400.0, 500.0]]).unwrap();
        assert_eq!((b.x, b.y), ([100.0, 700.0], [50.0, 500.0]));
        assert!(page_box(&[[100.0, 50.0], [700.0, 50.0], [400.0, 50.0]]).is_none());
        assert!(page_box(&[[1.0, 2.0], [3.0, 4.0]]).is_none());
    }
}
