//! The 3-D calibration's start from the automatic touches alone: the pen tip
//! and the screen's pose come from the contacts' fit ([`super::estimate`]),
//! the camera in the hand from the captures
//! ([`crate::calibration::touch_start::camera_in_hand`]). No landmark needs to
//! be touched, so no planar fit is needed to begin.
//!
//! Pure: values in, values out.

use super::estimate::Estimate;
use crate::calibration::rigid::RigidParams;
use crate::calibration::touch_start::camera_in_hand;
use crate::dataset::v2::DatasetV2;
use crate::geometry::DensoPose;

/// The 3-D model's start for `ds` from the contacts' `estimate`.
///
/// # Errors
/// A sentence when the captures see fewer than three landmarks in all, or
/// only collinear ones.
pub fn rigid_start(estimate: &Estimate, ds: &DatasetV2) -> Result<RigidParams, String> {
    let hand_to_camera = camera_in_hand(ds, &estimate.screen)?;
    Ok(RigidParams {
        hand_to_camera: DensoPose::from_isometry(&hand_to_camera),
        pen_tip: estimate.pen_tip.into(),
        base_to_tablet: DensoPose::from_isometry(&estimate.screen),
    })
}
