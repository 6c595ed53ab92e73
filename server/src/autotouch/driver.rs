//! The automatic touch collection's loop, at the edge: drives the arm through
//! the [`Robot`] interface (the caller passes it guarded: every pose goes
//! through the motion guard before anything is sent), listens to the tablet
//! hub for hover and contacts, and hands every recorded touch to the caller
//! before the next motion (the caller makes it durable).
//!
//! For each touch: fast to the approach height above the predicted glass,
//! down along the predicted normal at the search speed until the pen hovers
//! (then slowly) or straight at the slow speed once the estimate is good, halt
//! on the contact, read the hand pose, record, lift. A descent that reaches
//! its depth limit without a contact lifts, is reported and retried once with
//! wider margins. STOP (the cancellation token), a lost tablet or a robot
//! failure halts the arm and ends the run.
//!
//! The geometry is pure ([`super::estimate`], [`super::plan`]); this file owns
//! the waiting.

use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::broadcast::error::RecvError;
use tokio_util::sync::CancellationToken;

use super::estimate::{ContactSample, Estimate, Prior};
use super::fits::Fitter;
use super::plan::{self, Aim, DescentSettings, PlanSettings};
use crate::geometry::DensoPose;
use crate::robot::{Robot, RobotError, Speed};
use crate::tablet::{TabletHub, TabletId};

/// How the run moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Speeds {
    /// The controller's linear speed at 100 %, mm/s (converts the mm/s
    /// below to the percentages the arm takes).
    pub max_mm_s: f64,
    /// Lifting and travelling, % of the maximum.
    pub travel: Speed,
    /// The descent until the pen hovers, mm/s (with an active pen).
    pub search_mm_s: f64,
    /// The final slow descent onto the glass, mm/s.
    pub descend_mm_s: f64,
}

impl Speeds {
    /// The defaults for a controller whose 100 % is `max_mm_s`: travel at
    /// 30 %, search at 20 mm/s, touch down at 4 mm/s.
    pub fn for_max(max_mm_s: f64) -> Self {
        Self {
            max_mm_s,
            travel: Speed::percent(30.0).expect("30 % is a valid speed"),
            search_mm_s: 20.0,
            descend_mm_s: 4.0,
        }
    }

    fn percent(&self, mm_s: f64) -> Result<Speed, RunError> {
        Speed::percent(100.0 * mm_s / self.max_mm_s).ok_or(RunError::Config(format!(
            "{mm_s} mm/s is not a speed this arm (100 % = {} mm/s) can move at",
            self.max_mm_s
        )))
    }
}

/// How the run starts: what is known of the pen before any touch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Start {
    /// The operator's rough pen length along the flange axis, mm, and how
    /// far off it may be (one σ, mm; the issue's ± 20 mm).
    PenLength {
        /// Flange to pen tip, mm.
        length_mm: f64,
        /// Its uncertainty, mm.
        sigma_mm: f64,
    },
    /// One touch the operator jogged by hand: its hand pose and contact.
    ManualTouch(ContactSample),
}

/// Everything a run needs.
#[derive(Debug, Clone, PartialEq)]
pub struct RunConfig {
    /// What is known of the pen.
    pub start: Start,
    /// The capture pose (the camera saw the screen from here: the hand is
    /// over its middle).
    pub capture_pose: DensoPose,
    /// The camera's median distance to the screen at the capture pose, mm,
    /// if known (the first guess of the screen's height).
    pub screen_distance_mm: Option<f64>,
    /// mm per CSS px of the screen.
    pub mm_per_css_px: f64,
    /// The page's size, CSS px (touches stay on it).
    pub page: [f64; 2],
    /// The collection plan.
    pub plan: PlanSettings,
    /// Descent margins.
    pub descent: DescentSettings,
    /// Speeds.
    pub speeds: Speeds,
    /// Whether an active pen hovers (search fast until hover; else the
    /// whole first descent is slow).
    pub hover: bool,
    /// How far aside the bootstrap's fourth touch goes, mm.
    pub bootstrap_spread_mm: f64,
    /// The tip's height above the glass while the hand travels, mm.
    pub travel_height_mm: f64,
    /// Longest wait for one motion, including a whole descent.
    pub motion_limit: Duration,
}

