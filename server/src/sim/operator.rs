//! The simulated operator of the record step: "jog to landmark m" does what a
//! person at the teach pendant does. They lift the pen clear of the screen,
//! bring it over the landmark by eye (so they land a few CSS px off, seeded, as
//! in the paper's Table 2 Δ column, and they correct for whatever the arm's
//! positioning error is, because they look at the pen, not at the numbers), turn
//! the hand to the landmark's yaw, and lower it slowly until the tablet reports
//! the touch. Every motion goes through the [`Robot`] interface (b-CAP), so the
//! console's record button runs exactly as on hardware. [`SimJogger`] is the
//! daemon's [`Jogger`] in the simulated cell.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tokio::sync::watch;

use super::noise::{self, NoiseConfig, gaussian};
use super::world::{PenContact, PhysicalArm, Truth};
use crate::devices::Jogger;
use crate::geometry::DensoPose;
use crate::robot::{BoxFuture, Robot, RobotError, Speed};

/// Height of the pen tip above the screen while the hand travels, mm.
pub const TRAVEL_HEIGHT_MM: f64 = 25.0;
/// Height (along the base's z) from which the pen is lowered slowly, mm.
pub const APPROACH_HEIGHT_MM: f64 = 3.0;
/// How far below the screen surface the slow descent would go if no touch
/// stopped it, mm (the pen's spring takes it).
pub const PRESS_DEPTH_MM: f64 = 1.0;
/// How long to wait for the tablet to report the touch once the pen is down.
pub const CONTACT_DEADLINE: Duration = Duration::from_secs(3);

/// What a jog achieved.
#[derive(Debug, Clone, PartialEq)]
pub struct Jog {
    /// The landmark.
    pub landmark_id: u32,
    /// Where the operator aimed (the landmark plus their error), CSS px.
    pub aimed_css: [f64; 2],
    /// The contact the tablet reported.
    pub contact: PenContact,
    /// The hand pose the controller reports, pen on the screen.
    pub hand: DensoPose,
}

/// Why a jog failed.
#[derive(Debug, thiserror::Error)]
pub enum OperatorError {
    /// The layout has no such landmark.
    #[error("the simulated operator cannot jog to landmark {0}: the layout has no such landmark")]
    UnknownLandmark(u32),
    /// The arm refused or failed.
    #[error("the simulated operator's jog failed: {0}")]
    Robot(#[from] RobotError),
    /// The pen came down but the tablet reported nothing.
    #[error(
        "the pen reached the screen at landmark {0} but the simulated tablet reported no touch within {1:?} (is it connected to the daemon?)"
    )]
    NoContact(u32, Duration),
}

/// Speeds of the simulated operator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JogSpeeds {
    /// Lifting and travelling, % of the arm's maximum.
    pub travel: Speed,
    /// The final slow descent, mm/s (whatever the arm's maximum).
    pub descend_mm_s: f64,
}

impl Default for JogSpeeds {
    fn default() -> Self {
        Self {
            travel: Speed::percent(30.0).expect("30 % is a valid speed"),
            descend_mm_s: 4.0,
        }
    }
}

/// The simulated operator.
#[derive(Debug)]
pub struct SimJogger {
    robot: Arc<dyn Robot>,
    arm: Arc<PhysicalArm>,
    truth: Truth,
    jog_error_css_px: f64,
    rng: Mutex<ChaCha8Rng>,
    contacts: watch::Receiver<PenContact>,
    speeds: JogSpeeds,
    max_speed_mm_s: f64,
}

impl SimJogger {
    /// An operator driving `robot` (whose 100 % is `max_speed_mm_s`) on the
    /// cell `truth` (as it is at each jog), whose real flange is `arm` and whose tablet reports on
    /// `contacts`.
    pub fn new(
        robot: Arc<dyn Robot>,
        arm: Arc<PhysicalArm>,
        truth: Truth,
        noise: &NoiseConfig,
        contacts: watch::Receiver<PenContact>,
        max_speed_mm_s: f64,
    ) -> Self {
        Self {
            robot,
            arm,
            truth,
            jog_error_css_px: noise.jog_error_css_px,
            rng: Mutex::new(ChaCha8Rng::seed_from_u64(
                noise.stream_seed(noise::stream::OPERATOR),
            )),
            contacts,
            speeds: JogSpeeds::default(),
            max_speed_mm_s,
        }
    }

