//! Targets from any hand pose with a 3-D calibration
//! ([`crate::calibration::rigid`]): the full hand pose (x, y, z and rotation)
//! that puts the pen tip on a point seen from wherever the image was taken,
//! how far the tip may land from it, and whether the point lies in the
//! calibrated area (on the screen, within the hull of what was recorded):
//! outside it the target is refused unless extrapolation is allowed, as the
//! planar model's are. Pure: values in, values out.

use serde::Serialize;

use super::map::Aim;
use crate::area::outside_hull;
use crate::calibration::HandOrientation;
use crate::calibration::rigid::{Calibration3d, TargetUncertainty};
use crate::geometry::DensoPose;

/// In-plane tolerance of the calibrated area, mm (as the planar model's).
pub const AREA_TOLERANCE_MM: f64 = 1.0;

/// How far off the screen's plane a point may be and still be in the
/// calibrated area, mm: every touch was on the screen, and the camera saw
/// only the screen.
pub const AREA_HEIGHT_MM: f64 = 20.0;

/// A target outside the calibrated area.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "the point (base x {x:.1}, y {y:.1}, z {z:.1} mm) lies {beside_mm:.1} mm beside the \
     calibrated area (the hull of the recorded page points, {AREA_TOLERANCE_MM} mm tolerance) and \
     {height_mm:.1} mm off the screen's plane (at most {AREA_HEIGHT_MM} mm): the calibration is \
     not known to hold there (expect about {uncertainty_mm:.2} mm, RMS); allow extrapolation to \
     aim there anyway"
)]
pub struct OutsideArea3d {
    /// The tip's point, base frame, mm.
    pub x: f64,
    /// See `x`.
    pub y: f64,
    /// See `x`.
    pub z: f64,
    /// Distance beside the hull in the screen's plane, mm (0 inside).
    pub beside_mm: f64,
    /// Distance from the screen's plane, mm (unsigned).
    pub height_mm: f64,
    /// The target's in-plane uncertainty there, mm (0 when the calibration
    /// kept no covariance).
    pub uncertainty_mm: f64,
}

impl OutsideArea3d {
    /// How far the point lies from the calibrated area, mm: beside the hull
    /// and off the screen's plane together (a point above the hull is not
    /// 0 mm away).
    pub fn distance_mm(&self) -> f64 {
        self.beside_mm.hypot(self.height_mm)
    }
}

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
    /// How far the tip may land from the point; `None` for a calibration
    /// saved without its covariance.
    pub uncertainty: Option<TargetUncertainty>,
    /// Where the point lies against the calibrated area (`None` for a
    /// calibration saved without it).
    pub area: Option<AreaPlace>,
}

/// Where a 3-D target's point lies against the calibrated area.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AreaPlace {
    /// Distance beside the hull in the screen's plane, mm (0 inside).
    pub beside_mm: f64,
    /// Distance from the screen's plane, mm (unsigned).
    pub height_mm: f64,
    /// Both within their limits.
    pub inside: bool,
}

/// The hand pose with `orientation` that puts the pen tip on the point `aim`
/// names in an image taken at `image_pose` (default: the calibration's
/// capture pose).
///
/// # Errors
/// [`OutsideArea3d`] when the point lies outside the calibrated area and
/// `allow_extrapolation` is false.
pub fn target(
    cal: &Calibration3d,
    aim: &Aim,
    image_pose: Option<DensoPose>,
    orientation: &HandOrientation,
    allow_extrapolation: bool,
) -> Result<Target3d, OutsideArea3d> {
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
    let uncertainty = cal.covariance_matrix().map(|cov| {
        p.target_uncertainty(&cov, &cal.fit.noise, &cal.intrinsics, &at, &point, rotation)
    });
    let area = (!cal.area.is_empty()).then(|| {
        let on = p.base_to_tablet.to_isometry().inverse_transform_point(&tip);
        let beside_mm = outside_hull(&cal.area, [on.x, on.y]);
        AreaPlace {
            beside_mm,
            height_mm: on.z.abs(),
            inside: beside_mm <= AREA_TOLERANCE_MM && on.z.abs() <= AREA_HEIGHT_MM,
        }
    });
    if let Some(a) = area.filter(|a| !a.inside && !allow_extrapolation) {
        return Err(OutsideArea3d {
            x: tip.x,
            y: tip.y,
            z: tip.z,
            beside_mm: a.beside_mm,
            height_mm: a.height_mm,
            uncertainty_mm: uncertainty.map_or(0.0, |u| u.with_sighting_mm),
        });
    }
    Ok(Target3d {
        model: "htm3d",
        pose: p.hand_pose_for_tip(&tip, rotation),
        tip: [tip.x, tip.y, tip.z],
        camera_point: [point.x, point.y, point.z],
        image_pose: at,
        image_pose_assumed: image_pose.is_none(),
        uncertainty,
        area,
    })
}