impl RunConfig {
    /// The defaults around a capture pose, a screen and a region.
    pub fn new(
        start: Start,
        capture_pose: DensoPose,
        mm_per_css_px: f64,
        page: [f64; 2],
        region: plan::PageBox,
        max_mm_s: f64,
    ) -> Self {
        Self {
            start,
            capture_pose,
            screen_distance_mm: None,
            mm_per_css_px,
            page,
            plan: PlanSettings {
                touches: plan::DEFAULT_TOUCHES,
                region,
                phi_range_deg: plan::DEFAULT_PHI_RANGE_DEG,
                max_tilt_deg: plan::DEFAULT_MAX_TILT_DEG,
            },
            descent: DescentSettings::default(),
            speeds: Speeds::for_max(max_mm_s),
            hover: true,
            bootstrap_spread_mm: 20.0,
            travel_height_mm: 15.0,
            motion_limit: Duration::from_secs(120),
        }
    }
}

/// One touch the run recorded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recorded {
    /// 1, 2, … in the run (bootstrap touches first).
    pub n: usize,
    /// Whether it is one of the bootstrap's.
    pub bootstrap: bool,
    /// What it aimed at (the page point and the hand's orientation).
    pub aim: Aim,
    /// The hand pose read from the controller, pen on the glass.
    pub hand: DensoPose,
    /// The contact, CSS px.
    pub contact: [f64; 2],
    /// The tablet and its contact sequence number.
    pub tablet_id: TabletId,
    /// The page's sequence number of the contact.
    pub touch_seq: u64,
}

/// What the run tells its caller as it goes.
#[derive(Debug, Clone, PartialEq)]
pub enum RunEvent {
    /// A touch: make it durable (an error stops the run).
    Touch {
        /// The touch.
        touch: Recorded,
        /// Touches done, of how many planned in all.
        done: usize,
        /// Planned in all (bootstrap included).
        of: usize,
        /// Time left at the pace so far, s.
        eta_s: f64,
    },
    /// The fit left a recorded touch out: its contact disagrees with the
    /// others far beyond the contacts' error (a slipped pen, a contact read
    /// late). The touch stays in the record.
    Dropped {
        /// The touch's number in the run (0: the operator's manual touch).
        n: usize,
        /// How far its contact was from the fit with it, mm.
        misfit_mm: f64,
    },
    /// A descent reached its depth limit without a contact.
    Missed {
        /// The aim.
        aim: Aim,
        /// How far below the predicted glass it went, mm.
        depth_mm: f64,
        /// Whether it is retried.
        retried: bool,
    },
}

/// How a run ended early.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// STOP (or the console went away): the arm was halted.
    #[error("stopped: the arm was halted")]
    Stopped,
    /// No tablet is connected any more: the arm was halted.
    #[error(
        "the tablet disconnected: the arm was halted (reconnect the tablet page and start again)"
    )]
    TabletLost,
    /// The arm refused or failed (the motion guard's refusals included).
    #[error("robot: {0}")]
    Robot(#[from] RobotError),
    /// A motion took longer than allowed: the arm was halted.
    #[error("a motion took longer than {0:?}: the arm was halted")]
    MotionTimeout(Duration),
    /// The first descents found no screen at all.
    #[error(
        "no contact within {0:.0} mm below the expected screen: is the tablet under the pen, the page open?"
    )]
    NoScreen(f64),
    /// The settings cannot be run.
    #[error("automatic touches: {0}")]
    Config(String),
    /// The caller could not keep a touch (the run stops before moving on).
    #[error("the touch could not be recorded: {0}")]
    Record(String),
}

