//! The robot arm as the daemon sees it: the object-safe [`Robot`] trait, its
//! b-CAP implementation and the motion guard.
//!
//! - [`connection`]: b-CAP packets over a byte stream (the only socket code).
//! - [`client`]: request/response on one connection: serials, keep-alives,
//!   timeouts, HRESULTs → [`RobotError::Remote`].
//! - `link`: [`BcapConfig`], opening a session up to Controller_GetRobot,
//!   one call, the main link's last round trip.
//! - [`halt`]: the second session that serves nothing but Robot_Halt.
//! - [`actor`]: [`BcapRobot`], the cloneable handle; one task owns the
//!   connection, reconnects with backoff and never re-sends a motion command;
//!   a motion command never waits long behind other requests
//!   ([`RobotError::Busy`] after `actor::MOVE_GRACE`).
//! - [`guard`]: [`MotionGuard`], a decorator that refuses targets outside a
//!   workspace box and speeds above a cap before anything reaches the arm.
//!
//! # Haltable moves
//! b-CAP allows one request in flight per connection, so a blocking
//! Robot_Move would lock out Robot_Halt until the move ends. Moves are
//! therefore sent with the `NEXT` option: the controller replies as soon as it
//! has *accepted* the motion ([`Robot::start_move`]), and the connection stays
//! free. [`Robot::wait_idle`] then polls the robot variable `@BUSY_STATUS`
//! until the motion has *finished*. (`@BUSY_STATUS` is the RC8 robot variable
//! for "motion in progress"; the simulator implements it, and it should be
//! checked once on real hardware.)
//!
//! # Halts that do not queue
//! A [`Robot::halt`] never waits for the call in flight on the main link (a
//! controller can stall a CurPos for as long as it keeps sending keep-alives):
//! [`BcapRobot`] keeps a second b-CAP session used for nothing but
//! Robot_Halt, and falls back to the main link (ahead of anything queued)
//! only if that one fails. After the link is lost while the arm may be
//! moving, the arm is halted at once on the halt session and again first
//! thing on the reconnected main session, before TakeArm. Whether an RC8
//! accepts Robot_Halt on a session that does not hold the arm is not in the
//! spec (§10.3); the simulator does, and the fallback covers a refusal.
//!
//! # Speed
//! [`Speed`] is a percentage of the controller's maximum internal speed, as
//! DENSO's `Speed=` move option takes it (the effective speed is also scaled
//! by ExtSpeed). The simulator maps 100 % to `SimConfig::max_speed_mm_s`.

use std::fmt;
use std::future::Future;
use std::pin::Pin;
use std::time::Duration;

use protocol::bcap::HResult;

use crate::geometry::DensoPose;

pub mod actor;
pub mod client;
pub mod connection;
pub mod guard;
pub mod halt;
mod link;

pub use actor::BcapRobot;
pub use guard::{GuardError, MotionGuard, Workspace};
pub use link::BcapConfig;

/// A boxed future, so that [`Robot`] can be used as `Arc<dyn Robot>`.
pub type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// Motion speed as a percentage (0, 100] of the controller's maximum.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Speed(f64);

impl Speed {
    /// A speed in percent; `None` unless 0 < percent ≤ 100.
    pub fn percent(p: f64) -> Option<Self> {
        (p > 0.0 && p <= 100.0).then_some(Self(p))
    }

    /// The percentage.
    pub fn as_percent(self) -> f64 {
        self.0
    }
}

impl fmt::Display for Speed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} %", self.0)
    }
}

