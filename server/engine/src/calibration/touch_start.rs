//! The 3-D fit's start from the touches alone, for a dataset whose touches
//! aim at no landmark (the robot's automatic touches): no planar fit is
//! needed to begin.
//!
//! - [`pen_and_screen`]: the pen tip in the hand and the screen's pose in the
//!   base from one linear least-squares solve over every touch. A touch at
//!   hand pose (R, h) with contact (X, Y) mm on the page says
//!   R·t + h = o + X·e₁ + Y·e₂, linear in the pen tip t, the page origin o
//!   and the page's axes e₁, e₂ (twelve unknowns, three equations a touch);
//!   the axes are then made orthonormal.
//! - [`camera_in_hand`]: given that screen, the camera in the hand from the
//!   captures (every seen landmark's camera point against where the screen
//!   puts its page point, in the hand frame; one rigid alignment, Kabsch).
//!
//! Pure: values in, values out.

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};

use super::bounded;
use crate::dataset::v2::DatasetV2;

/// Singular values below this fraction of the largest are a direction the
/// touches do not fix (all hand orientations about one axis leave the pen's
/// length along it and the screen's height trading off); the solve takes the
/// smallest-norm answer there and the 3-D fit's gauge rule pins it.
const RANK_TOLERANCE: f64 = 1e-9;

/// The pen tip in the hand frame (mm) and the page's frame in the base
/// (origin at the page's top-left, x right, y down, z into the screen) from
/// `ds`'s touches alone.
///
/// # Errors
/// A sentence when there are fewer than four touches, the contacts lie on a
/// line, or the solve is not finite.
pub fn pen_and_screen(ds: &DatasetV2) -> Result<(Vector3<f64>, Isometry3<f64>), String> {
    let n = ds.touches.len();
    if n < 4 {
        return Err(format!(
            "{n} touches are too few to place the pen and the screen (at least 4, at hand yaws far apart)"
        ));
    }
    let k = ds.screen.mm_per_css_px();
    let mut a = DMatrix::<f64>::zeros(3 * n, 12);
    let mut b = DVector::<f64>::zeros(3 * n);
    for (i, t) in ds.touches.iter().enumerate() {
        let hand = t.hand.to_isometry();
        let r = hand.rotation.to_rotation_matrix();
        let (x, y) = (k * t.contact.x, k * t.contact.y);
        for row in 0..3 {
            let at = 3 * i + row;
            for col in 0..3 {
                a[(at, col)] = r[(row, col)];
            }
            a[(at, 3 + row)] = -1.0;
            a[(at, 6 + row)] = -x;
            a[(at, 9 + row)] = -y;
            b[at] = -hand.translation.vector[row];
        }
    }
    let svd = bounded::svd(a).ok_or("the touches' numbers are not finite")?;
    let largest = svd.singular_values.max();
    let u = svd
        .solve(&b, RANK_TOLERANCE * largest)
        .map_err(|e| format!("the touches' solve failed: {e}"))?;
    if !u.iter().all(|v| v.is_finite()) {
        return Err("the touches' solve is not finite".into());
    }
    let pen = Vector3::new(u[0], u[1], u[2]);
    let origin = Vector3::new(u[3], u[4], u[5]);
    let (e1, e2) = (
        Vector3::new(u[6], u[7], u[8]),
        Vector3::new(u[9], u[10], u[11]),
    );
    let x_axis = e1
        .try_normalize(1e-6)
        .ok_or("the contacts do not spread across the page (they lie on a line)")?;
    let y_axis = (e2 - e2.dot(&x_axis) * x_axis)
        .try_normalize(1e-6)
        .ok_or("the contacts do not spread across the page (they lie on a line)")?;
    let z_axis = x_axis.cross(&y_axis);
    let rotation =
        Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_axis, y_axis, z_axis]));
    let screen = Isometry3::from_parts(
        Translation3::from(origin),
        UnitQuaternion::from_rotation_matrix(&rotation),
    );
    Ok((pen, screen))
}

/// The camera in the hand (hand→camera) from `ds`'s captures, given the
/// page's frame `screen` in the base.
///
/// # Errors
/// A sentence when the captures see fewer than three landmarks in all, or
/// only collinear ones.
pub fn camera_in_hand(ds: &DatasetV2, screen: &Isometry3<f64>) -> Result<Isometry3<f64>, String> {
    let k = ds.screen.mm_per_css_px();
    let mut camera: Vec<Point3<f64>> = Vec::new();
    let mut hand: Vec<Point3<f64>> = Vec::new();
    for c in &ds.captures {
        let page_to_hand = c.hand.to_isometry().inverse() * screen;
        for l in &c.landmarks {
            camera.push(ds.intrinsics.deproject(l.image.u, l.image.v, l.depth_mm));
            hand.push(page_to_hand * Point3::new(k * l.page.x, k * l.page.y, 0.0));
        }
    }
    align(&camera, &hand).ok_or_else(|| {
        format!(
            "the captures see {} landmarks, not three apart from one line: the camera cannot be placed in the hand",
            camera.len()
        )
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
    if !h.iter().all(|v| v.is_finite()) {
        return None;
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
