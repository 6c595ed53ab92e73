//! [`MotionGuard`]: a [`Robot`] decorator that refuses any target outside a
//! workspace box, or any speed above a cap, before a single packet is sent.
//! Every autonomous move goes through it (openrr's joint limiters, as a
//! decorator over the same trait, so the sim and the real arm get the same
//! checks).

use std::fmt;

use super::{BoxFuture, Robot, RobotError, Speed};
use crate::geometry::DensoPose;
pub use crate::geometry::Workspace;

/// Why the guard refused a command.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GuardError {
    /// The target lies outside the workspace box.
    #[error(
        "motion guard: target {axis} = {value:.3} mm is outside the workspace [{min:.3}, {max:.3}] mm; nothing was sent to the robot"
    )]
    OutsideWorkspace {
        /// "X", "Y" or "Z".
        axis: &'static str,
        /// The commanded coordinate.
        value: f64,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// The target has a non-finite coordinate.
    #[error("motion guard: target {0:?} has a non-finite number; nothing was sent to the robot")]
    NotFinite(DensoPose),
    /// The speed is above the cap.
    #[error(
        "motion guard: speed {requested} exceeds the cap of {cap}; nothing was sent to the robot"
    )]
    TooFast {
        /// What was asked.
        requested: Speed,
        /// The cap.
        cap: Speed,
    },
}

/// Wraps any robot with a workspace box and a speed cap.
pub struct MotionGuard<R> {
    inner: R,
    workspace: Workspace,
    max_speed: Speed,
}

impl<R: fmt::Debug> fmt::Debug for MotionGuard<R> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("MotionGuard")
            .field("inner", &self.inner)
            .field("workspace", &self.workspace)
            .field("max_speed", &self.max_speed)
            .finish()
    }
}

impl<R: Robot> MotionGuard<R> {
    /// Guards `inner` with `workspace` and `max_speed`.
    pub fn new(inner: R, workspace: Workspace, max_speed: Speed) -> Self {
        Self {
            inner,
            workspace,
            max_speed,
        }
    }

    /// Checks a move without sending it.
    pub fn check(&self, target: &DensoPose, speed: Speed) -> Result<(), GuardError> {
        if target.to_array().iter().any(|v| !v.is_finite()) {
            return Err(GuardError::NotFinite(*target));
        }
        let p = [target.x, target.y, target.z];
        for (i, axis) in ["X", "Y", "Z"].into_iter().enumerate() {
            let (min, max) = (self.workspace.min[i], self.workspace.max[i]);
            if !(p[i] >= min && p[i] <= max) {
                return Err(GuardError::OutsideWorkspace {
                    axis,
                    value: p[i],
                    min,
                    max,
                });
            }
        }
        if speed > self.max_speed {
            return Err(GuardError::TooFast {
                requested: speed,
                cap: self.max_speed,
            });
        }
        Ok(())
    }

    /// The guarded robot.
    pub fn inner(&self) -> &R {
        &self.inner
    }
}

impl<R: Robot> Robot for MotionGuard<R> {
    fn current_pose(&self) -> BoxFuture<'_, Result<DensoPose, RobotError>> {
        self.inner.current_pose()
    }

    fn start_move(&self, target: DensoPose, speed: Speed) -> BoxFuture<'_, Result<(), RobotError>> {
        match self.check(&target, speed) {
            Ok(()) => self.inner.start_move(target, speed),
            Err(e) => Box::pin(async move { Err(e.into()) }),
        }
    }

    fn wait_idle(&self) -> BoxFuture<'_, Result<(), RobotError>> {
        self.inner.wait_idle()
    }

    fn halt(&self) -> BoxFuture<'_, Result<(), RobotError>> {
        self.inner.halt()
    }

    fn take_arm(&self) -> BoxFuture<'_, Result<(), RobotError>> {
        self.inner.take_arm()
    }

    fn give_arm(&self) -> BoxFuture<'_, Result<(), RobotError>> {
        self.inner.give_arm()
    }

    fn set_motor(&self, on: bool) -> BoxFuture<'_, Result<(), RobotError>> {
        self.inner.set_motor(on)
    }

    fn is_connected(&self) -> bool {
        self.inner.is_connected()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_box_and_the_cap_are_checked_with_clear_messages() {
        #[derive(Debug)]
        struct Never;
        impl Robot for Never {
            fn current_pose(&self) -> BoxFuture<'_, Result<DensoPose, RobotError>> {
                unreachable!("the guard only checks")
            }
            fn start_move(&self, _: DensoPose, _: Speed) -> BoxFuture<'_, Result<(), RobotError>> {
                unreachable!("the guard only checks")
            }
            fn wait_idle(&self) -> BoxFuture<'_, Result<(), RobotError>> {
                unreachable!("the guard only checks")
            }
            fn halt(&self) -> BoxFuture<'_, Result<(), RobotError>> {
                unreachable!("the guard only checks")
            }
            fn take_arm(&self) -> BoxFuture<'_, Result<(), RobotError>> {
                unreachable!("the guard only checks")
            }
            fn give_arm(&self) -> BoxFuture<'_, Result<(), RobotError>> {
                unreachable!("the guard only checks")
            }
            fn set_motor(&self, _: bool) -> BoxFuture<'_, Result<(), RobotError>> {
                unreachable!("the guard only checks")
            }
        }
        let g = MotionGuard::new(
            Never,
            Workspace {
                min: [100.0, -200.0, 50.0],
                max: [500.0, 200.0, 400.0],
            },
            Speed::percent(20.0).unwrap(),
        );
        let ok = DensoPose::new(300.0, 0.0, 100.0, 180.0, 0.0, 180.0);
        let slow = Speed::percent(5.0).unwrap();
        assert_eq!(g.check(&ok, slow), Ok(()));
        let low = DensoPose { z: 10.0, ..ok };
        let e = g.check(&low, slow).unwrap_err();
        assert_eq!(
            e.to_string(),
            "motion guard: target Z = 10.000 mm is outside the workspace [50.000, 400.000] mm; nothing was sent to the robot"
        );
        assert!(matches!(
            g.check(&ok, Speed::percent(50.0).unwrap()),
            Err(GuardError::TooFast { .. })
        ));
        assert!(matches!(
            g.check(&DensoPose { x: f64::NAN, ..ok }, slow),
            Err(GuardError::NotFinite(_))
        ));
    }
}
