//! Targets from any hand pose with a 3-D calibration
//! ([`crate::calibration::rigid`]): the full hand pose (x, y, z and rotation)
//! that puts the pen tip on a point seen from wherever the image was taken.
//! Pure: values in, values out.

use serde::Serialize;

use super::map::Aim;
use crate::calibration::HandOrientation;
use crate::calibration::rigid::Calibration3d;
use crate::geometry::DensoPose;

/// A 3-D target: the hand pose and what it aims at.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Target3d {
    /// `"htm3d"`.
    pub model: &'static str,
    /// The full hand (flange) pose in the base frame, mm and degrees.
    pub pose: DensoPose,
    /// Where the pen tip is aimed, base frame, mm.
    pub tip: [f64; 3],
    /// The camera-frame point, mm.
    pub camera_point: [f64; 3],
    /// The hand pose the image was taken at.
    pub image_pose: DensoPose,
    /// True when the image pose was not given and the calibration's capture
    /// pose was assumed.
    pub image_pose_assumed: bool,
}

/// The hand pose with `orientation` that puts the pen tip on the point `aim`
/// names in an image taken at `image_pose` (default: the calibration's
/// capture pose).
pub fn target(
    cal: &Calibration3d,
    aim: &Aim,
    image_pose: Option<DensoPose>,
    orientation: &HandOrientation,
) -> Target3d {
    let point = match *aim {
        Aim::Pixel { u, v, depth } => cal.intrinsics.deproject(u, v, depth),
        Aim::Camera { x, y, z } => nalgebra::Point3::new(x, y, z),
    };
    let at = image_pose.unwrap_or(cal.capture_pose);
    let p = &cal.fit.params;
    let tip = p.base_to_camera(&at) * point;
    let rotation = match *orientation {
        HandOrientation::Yaw(phi) => {
            let o = DensoPose::downward(0.0, 0.0, 0.0, phi);
            [o.rx, o.ry, o.rz]
        }
        HandOrientation::Denso(r) => r,
    };
    Target3d {
        model: "htm3d",
        pose: p.hand_pose_for_tip(&tip, rotation),
        tip: [tip.x, tip.y, tip.z],
        camera_point: [point.x, point.y, point.z],
        image_pose: at,
        image_pose_assumed: image_pose.is_none(),
    }
}
