//! The devices the daemon drives, as one value handed to it at start: the arm,
//! the camera, (in the simulated cell only) a simulated operator, and the
//! motion guard's workspace box and speed cap for every autonomous move.
//!
//! This is the contract between the daemon (console, check) and whoever builds
//! the cell: `tabletcal serve` from its flags, `serve --simulate` from the
//! simulated cell, and the tests. It owns no tasks and no sockets.

use std::fmt;
use std::sync::{Arc, Mutex};

use crate::camera::FrameSource;
use crate::robot::{BoxFuture, Robot, Speed, Workspace};

/// A camera shared by the daemon's handlers; capture blocks, so call it from
/// `tokio::task::spawn_blocking`.
pub type SharedCamera = Arc<Mutex<Box<dyn FrameSource>>>;

/// Everything the daemon may move or read. Cheap to clone.
#[derive(Clone)]
pub struct Devices {
    /// The arm; `None` → the console says "robot not connected".
    pub robot: Option<Arc<dyn Robot>>,
    /// The hand camera; `None` → the console says "camera not connected".
    pub camera: Option<SharedCamera>,
    /// Only in the simulated cell: someone who jogs the arm to a landmark.
    pub operator: Option<Arc<dyn Jogger>>,
    /// The box (robot base frame, mm) every autonomous target must lie in:
    /// the space above the tablet. Autonomous moves go through a
    /// [`crate::robot::MotionGuard`] with this box.
    pub workspace: Workspace,
    /// The speed cap of every autonomous move.
    pub max_speed: Speed,
    /// The arm's linear speed at 100 %, mm/s, when known: the automatic
    /// touches set their slow descents in mm/s and need it.
    pub arm_mm_s: Option<f64>,
}

/// A workspace that contains no point (min > max): with it the motion guard
/// refuses every autonomous move. The default until a box is configured.
pub const NO_WORKSPACE: Workspace = Workspace {
    min: [f64::INFINITY; 3],
    max: [f64::NEG_INFINITY; 3],
};

impl Devices {
    /// No robot, no camera, no operator; a workspace that refuses every move
    /// and a 10 % speed cap.
    pub fn none() -> Self {
        Self {
            robot: None,
            camera: None,
            operator: None,
            workspace: NO_WORKSPACE,
            max_speed: Speed::percent(10.0).expect("10 % is a valid speed"),
            arm_mm_s: None,
        }
    }
}

impl Default for Devices {
    fn default() -> Self {
        Self::none()
    }
}

impl fmt::Debug for Devices {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let camera = self.camera.as_ref().map(|c| match c.lock() {
            Ok(source) => source.describe(),
            Err(_) => "camera (lock poisoned)".to_owned(),
        });
        f.debug_struct("Devices")
            .field("robot", &self.robot)
            .field("camera", &camera)
            .field("operator", &self.operator)
            .field("workspace", &self.workspace)
            .field("max_speed", &self.max_speed)
            .finish()
    }
}

/// Who jogs the pen onto a landmark for the console's Jog: a person with a
/// teach pendant (in the simulated cell, [`crate::sim::operator::SimJogger`]).
pub trait Jogger: Send + Sync + fmt::Debug {
    /// Jogs the simulated arm so the pen rests on landmark `landmark_id` with
    /// a human-like error, at hand yaw `phi_deg` (the paper's φ; DENSO
    /// RZ = 180 − φ), as a person with a teach pendant would. Returns when the
    /// arm has stopped; `Err` is a sentence for the operator.
    fn jog_to(&self, landmark_id: u32, phi_deg: f64) -> BoxFuture<'_, Result<(), String>>;
}

/// The hand yaw φ (degrees) used by default for landmark number `index`
/// (0-based, recording order) of `count`: 90° down to −90° in equal steps, so
/// the pen offset is seen from every side. For the paper's nine landmarks
/// that is its φ_m = 90 − 22.5·m; any other count stays within ±90°.
pub fn default_phi_deg(index: usize, count: usize) -> f64 {
    if count <= 1 {
        return 90.0;
    }
    90.0 - 180.0 * index as f64 / (count - 1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaws_follow_the_paper_for_nine_landmarks_and_stay_within_90() {
        for m in 0..9 {
            assert!((default_phi_deg(m, 9) - (90.0 - 22.5 * m as f64)).abs() < 1e-12);
        }
        assert_eq!(default_phi_deg(0, 16), 90.0);
        assert_eq!(default_phi_deg(15, 16), -90.0);
        assert_eq!(default_phi_deg(0, 1), 90.0);
    }
}