/// What can go wrong talking to the arm.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum RobotError {
    /// The controller answered with a failure HRESULT.
    #[error("controller refused {function}: {hresult}")]
    Remote {
        /// The b-CAP function.
        function: &'static str,
        /// What it answered.
        hresult: HResult,
    },
    /// No reply (nor keep-alive) in time; the connection was dropped.
    #[error("{function}: no reply from the controller within {after:?}")]
    Timeout {
        /// The b-CAP function.
        function: &'static str,
        /// How long we waited.
        after: Duration,
    },
    /// The link failed or could not be (re)established.
    #[error("b-CAP link to {addr} down: {reason}")]
    Link {
        /// The controller address.
        addr: String,
        /// Why.
        reason: String,
    },
    /// The link dropped after a motion command was sent and before its reply:
    /// the arm may or may not be moving. The command is never re-sent.
    #[error(
        "link lost after {function} was sent; the motion may have started and was NOT re-sent; check the arm"
    )]
    MotionOutcomeUnknown {
        /// The b-CAP function.
        function: &'static str,
    },
    /// The controller's reply was not what the function returns.
    #[error("{function}: unexpected reply: {reason}")]
    BadReply {
        /// The b-CAP function.
        function: &'static str,
        /// What was wrong.
        reason: String,
    },
    /// The motion guard refused the command; nothing was sent.
    #[error(transparent)]
    Guard(#[from] GuardError),
    /// The motion did not finish within the allowed time.
    #[error("motion still in progress after {0:?}")]
    MotionTimeout(Duration),
    /// A motion command found other requests still queued or in flight after
    /// its short grace; it was refused rather than queued (a stale move is a
    /// safety problem). Nothing was sent. Retry once the robot is idle.
    #[error(
        "robot busy: {function} refused, {ahead} request(s) queued or in flight; nothing was sent"
    )]
    Busy {
        /// The b-CAP function that was refused.
        function: &'static str,
        /// How many requests were ahead of it.
        ahead: usize,
    },
    /// The robot task has stopped (shutdown).
    #[error("robot task stopped")]
    Stopped,
}

/// A robot arm. Object-safe: the daemon holds it as `Arc<dyn Robot>`.
///
/// # Implementation
/// Every method must finish in bounded time (a timeout on every call) and
/// report failures as [`RobotError`], never panic. [`Robot::start_move`] must
/// return once the motion is accepted, leaving [`Robot::halt`] usable while
/// the arm moves.
pub trait Robot: Send + Sync + fmt::Debug {
    /// The flange pose now.
    fn current_pose(&self) -> BoxFuture<'_, Result<DensoPose, RobotError>>;

    /// Starts a linear move to `target` at `speed`; returns when the
    /// controller has accepted it ("accepted"). A move must not wait long
    /// behind other requests: an implementation that serialises them (as
    /// [`BcapRobot`] does) fails with [`RobotError::Busy`] instead of going
    /// out stale.
    fn start_move(&self, target: DensoPose, speed: Speed) -> BoxFuture<'_, Result<(), RobotError>>;

    /// Waits until the arm has stopped ("finished"), after a move or a halt.
    fn wait_idle(&self) -> BoxFuture<'_, Result<(), RobotError>>;

    /// Stops any motion at once.
    fn halt(&self) -> BoxFuture<'_, Result<(), RobotError>>;

    /// Takes motion authority (TakeArm).
    fn take_arm(&self) -> BoxFuture<'_, Result<(), RobotError>>;

    /// Gives motion authority back (GiveArm).
    fn give_arm(&self) -> BoxFuture<'_, Result<(), RobotError>>;

    /// Switches the servo motors on or off.
    fn set_motor(&self, on: bool) -> BoxFuture<'_, Result<(), RobotError>>;

    /// True while the controller answers: the last round trip on the link
    /// succeeded, and recently. A robot without a link of its own says true.
    fn is_connected(&self) -> bool {
        true
    }

    /// Moves to `target` and waits until the arm has stopped.
    fn move_to(&self, target: DensoPose, speed: Speed) -> BoxFuture<'_, Result<(), RobotError>> {
        Box::pin(async move {
            self.start_move(target, speed).await?;
            self.wait_idle().await
        })
    }
}

/// A shared robot is a robot (so `Arc<dyn Robot>` can be guarded or passed on).
impl<R: Robot + ?Sized> Robot for std::sync::Arc<R> {
    fn current_pose(&self) -> BoxFuture<'_, Result<DensoPose, RobotError>> {
        (**self).current_pose()
    }
    fn start_move(&self, target: DensoPose, speed: Speed) -> BoxFuture<'_, Result<(), RobotError>> {
        (**self).start_move(target, speed)
    }
    fn wait_idle(&self) -> BoxFuture<'_, Result<(), RobotError>> {
        (**self).wait_idle()
    }
    fn halt(&self) -> BoxFuture<'_, Result<(), RobotError>> {
        (**self).halt()
    }
    fn take_arm(&self) -> BoxFuture<'_, Result<(), RobotError>> {
        (**self).take_arm()
    }
    fn give_arm(&self) -> BoxFuture<'_, Result<(), RobotError>> {
        (**self).give_arm()
    }
    fn set_motor(&self, on: bool) -> BoxFuture<'_, Result<(), RobotError>> {
        (**self).set_motor(on)
    }
    fn is_connected(&self) -> bool {
        (**self).is_connected()
    }
}
