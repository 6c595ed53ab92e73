//! The 3-D calibration's start from the automatic touches alone: the pen tip
//! and the screen's pose come from the contacts' fit ([`super::estimate`]),
//! the camera in the hand from the captures (each seen landmark's camera
//! point against where that fit puts its page point, in the hand frame, one
//! rigid least-squares alignment over every capture). No landmark needs to
//! be touched, so no planar fit is needed to begin.
//!
//! Pure: values in, values out.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};

use super::estimate::Estimate;
use crate::calibration::rigid::RigidParams;
use crate::dataset::v2::DatasetV2;
use crate::geometry::DensoPose;

/// The 3-D model's start for `ds` from the contacts' `estimate`.
///
/// # Errors
/// A sentence when the captures see fewer than three landmarks in all, or
/// only collinear ones.
pub fn rigid_start(estimate: &Estimate, ds: &DatasetV2) -> Result<RigidParams, String> {
    let k = ds.screen.mm_per_css_px();
    let mut camera: Vec<Point3<f64>> = Vec::new();
    let mut hand: Vec<Point3<f64>> = Vec::new();
    for c in &ds.captures {
        let page_to_hand = c.hand.to_isometry().inverse() * estimate.screen;
        for l in &c.landmarks {
            camera.push(ds.intrinsics.deproject(l.image.u, l.image.v, l.depth_mm));
            hand.push(page_to_hand * Point3::new(k * l.page.x, k * l.page.y, 0.0));
        }
    }
    let hand_to_camera = align(&camera, &hand).ok_or_else(|| {
        format!(
            "the captures see {} landmarks, not three apart from one line: the camera cannot be placed in the hand",
            camera.len()
        )
    })?;
    Ok(RigidParams {
        hand_to_camera: DensoPose::from_isometry(&hand_to_camera),
        pen_tip: estimate.pen_tip.into(),
        base_to_tablet: DensoPose::from_isometry(&estimate.screen),
    })
}

/// The rigid motion T minimising Σ |T·aᵢ − bᵢ|² (Kabsch), `None` for fewer
/// than three points or collinear ones.
fn align(a: &[Point3<f64>], b: &[Point3<f64>]) -> Option<Isometry3<f64>> {
    if a.len() < 3 || a.len() != b.len() {
        return None;
    }
    let n = a.len() as f64;
    let ca = a.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let cb = b.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        h += (p.coords - ca) * (q.coords - cb).transpose();
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    // Collinear points leave a turn about their line free.
    let mut s = svd.singular_values;
    s.as_mut_slice().sort_by(|x, y| y.total_cmp(x));
    if s[1] <= 1e-9 * s[0].max(1e-300) {
        return None;
    }
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let rotation = UnitQuaternion::from_matrix(&r);
    let t = cb - rotation * ca;
    Some(Isometry3::from_parts(Translation3::from(t), rotation))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_alignment_recovers_a_rigid_motion_and_refuses_a_line() {
        let t = Isometry3::from_parts(
            Translation3::new(10.0, -4.0, 60.0),
            UnitQuaternion::from_euler_angles(0.3, -2.0, 1.1),
        );
        let a: Vec<Point3<f64>> = [(0.0, 0.0), (40.0, 0.0), (0.0, 30.0), (25.0, 18.0)]
            .iter()
            .map(|&(x, y)| Point3::new(x, y, 0.0))
            .collect();
        let b: Vec<Point3<f64>> = a.iter().map(|p| t * p).collect();
        let got = align(&a, &b).expect("four points on a plane");
        assert!((got.to_homogeneous() - t.to_homogeneous()).norm() < 1e-9);
        let line: Vec<Point3<f64>> = (0..4)
            .map(|i| Point3::new(f64::from(i), 0.0, 0.0))
            .collect();
        let moved: Vec<Point3<f64>> = line.iter().map(|p| t * p).collect();
        assert!(align(&line, &moved).is_none());
        assert!(align(&a[..2], &b[..2]).is_none());
    }
}
