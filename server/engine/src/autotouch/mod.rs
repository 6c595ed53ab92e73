//! The pure half of the robot collecting its own touches: with the tablet as
//! the sensor, where the pen tip is in the hand and where the screen lies,
//! from contacts alone; and the touch plan. The server's `autotouch::driver`
//! moves the arm and listens to the tablet.
//!
//! - [`estimate`]: the pen tip in the hand and the screen's pose from the
//!   contacts alone.
//! - [`plan`]: the bootstrap touches, the collection plan and each descent's
//!   margins.
//! - [`start`]: the 3-D calibration's start from the contacts' fit and the
//!   captures (no landmark touched).

pub mod estimate;
pub mod plan;
pub mod start;
