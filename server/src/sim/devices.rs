//! The devices a daemon drives in the simulated cell ([`SimWorld::devices`]):
//! the b-CAP robot, the camera, the simulated operator ([`SimWorld::operator`])
//! and the workspace box. Apart from [`super::world`] so that the running cell
//! does not depend on the operator who stands beside it.

use std::sync::{Arc, Mutex};

use super::operator::SimJogger;
use super::world::SimWorld;
use crate::devices::{Devices, SharedCamera};
use crate::robot::{Robot, Speed};

impl SimWorld {
    /// The simulated operator, jogging `robot` (the daemon's robot handle,
    /// guarded or not).
    pub fn operator(&self, robot: Arc<dyn Robot>) -> SimJogger {
        SimJogger::new(
            robot,
            self.arm(),
            self.truth.clone(),
            &self.config().noise,
            self.contacts(),
            self.config().max_speed_mm_s,
        )
    }

    /// The devices a daemon drives in the simulated cell: the b-CAP robot, the
    /// camera, the operator, the workspace box around the tablet and a speed
    /// cap of `max_speed`.
    pub fn devices(&self, max_speed: Speed) -> Devices {
        let robot: Arc<dyn Robot> = Arc::new(self.robot());
        let camera: SharedCamera = Arc::new(Mutex::new(Box::new(self.camera())));
        Devices {
            operator: Some(Arc::new(self.operator(robot.clone()))),
            robot: Some(robot),
            camera: Some(camera),
            workspace: self.workspace(),
            max_speed,
            arm_mm_s: Some(self.config().max_speed_mm_s),
        }
    }
}