    /// The same operator at other speeds.
    pub fn with_speeds(mut self, speeds: JogSpeeds) -> Self {
        self.speeds = speeds;
        self
    }

    fn descend_speed(&self) -> Speed {
        let p = (100.0 * self.speeds.descend_mm_s / self.max_speed_mm_s).clamp(0.01, 100.0);
        Speed::percent(p).expect("clamped into (0, 100]")
    }

    /// Lifts the pen to the travel height above the screen (along the base's
    /// z), if it is lower.
    ///
    /// # Errors
    /// [`OperatorError::Robot`].
    pub async fn lift(&self) -> Result<(), OperatorError> {
        let reported = self.robot.current_pose().await?;
        let real = self.arm.physical(&reported);
        let tip = self
            .truth
            .with(|cell| cell.base_to_page(&cell.pen_tip_in_base(&real)));
        if tip.height < TRAVEL_HEIGHT_MM {
            // The screen's normal is nearly vertical: climbing a little more than
            // the missing height along z clears it.
            let up = (TRAVEL_HEIGHT_MM - tip.height) * 1.2;
            let target = DensoPose {
                z: reported.z + up,
                ..reported
            };
            self.robot.move_to(target, self.speeds.travel).await?;
        }
        Ok(())
    }

    /// Jogs the pen onto landmark `landmark_id` with the hand at yaw `phi_deg`
    /// and a human's aim, lowers it until the tablet reports the touch, and
    /// leaves it there (the console reads the hand pose next).
    ///
    /// # Errors
    /// [`OperatorError`]: unknown landmark, a robot failure, or no touch.
    pub async fn jog_to(&self, landmark_id: u32, phi_deg: f64) -> Result<Jog, OperatorError> {
        let cell = self.truth.get();
        let l = *cell
            .layout
            .get(landmark_id)
            .ok_or(OperatorError::UnknownLandmark(landmark_id))?;
        let (ex, ey) = {
            let mut rng = self.rng.lock().unwrap_or_else(PoisonError::into_inner);
            (
                self.jog_error_css_px * gaussian(&mut rng),
                self.jog_error_css_px * gaussian(&mut rng),
            )
        };
        let (ax, ay) = (l.x + ex, l.y + ey);
        // Over the aimed point, then straight down along the base's z (the
        // pendant's Z jog): the hand's x, y stay those of the contact however far
        // the descent overshoots.
        let touching = self
            .arm
            .command_for(&cell.hand_pose_touching(ax, ay, phi_deg, 0.0));
        let at = |up: f64| DensoPose {
            z: touching.z + up,
            ..touching
        };
        self.lift().await?;
        self.robot
            .move_to(at(TRAVEL_HEIGHT_MM), self.speeds.travel)
            .await?;
        self.robot
            .move_to(at(APPROACH_HEIGHT_MM), self.speeds.travel)
            .await?;
        let before = self.contacts.borrow().count;
        let mut contacts = self.contacts.clone();
        self.robot
            .start_move(at(-PRESS_DEPTH_MM), self.descend_speed())
            .await?;
        // Stop as soon as the tablet reports the touch, as a person does.
        let touched = tokio::select! {
            c = contacts.wait_for(|c| c.count > before) => c.ok().map(|c| c.clone()),
            idle = self.robot.wait_idle() => { idle?; None }
        };
        self.robot.halt().await?;
        self.robot.wait_idle().await?;
        let contact = match touched {
            Some(c) => c,
            None => tokio::time::timeout(CONTACT_DEADLINE, contacts.wait_for(|c| c.count > before))
                .await
                .ok()
                .and_then(Result::ok)
                .map(|c| c.clone())
                .ok_or(OperatorError::NoContact(landmark_id, CONTACT_DEADLINE))?,
        };
        let hand = self.robot.current_pose().await?;
        Ok(Jog {
            landmark_id,
            aimed_css: [ax, ay],
            contact,
            hand,
        })
    }
}

impl Jogger for SimJogger {
    fn jog_to(&self, landmark_id: u32, phi_deg: f64) -> BoxFuture<'_, Result<(), String>> {
        Box::pin(async move {
            SimJogger::jog_to(self, landmark_id, phi_deg)
                .await
                .map(|_| ())
                .map_err(|e| e.to_string())
        })
    }
}
