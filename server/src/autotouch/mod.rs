//! The robot collects the touches itself: with the tablet as the sensor, the
//! arm finds the screen from the capture pose (a guarded slow descent until
//! the pen hovers, then touches), learns where its pen tip is and where the
//! screen lies from a few contacts at hand yaws far apart, and then touches as
//! many points as the fit wants, each contact measured by the tablet.
//!
//! - [`estimate`]: the pen tip in the hand and the screen's pose from the
//!   contacts alone (engine).
//! - [`plan`]: the bootstrap touches, the collection plan and each descent's
//!   margins (engine).
//! - [`start`]: the 3-D calibration's start from the contacts' fit (engine).
//! - [`driver`]: the loop that drives the arm and listens to the tablet (the
//!   edge).
//! - [`fits`]: the run's fits, off the async threads, with the touches they
//!   leave out.
//! - [`record`]: a recorded touch as the session's log keeps it.

pub use engine::autotouch::{estimate, plan, start};

pub mod driver;
#[cfg(test)]
mod estimate_tests;
pub mod fits;
pub mod record;
