//! The poses of a capture set: from the operator's capture pose, 2–4 more
//! hand poses from which the camera sees the same part of the tablet from
//! elsewhere (higher and lower by about 50 mm, the hand turned ±25° about its
//! axis, tilted up to about 10° unless the arm only has four axes). Several
//! views are what separate the camera's tilt from its offset on the hand, and
//! tilted views are what pin the camera's and the pen's height on the hand
//! (straight-down views leave them a gauge). Pure.
//!
//! Every pose turns about a pivot on the hand's axis `pivot_depth_mm` below
//! the flange (about where the tablet is at the capture pose), so the view's
//! centre stays near where it was whatever the camera's offset on the hand.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::geometry::DensoPose;

/// The most extra poses a capture set visits.
pub const MAX_EXTRA_POSES: usize = 4;

/// How a capture set moves away from the capture pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureSetPlan {
    /// Extra poses after the capture pose, 0 to [`MAX_EXTRA_POSES`].
    pub extra: usize,
    /// Height change of the higher and lower poses, mm.
    pub height_mm: f64,
    /// Hand turn about its own axis, degrees (alternating sign).
    pub yaw_deg: f64,
    /// Tilt away from the capture pose's axis, degrees; ignored for a
    /// four-axis arm.
    pub tilt_deg: f64,
    /// The arm has four axes (RX 180, RY 0 only): no tilt.
    pub four_axis: bool,
    /// Depth of the turning point below the flange along the hand's axis, mm.
    pub pivot_depth_mm: f64,
}

impl CaptureSetPlan {
    /// Three extra poses, ±50 mm, ±25°, 10° of tilt, turning about a point
    /// 200 mm below the flange.
    pub const DEFAULT: CaptureSetPlan = CaptureSetPlan {
        extra: 3,
        height_mm: 50.0,
        yaw_deg: 25.0,
        tilt_deg: 10.0,
        four_axis: false,
        pivot_depth_mm: 200.0,
    };

    /// The same plan for a four-axis arm.
    pub fn four_axis(self) -> Self {
        CaptureSetPlan {
            four_axis: true,
            ..self
        }
    }

    /// The capture pose followed by the plan's extra poses. Each extra pose
    /// is `(height, yaw, tilt direction)` from a fixed pattern: up and
    /// turned one way, down and turned the other, then halfway up and down
    /// with the turns swapped; the tilts lean to four directions 90° apart.
    pub fn poses(&self, capture: &DensoPose) -> Vec<DensoPose> {
        // (height factor, yaw sign, tilt direction about the base z, degrees).
        const PATTERN: [(f64, f64, f64); MAX_EXTRA_POSES] = [
            (1.0, 1.0, 0.0),
            (-1.0, -1.0, 90.0),
            (0.5, -1.0, 180.0),
            (-0.5, 1.0, 270.0),
        ];
        let mut out = vec![*capture];
        for &(h, s, dir) in PATTERN.iter().take(self.extra.min(MAX_EXTRA_POSES)) {
            let tilt = if self.four_axis { 0.0 } else { self.tilt_deg };
            out.push(turned(
                capture,
                self.pivot_depth_mm,
                h * self.height_mm,
                s * self.yaw_deg,
                (tilt, dir),
            ));
        }
        out
    }
}