/// What a run achieved.
#[derive(Debug, Clone, PartialEq)]
pub struct RunReport {
    /// Every touch recorded, in order.
    pub touches: Vec<Recorded>,
    /// Descents that met nothing.
    pub missed: usize,
    /// The touches the final fit left out (their numbers in the run; 0: the
    /// operator's manual touch).
    pub dropped: Vec<usize>,
    /// The final estimate of the pen tip and the screen.
    pub estimate: Estimate,
    /// Wall time of the whole run, s.
    pub elapsed_s: f64,
    /// Wall time per touch after the bootstrap, s (the collection's pace).
    pub per_touch_s: f64,
}

/// The prior before any touch: the pen along the flange axis, the screen
/// level under the capture pose at the camera's distance (or 150 mm).
pub fn prior(config: &RunConfig) -> Prior {
    let (pen_tip, pen_sigma_mm) = match config.start {
        Start::PenLength {
            length_mm,
            sigma_mm,
        } => ([0.0, 0.0, length_mm], sigma_mm),
        // A manual touch pins the height there; the pen's length is then
        // whatever the capture pose's height says, give or take.
        Start::ManualTouch(_) => ([0.0, 0.0, 150.0], 60.0),
    };
    let c = config.capture_pose;
    let distance = config.screen_distance_mm.unwrap_or(150.0);
    let yaw = c.rotation() * nalgebra::Vector3::x();
    let turn = yaw.y.atan2(yaw.x);
    let level = nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), turn)
        * nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Vector3::x_axis(),
            std::f64::consts::PI,
        );
    // The page's centre under the capture pose.
    let k = config.mm_per_css_px;
    let centre =
        level * nalgebra::Vector3::new(k * config.page[0] / 2.0, k * config.page[1] / 2.0, 0.0);
    let screen = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(c.x - centre.x, c.y - centre.y, c.z - distance - centre.z),
        level,
    );
    Prior {
        pen_tip,
        pen_sigma_mm,
        screen,
        screen_height_sigma_mm: 30.0,
        // Tablets lie flat or on a small stand.
        screen_tilt_sigma_rad: 0.25,
        mm_per_css_px: config.mm_per_css_px,
        contact_sigma_mm: 0.2,
    }
}

enum Outcome {
    Contact(Contact),
    Nothing,
}

/// A descent's pen contact: the hand pose read after the halt and what the
/// tablet measured.
#[derive(Debug, Clone, Copy)]
struct Contact {
    hand: DensoPose,
    contact: [f64; 2],
    tablet_id: TabletId,
    seq: u64,
}

/// What the run has collected: the fit's samples with their touch numbers
/// (in the fitter) and the touches, each told to the caller as it is kept.
struct Collected {
    samples: Vec<ContactSample>,
    touches: Vec<Recorded>,
    fitter: Fitter,
    /// Touches planned in all.
    of: usize,
    started: Instant,
}

impl Collected {
    /// Keeps `c`, aimed at `aim`, as the next touch: the fit's sample, the
    /// run's list and the caller's record (durable before the arm moves on).
    fn keep(
        &mut self,
        aim: Aim,
        c: Contact,
        bootstrap: bool,
        on_event: &mut impl FnMut(&RunEvent) -> Result<(), String>,
    ) -> Result<Recorded, RunError> {
        let rec = Recorded {
            n: self.touches.len() + 1,
            bootstrap,
            aim,
            hand: c.hand,
            contact: c.contact,
            tablet_id: c.tablet_id,
            touch_seq: c.seq,
        };
        self.samples.push(ContactSample {
            hand: rec.hand,
            contact: rec.contact,
        });
        self.fitter.numbers.push(rec.n);
        self.touches.push(rec);
        on_event(&RunEvent::Touch {
            touch: rec,
            done: self.touches.len(),
            of: self.of,
            eta_s: eta(self.started, self.touches.len(), self.of),
        })
        .map_err(RunError::Record)?;
        Ok(rec)
    }

