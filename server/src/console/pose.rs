//! "Go to capture pose": the arm goes back, slowly and through the motion
//! guard, to the pose the session's current capture was taken from, so that
//! capturing again after a jog, a check or a drift check sees the tablet as
//! the first capture did. Real and simulated arms alike: the target is the
//! hand pose read over b-CAP at that capture, nothing simulator-specific.

use super::{Console, ConsoleError, Job, lock};
use crate::geometry::DensoPose;
use crate::robot::{MotionGuard, Robot, Speed};

/// The fastest the return may go, % (and never above the guard's cap): the
/// arm leaves the tablet, so slow and predictable beats quick.
const RETURN_SPEED_PERCENT: f64 = 20.0;

impl Console {
    /// Moves the arm to the session's capture pose: first straight up (same
    /// x, y and orientation) to the capture pose's height when it is below
    /// it, then to the capture pose itself. Both moves are checked against
    /// the motion guard before anything is sent; STOP halts them.
    ///
    /// # Errors
    /// In words: no capture in the session yet, robot not connected, busy,
    /// a move outside the guard's box, or the move failed.
    pub async fn go_to_capture_pose(&self, session: &str) -> Result<DensoPose, ConsoleError> {
        let s = self.session(session)?;
        let target = lock(&s)
            .current_capture()
            .map(|c| c.capture_pose)
            .ok_or_else(|| {
                ConsoleError::conflict(
                    "this session has no capture yet, so there is no capture pose to return to: \
                     put the arm where the camera sees the whole tablet (teach pendant) and capture",
                )
            })?;
        let robot = self.robot()?;
        let _job = self.begin(Job::Returning)?;
        let cap = self.devices.max_speed;
        let speed = Speed::percent(cap.as_percent().min(RETURN_SPEED_PERCENT)).unwrap_or(cap);
        let guard = MotionGuard::new(robot, self.devices.workspace, cap);
        let here = self.read_pose().await?;
        let lift = (here.z < target.z).then_some(DensoPose {
            z: target.z,
            ..here
        });
        for pose in lift.iter().chain([&target]) {
            guard.check(pose, speed).map_err(|e| {
                ConsoleError::conflict(format!(
                    "cannot go to the capture pose: {e}; nothing was sent to the robot"
                ))
            })?;
        }
        for pose in lift.into_iter().chain([target]) {
            guard.move_to(pose, speed).await.map_err(|e| {
                ConsoleError::conflict(format!("the move to the capture pose failed: {e}"))
            })?;
        }
        Ok(target)
    }
}