/// `capture` moved as a capture set moves it: turned by `yaw_deg` about the
/// base's z and tilted by `tilt.0` degrees leaning towards the base direction
/// `tilt.1` (degrees from x), both about the pivot `pivot_depth_mm` below the
/// flange on the hand's axis, then raised by `up_mm` along the new axis. With
/// no tilt a straight-down pose stays one exactly (RX, RY kept).
pub fn turned(
    capture: &DensoPose,
    pivot_depth_mm: f64,
    up_mm: f64,
    yaw_deg: f64,
    (tilt_deg, tilt_dir_deg): (f64, f64),
) -> DensoPose {
    let start = capture.to_isometry();
    let axis = start.rotation * Vector3::z();
    let pivot = start * Point3::new(0.0, 0.0, pivot_depth_mm);
    let yaw = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians());
    let d = tilt_dir_deg.to_radians();
    let lean = Vector3::new(d.cos(), d.sin(), 0.0);
    // Lean about the horizontal axis at right angles to `lean`.
    let about = nalgebra::Unit::new_normalize(Vector3::z().cross(&lean));
    let tilt = Rotation3::from_axis_angle(&about, tilt_deg.to_radians());
    let turn = tilt * yaw;
    // Turn about the pivot, then move along the new axis: up is against the
    // hand's axis (which points down at the tablet).
    let position =
        pivot + turn * (Point3::from(start.translation.vector) - pivot) - turn * axis * up_mm;
    let rotation =
        UnitQuaternion::from_rotation_matrix(&(turn * start.rotation.to_rotation_matrix()));
    let iso = Isometry3::from_parts(Translation3::from(position.coords), rotation);
    let mut pose = DensoPose::from_isometry(&iso);
    if tilt_deg == 0.0 && crate::dataset::v2::tilt_deg(capture) < 1e-9 {
        // Keep the four-axis form exactly (no round-off in RX, RY).
        pose.rx = capture.rx;
        pose.ry = capture.ry;
    }
    pose
}

impl Default for CaptureSetPlan {
    fn default() -> Self {
        CaptureSetPlan::DEFAULT
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::v2::tilt_deg;

    #[test]
    fn poses_move_up_down_turn_and_tilt_about_the_pivot() {
        let capture = DensoPose::new(320.0, -70.0, 290.0, 180.0, 0.0, 180.0);
        let poses = CaptureSetPlan::DEFAULT.poses(&capture);
        assert_eq!(poses.len(), 4);
        assert_eq!(poses[0], capture);
        // Up 50, down 50, up 25 along the axis (the capture looks straight
        // down, so along the base's z), give or take the tilt's lift.
        for (p, dz) in poses[1..].iter().zip([50.0, -50.0, 25.0]) {
            let up = p.z - capture.z;
            assert!((up - dz).abs() < 4.0, "{p:?}");
            assert!((tilt_deg(p) - 10.0).abs() < 1e-6, "{p:?}");
        }
        // The pivot stays on each pose's axis at the same depth.
        let pivot = capture.to_isometry() * Point3::new(0.0, 0.0, 200.0);
        for (p, h) in poses[1..].iter().zip([1.0, -1.0, 0.5]) {
            let q = p.to_isometry().inverse() * pivot;
            assert!(q.x.abs() < 1e-6 && q.y.abs() < 1e-6, "{q}");
            assert!((q.z - (200.0 + 50.0 * h)).abs() < 1e-6, "{q}");
        }
        let turn = |p: &DensoPose| {
            let a = capture.rotation().matrix().column(0).into_owned();
            let b = p.rotation().matrix().column(0).into_owned();
            (a.x * b.y - a.y * b.x)
                .atan2(a.x * b.x + a.y * b.y)
                .to_degrees()
        };
        assert!((turn(&poses[1]).abs() - 25.0).abs() < 2.0);
        assert!(
            turn(&poses[1]) * turn(&poses[2]) < 0.0,
            "the turns alternate"
        );
    }

    #[test]
    fn a_four_axis_plan_never_tilts() {
        let capture = DensoPose::new(300.0, -60.0, 300.0, 180.0, 0.0, 180.0);
        let plan = CaptureSetPlan {
            extra: 4,
            ..CaptureSetPlan::DEFAULT
        }
        .four_axis();
        let poses = plan.poses(&capture);
        assert_eq!(poses.len(), 5);
        for p in &poses {
            assert_eq!((p.rx, p.ry), (180.0, 0.0), "{p:?}");
        }
        assert!((poses[2].z - 250.0).abs() < 1e-9);
        assert_eq!(CaptureSetPlan { extra: 9, ..plan }.poses(&capture).len(), 5);
    }
}