    /// The fit of every sample so far, a touch it newly leaves out told to
    /// `on_event`.
    async fn estimate(
        &mut self,
        on_event: &mut impl FnMut(&RunEvent) -> Result<(), String>,
    ) -> Result<Estimate, RunError> {
        self.fitter
            .fit(&self.samples, |n, misfit_mm| {
                on_event(&RunEvent::Dropped { n, misfit_mm })
            })
            .await
            .map_err(RunError::Record)
    }
}

/// Runs the collection: bootstrap, then the plan, recording each touch
/// through `on_event` before the arm moves on.
///
/// # Errors
/// [`RunError`]: the arm is halted before any of them is returned (but
/// [`RunError::Config`], found before any motion).
pub async fn run(
    robot: Arc<dyn Robot>,
    hub: &TabletHub,
    config: &RunConfig,
    stop: &CancellationToken,
    mut on_event: impl FnMut(&RunEvent) -> Result<(), String> + Send,
) -> Result<RunReport, RunError> {
    let started = Instant::now();
    let collection = plan::collection(&config.plan);
    let boot = plan::bootstrap_moves(config.bootstrap_spread_mm);
    let mut got = Collected {
        samples: Vec::new(),
        touches: Vec::new(),
        fitter: Fitter::new(prior(config)),
        of: boot.len() + collection.len(),
        started,
    };
    if let Start::ManualTouch(s) = config.start {
        got.samples.push(s);
        got.fitter.numbers.push(0);
    }
    let travel = config.speeds.travel;
    let search = config.speeds.percent(config.speeds.search_mm_s)?;
    let slow = config.speeds.percent(config.speeds.descend_mm_s)?;
    let mut driver = Driver {
        robot,
        hub,
        stop,
        limit: config.motion_limit,
    };
    let mut missed = 0;
    let mut collection_started: Option<Instant> = None;
    let capture_phi = 180.0 - config.capture_pose.rz;

    // The bootstrap: from the capture pose, straight down over the screen's
    // middle at yaws far apart.
    for (i, (offset, dphi)) in boot.iter().enumerate() {
        let estimate = got.estimate(&mut on_event).await?;
        let phi = wrap_deg(capture_phi + dphi);
        let down = DensoPose::downward(0.0, 0.0, 0.0, phi).rotation();
        let page = plan::page_under(
            &estimate,
            config.capture_pose.x + offset[0],
            config.capture_pose.y + offset[1],
            &down,
        );
        let aim = Aim {
            page,
            phi_deg: phi,
            tilt_deg: 0.0,
            tilt_towards_deg: 0.0,
        };
        // The first descent starts no higher than the capture pose; a later
        // one that meets nothing is tried again with wider margins (the
        // screen's tilt is not known yet).
        let mut widen = 1.0;
        let contact = loop {
            let d = plan::descent(&estimate, &aim, &config.descent, widen);
            let approach = if d.approach.z > config.capture_pose.z {
                DensoPose {
                    z: config.capture_pose.z,
                    ..d.approach
                }
            } else {
                d.approach
            };
            driver.travel_to(&approach, travel).await?;
            let speed = if config.hover { search } else { slow };
            match driver.descend(&d.limit, speed, slow, config.hover).await? {
                Outcome::Nothing => {
                    driver.travel_to(&approach, travel).await?;
                    missed += 1;
                    let retried = i > 0 && widen < 9.0;
                    on_event(&RunEvent::Missed {
                        aim,
                        depth_mm: d.depth_mm,
                        retried,
                    })
                    .map_err(RunError::Record)?;
                    if !retried {
                        return Err(RunError::NoScreen(d.depth_mm));
                    }
                    widen *= 3.0;
                }
                Outcome::Contact(c) => break c,
            }
        };
        let rec = got.keep(aim, contact, true, &mut on_event)?;
        let est = got.estimate(&mut on_event).await?;
        driver
            .lift(&est, &rec, config.travel_height_mm, travel)
            .await?;
    }

    // The collection: every aim with the latest estimate; a miss is retried
    // once with wider margins at the end.
    let mut queue: std::collections::VecDeque<(Aim, u32)> =
        collection.into_iter().map(|a| (a, 0)).collect();
    while let Some((aim, tries)) = queue.pop_front() {
        let estimate = got.estimate(&mut on_event).await?;
        let widen = if tries == 0 { 1.0 } else { 3.0 };
        let d = plan::descent(&estimate, &aim, &config.descent, widen);
        collection_started.get_or_insert_with(Instant::now);
        // Lift clear of the glass before the orientation changes.
        let above = estimate.hand_for(
            aim.page[0],
            aim.page[1],
            &aim.rotation(),
            config.travel_height_mm.max(d.approach_height_mm),
        );
        driver.travel_to(&above, travel).await?;
        driver.travel_to(&d.approach, travel).await?;
        // Far above the glass (an unsure estimate, a retry): fast until the
        // pen hovers; close to it: slowly all the way.
        let hover = config.hover && d.approach_height_mm > 2.0 * config.descent.clearance_mm;
        let speed = if hover { search } else { slow };
        match driver.descend(&d.limit, speed, slow, hover).await? {
            Outcome::Nothing => {
                missed += 1;
                let retried = tries == 0;
                on_event(&RunEvent::Missed {
                    aim,
                    depth_mm: d.depth_mm,
                    retried,
                })
                .map_err(RunError::Record)?;
                driver.travel_to(&above, travel).await?;
                if retried {
                    queue.push_back((aim, tries + 1));
                }
            }
            Outcome::Contact(c) => {
                let rec = got.keep(aim, c, false, &mut on_event)?;
                let est = got.estimate(&mut on_event).await?;
                driver
                    .lift(&est, &rec, config.travel_height_mm, travel)
                    .await?;
            }
        }
    }
    let estimate = got.estimate(&mut on_event).await?;
    let collected = got.touches.iter().filter(|t| !t.bootstrap).count();
    let per_touch_s = match collection_started {
        Some(t) if collected > 0 => t.elapsed().as_secs_f64() / collected as f64,
        _ => 0.0,
    };
    Ok(RunReport {
        dropped: got.fitter.dropped(&estimate),
        touches: got.touches,
        missed,
        estimate,
        elapsed_s: started.elapsed().as_secs_f64(),
        per_touch_s,
    })
}

/// How long a contact may still arrive after a descent reached its depth
/// limit (the tablet's report travels over Wi-Fi and a WebSocket).
const LATE_CONTACT: Duration = Duration::from_millis(500);

fn eta(started: Instant, done: usize, of: usize) -> f64 {
    if done == 0 {
        return f64::NAN;
    }
    started.elapsed().as_secs_f64() / done as f64 * of.saturating_sub(done) as f64
}

fn wrap_deg(d: f64) -> f64 {
    (d + 180.0).rem_euclid(360.0) - 180.0
}

/// The arm and the tablet, with the run's stop token.
struct Driver<'a> {
    robot: Arc<dyn Robot>,
    hub: &'a TabletHub,
    stop: &'a CancellationToken,
    limit: Duration,
}

impl Driver<'_> {
    /// Halts the arm (best effort: the error that ended the run matters more).
    async fn halt(&self) {
        if let Err(e) = self.robot.halt().await {
            tracing::warn!(error = %e, "automatic touches: halt failed");
        }
    }

    fn check_tablet(&self) -> Result<(), RunError> {
        if *self.hub.watch_connected().borrow() == 0 {
            return Err(RunError::TabletLost);
        }
        Ok(())
    }

    /// A move that STOP, a lost tablet or the time limit interrupts.
    async fn travel_to(&mut self, target: &DensoPose, speed: Speed) -> Result<(), RunError> {
        self.check_tablet()?;
        if self.stop.is_cancelled() {
            return Err(RunError::Stopped);
        }
        self.robot.start_move(*target, speed).await?;
        let mut connected = self.hub.watch_connected();
        let idle = self.robot.wait_idle();
        tokio::pin!(idle);
        let deadline = tokio::time::sleep(self.limit);
        tokio::pin!(deadline);
        let failure = loop {
            tokio::select! {
                () = self.stop.cancelled() => break RunError::Stopped,
                r = &mut idle => match r {
                    Ok(()) => return Ok(()),
                    Err(e) => break RunError::Robot(e),
                },
                changed = connected.changed() => {
                    if changed.is_err() || *connected.borrow_and_update() == 0 {
                        break RunError::TabletLost;
                    }
                }
                () = &mut deadline => break RunError::MotionTimeout(self.limit),
            }
        };
        self.halt().await;
        Err(failure)
    }

    /// Lifts the pen from the touch `rec` to `height` above the glass (to
    /// `estimate`), along its normal.
    async fn lift(
        &mut self,
        estimate: &Estimate,
        rec: &Recorded,
        height: f64,
        speed: Speed,
    ) -> Result<(), RunError> {
        let [x, y] = rec.contact;
        let up = estimate.hand_for(x, y, &rec.aim.rotation(), height);
        self.travel_to(&up, speed).await
    }

    /// Descends towards `limit` at `speed` (slowing to `slow` once the pen
    /// hovers, when `hover`), halting on the first pen contact.
    async fn descend(
        &mut self,
        limit: &DensoPose,
        speed: Speed,
        slow: Speed,
        hover: bool,
    ) -> Result<Outcome, RunError> {
        self.check_tablet()?;
        if self.stop.is_cancelled() {
            return Err(RunError::Stopped);
        }
        let mut touches = self.hub.subscribe();
        let mut hovering = self.hub.watch_hover();
        hovering.mark_unchanged();
        let mut connected = self.hub.watch_connected();
        let mut slowed = !hover || speed == slow;
        self.robot.start_move(*limit, speed).await?;
        let deadline = tokio::time::sleep(self.limit);
        tokio::pin!(deadline);
        loop {
            let idle = self.robot.wait_idle();
            tokio::pin!(idle);
            let event = loop {
                tokio::select! {
                    biased;
                    () = self.stop.cancelled() => break Err(RunError::Stopped),
                    t = touches.recv() => match t {
                        Ok(t) => break Ok(Some((t.tablet_id, t.seq, [t.contact.x, t.contact.y]))),
                        Err(RecvError::Lagged(_)) => continue,
                        Err(RecvError::Closed) => break Err(RunError::TabletLost),
                    },
                    changed = connected.changed() => {
                        if changed.is_err() || *connected.borrow_and_update() == 0 {
                            break Err(RunError::TabletLost);
                        }
                    }
                    changed = hovering.changed(), if !slowed => {
                        if changed.is_ok() && hovering.borrow_and_update().is_some() {
                            break Ok(None);
                        }
                    }
                    r = &mut idle => match r {
                        Ok(()) => {
                            // The contact may still be on its way.
                            match tokio::time::timeout(LATE_CONTACT, touches.recv()).await {
                                Ok(Ok(t)) => break Ok(Some((t.tablet_id, t.seq, [t.contact.x, t.contact.y]))),
                                _ => return Ok(Outcome::Nothing),
                            }
                        }
                        Err(e) => break Err(RunError::Robot(e)),
                    },
                    () = &mut deadline => break Err(RunError::MotionTimeout(self.limit)),
                }
            };
            match event {
                Err(e) => {
                    self.halt().await;
                    return Err(e);
                }
                Ok(None) => {
                    // In hover range: stop, and go on slowly.
                    self.halt().await;
                    self.robot.wait_idle().await?;
                    slowed = true;
                    self.robot.start_move(*limit, slow).await?;
                }
                Ok(Some((tablet_id, seq, contact))) => {
                    self.halt().await;
                    self.robot.wait_idle().await?;
                    let hand = self.robot.current_pose().await?;
                    return Ok(Outcome::Contact(Contact {
                        hand,
                        contact,
                        tablet_id,
                        seq,
                    }));
                }
            }
        }
    }
}
