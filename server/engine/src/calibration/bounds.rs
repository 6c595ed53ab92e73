//! Search bounds: the paper's Tables 5 and 6, stage 2's defaults, and the default
//! for any other cell: a coarse closed-form estimate of the cell from the data,
//! widened by a margin. Pure.
//!
//! The estimate, in two linear steps:
//! 1. **Tablet and pen from the touches.** The pen tip at touch m is at the touched
//!    page point: x^r_m + H_m·t_p = A·(p_m + Δ_m) + o, linear in the page→base
//!    2×2 block A, the origin o and the pen offset t_p (H_m: the touch pose's hand
//!    rotation block). Least squares over all landmarks (SVD).
//!    The tablet yaw is atan2(A₁₀, A₀₀); |cos| of the tilts come from A's columns.
//! 2. **Camera from the image.** With the capture pose looking straight down, the
//!    landmark's hand-frame x, y is Rz(ψ)·t_i,xy + (xc, yc) with ψ = γc + 180: a 2-D
//!    Procrustes fit between the deprojected points and the tablet points of step 1.
//!
//! Margins: ±30 mm on positions, ±20° on yaws, tilts ±(estimate + 15°) but at
//! least ±30°, pen ±15 mm (±100 mm if every touch has the same yaw, which leaves
//! the pen unidentified by step 1).

use nalgebra::{DMatrix, DVector};

use super::model::{ModelKind, Problem};
use crate::geometry::affine_2d;

/// Table 5: the paper's six-DoF search ranges, in parameter order.
pub const PAPER_HTM: [[f64; 2]; 12] = [
    [-20.0, 20.0],
    [20.0, 50.0],
    [-30.0, 30.0],
    [-30.0, 30.0],
    [-30.0, 30.0],
    [-20.0, 20.0],
    [-40.0, -10.0],
    [-30.0, 30.0],
    [-30.0, 30.0],
    [-30.0, 30.0],
    [100.0, 200.0],
    [0.0, 100.0],
];

/// Table 6 (corrected): the paper's DH search ranges, in parameter order.
pub const PAPER_DH: [[f64; 2]; 12] = [
    [-30.0, 30.0],
    [20.0, 100.0],
    [-30.0, 30.0],
    [-30.0, 30.0],
    [-30.0, 30.0],
    [0.0, 90.0],
    [80.0, 200.0],
    [-45.0, 45.0],
    [-30.0, 30.0],
    [-30.0, 30.0],
    [-20.0, 20.0],
    [-40.0, -10.0],
];

/// Stage 2's bounds (not printed in the paper; `docs/model.md`): X, Y ±5 mm, θ ±10°,
/// scales 0.8–1.2, for A1 then A2.
pub const STAGE2: [[f64; 2]; 10] = [
    [-5.0, 5.0],
    [-5.0, 5.0],
    [-10.0, 10.0],
    [0.8, 1.2],
    [0.8, 1.2],
    [-5.0, 5.0],
    [-5.0, 5.0],
    [-10.0, 10.0],
    [0.8, 1.2],
    [0.8, 1.2],
];

/// The paper's bounds for a model.
pub fn paper(kind: ModelKind) -> Vec<[f64; 2]> {
    match kind {
        ModelKind::Htm => PAPER_HTM.to_vec(),
        ModelKind::Dh => PAPER_DH.to_vec(),
        ModelKind::HtmDepth => with_depth_scale(PAPER_HTM.to_vec()),
    }
}

/// The depth scale's range for [`ModelKind::HtmDepth`]: ±10 % (the SR300's
/// depth is typically off by a few percent).
pub const DEPTH_SCALE: [f64; 2] = [0.9, 1.1];

fn with_depth_scale(mut b: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    b.push(DEPTH_SCALE);
    b
}

/// A coarse closed-form estimate of the cell (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoarseCell {
    /// Page→base block of the tablet rotation.
    pub tablet: [[f64; 2]; 2],
    /// Page origin in the base frame, mm.
    pub tablet_origin: [f64; 2],
    /// Tablet yaw, degrees.
    pub tablet_yaw: f64,
    /// |tilt| estimates about the page's x and y axes, degrees.
    pub tablet_tilt: [f64; 2],
    /// Pen tip (xp, yp), mm.
    pub pen: [f64; 2],
    /// False when the touches do not determine the pen (all at one yaw).
    pub pen_identified: bool,
    /// Camera yaw ψ in the hand frame (γc + 180 for the six-DoF model), degrees.
    pub camera_yaw: f64,
    /// Camera (xc, yc) in the hand frame, mm.
    pub camera_xy: [f64; 2],
}

impl CoarseCell {
    /// A page point's base position as the coarse tablet maps it, mm.
    pub fn page_to_base(&self, p: [f64; 2]) -> [f64; 2] {
        affine_2d(&self.tablet, &self.tablet_origin, p)
    }
}

/// Why the coarse estimate (and so the data-derived bounds) cannot be had,
/// naming the dataset's fields to look at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Degenerate {
    /// Fewer landmarks than the estimate's unknowns allow.
    #[error("{0} landmarks, and the estimate needs at least 4 (`landmarks`)")]
    TooFewLandmarks(usize),
    /// The touches' linear system has no finite solution.
    #[error(
        "the touches give no finite tablet and pen estimate (`landmarks[].touch.hand`, \
         `landmarks[].touch.delta`, `landmarks[].page`): non-finite or all at one place"
    )]
    Touches,
    /// The capture pose's rotation has no invertible x–y part.
    #[error(
        "the capture pose's rotation (`capture_pose` rx, ry, rz) turns the hand's x–y plane \
         edge-on to the base's"
    )]
    CapturePose,
    /// The camera points give no finite camera position.
    #[error(
        "the camera's sightings give no finite camera position (`landmarks[].image`, \
         `landmarks[].depth_mm`, `intrinsics`)"
    )]
    Sightings,
}

/// The smallest |det| of the capture pose's rotation's x–y block the coarse
/// estimate accepts: the hand's z within about 87° of the base's.
const MIN_CAPTURE_DET: f64 = 0.05;

/// The coarse estimate, or `None` with fewer than 4 landmarks or degenerate
/// data ([`coarse_estimate`] says which).
pub fn coarse_cell(problem: &Problem) -> Option<CoarseCell> {
    coarse_estimate(problem).ok()
}

/// The coarse estimate, or why the data do not allow one.
///
/// # Errors
/// [`Degenerate`], naming the fields to look at.
pub fn coarse_estimate(problem: &Problem) -> Result<CoarseCell, Degenerate> {
    let obs = &problem.observations;
    let m = obs.len();
    if m < 4 {
        return Err(Degenerate::TooFewLandmarks(m));
    }
    let mut a = DMatrix::<f64>::zeros(2 * m, 8);
    let mut b = DVector::<f64>::zeros(2 * m);
    for (i, o) in obs.iter().enumerate() {
        let q = [o.page_mm[0] + o.delta_mm[0], o.page_mm[1] + o.delta_mm[1]];
        let h = &o.hand_rotation;
        let (rx, ry) = (2 * i, 2 * i + 1);
        a[(rx, 0)] = q[0];
        a[(rx, 1)] = q[1];
        a[(rx, 4)] = 1.0;
        a[(rx, 6)] = -h[0][0];
        a[(rx, 7)] = -h[0][1];
        a[(ry, 2)] = q[0];
        a[(ry, 3)] = q[1];
        a[(ry, 5)] = 1.0;
        a[(ry, 6)] = -h[1][0];
        a[(ry, 7)] = -h[1][1];
        b[rx] = o.hand_xy[0];
        b[ry] = o.hand_xy[1];
    }
    let svd = super::bounded::svd(a).ok_or(Degenerate::Touches)?;
    let sv = &svd.singular_values;
    let smax = sv.max();
    let pen_identified = sv.min() > 1e-6 * smax;
    let x = svd
        .solve(&b, 1e-9 * smax)
        .map_err(|_| Degenerate::Touches)?;
    if !x.iter().all(|v| v.is_finite()) {
        return Err(Degenerate::Touches);
    }
    let tablet = [[x[0], x[1]], [x[2], x[3]]];
    let tablet_origin = [x[4], x[5]];
    let tablet_yaw = x[2].atan2(x[0]).to_degrees();
    let tilt = |c: f64| c.clamp(0.0, 1.0).acos().to_degrees();
    let tablet_tilt = [
        tilt(x[1].hypot(x[3])), // column y shrinks with the tilt about x
        tilt(x[0].hypot(x[2])),
    ];
    // Step 2: Procrustes in the hand frame at the capture pose.
    let cap = &problem.capture;
    let s = nalgebra::Matrix2::new(
        cap.rotation[0][0],
        cap.rotation[0][1],
        cap.rotation[1][0],
        cap.rotation[1][1],
    );
    // The x–y block of a rotation has |det| = |cos| of the angle between
    // the hand's z and the base's: near 0 the hand looks sideways (87° and
    // more here) and its inverse blows the camera's estimate up to 1e17 mm.
    if s.determinant().abs() < MIN_CAPTURE_DET {
        return Err(Degenerate::CapturePose);
    }
    let s_inv = s.try_inverse().ok_or(Degenerate::CapturePose)?;
    let pts: Vec<([f64; 2], [f64; 2])> = obs
        .iter()
        .map(|o| {
            let b = affine_2d(&tablet, &tablet_origin, o.page_mm);
            let bt = nalgebra::Vector2::new(b[0] - cap.xy[0], b[1] - cap.xy[1]);
            let w = s_inv * bt;
            ([o.camera_point[0], o.camera_point[1]], [w.x, w.y])
        })
        .collect();
    let n = m as f64;
    let mean = |k: usize| {
        let mut c = [0.0; 2];
        for p in &pts {
            let v = if k == 0 { p.0 } else { p.1 };
            c[0] += v[0] / n;
            c[1] += v[1] / n;
        }
        c
    };
    let (tc, wc) = (mean(0), mean(1));
    let (mut dot, mut cross) = (0.0, 0.0);
    for (t, w) in &pts {
        let t = [t[0] - tc[0], t[1] - tc[1]];
        let w = [w[0] - wc[0], w[1] - wc[1]];
        dot += t[0] * w[0] + t[1] * w[1];
        cross += t[0] * w[1] - t[1] * w[0];
    }
    let psi = cross.atan2(dot);
    let (sp, cp) = psi.sin_cos();
    let camera_xy = [
        wc[0] - (cp * tc[0] - sp * tc[1]),
        wc[1] - (sp * tc[0] + cp * tc[1]),
    ];
    if !camera_xy.iter().all(|v| v.is_finite()) {
        return Err(Degenerate::Sightings);
    }
    Ok(CoarseCell {
        tablet,
        tablet_origin,
        tablet_yaw,
        tablet_tilt,
        pen: [x[6], x[7]],
        pen_identified,
        camera_yaw: psi.to_degrees(),
        camera_xy,
    })
}

/// Wraps an angle to (−180, 180].
pub(super) fn wrap(deg: f64) -> f64 {
    let w = deg.rem_euclid(360.0);
    if w > 180.0 { w - 360.0 } else { w }
}

/// Bounds from the data: the coarse estimate widened by the margins of the
/// module doc. `None` when the estimate fails (fewer than 4 landmarks or
/// degenerate geometry: [`data_bounds`] says which); the caller then needs
/// explicit bounds.
pub fn from_data(problem: &Problem, kind: ModelKind) -> Option<Vec<[f64; 2]>> {
    data_bounds(problem, kind).ok()
}

/// [`from_data`], or why the data do not allow it.
///
/// # Errors
/// [`Degenerate`], naming the fields to look at.
pub fn data_bounds(problem: &Problem, kind: ModelKind) -> Result<Vec<[f64; 2]>, Degenerate> {
    let c = coarse_estimate(problem)?;
    let around = |v: f64, r: f64| [v - r, v + r];
    let pen_r = if c.pen_identified { 15.0 } else { 100.0 };
    let tilt = |t: f64| {
        let r = (t + 15.0).clamp(30.0, 80.0);
        [-r, r]
    };
    let gc = wrap(c.camera_yaw - 180.0);
    Ok(match kind {
        ModelKind::HtmDepth => with_depth_scale(data_bounds(problem, ModelKind::Htm)?),
        ModelKind::Htm => vec![
            around(c.camera_xy[0], 30.0),
            around(c.camera_xy[1], 30.0),
            [-30.0, 30.0],
            [-30.0, 30.0],
            around(gc, 20.0),
            around(c.pen[0], pen_r),
            around(c.pen[1], pen_r),
            tilt(c.tablet_tilt[0]),
            tilt(c.tablet_tilt[1]),
            around(c.tablet_yaw, 20.0),
            around(c.tablet_origin[0], 30.0),
            around(c.tablet_origin[1], 30.0),
        ],
        ModelKind::Dh => {
            // The DH model pins the camera to the hand's x axis and the tablet
            // origin to the base's x axis and makes up with large tilts (the
            // paper's α_t = 35°), so its ranges are wide and centred on the yaws.
            let reach = c.camera_xy[0].hypot(c.camera_xy[1]);
            let origin = c.tablet_origin[0].hypot(c.tablet_origin[1]);
            let dh_yaw = -c.tablet_yaw;
            vec![
                around(gc, 30.0),
                [0.0, reach + 100.0],
                [-45.0, 45.0],
                [-45.0, 45.0],
                [-30.0, 30.0],
                [dh_yaw - 45.0, dh_yaw + 90.0],
                [(origin - 150.0).max(0.0), origin + 150.0],
                [-60.0, 60.0],
                [-45.0, 45.0],
                [-30.0, 30.0],
                around(c.pen[0], pen_r),
                around(c.pen[1], pen_r),
            ]
        }
    })
}

/// Starting points for the optimiser from the coarse estimate (six-DoF only):
/// the estimated cell with zero camera tilts and both relative signs of the
/// tablet tilts (α_t, β_t and their negatives are one and the same cell). Empty
/// for the other models or when the estimate fails; DH's parameters do not map
/// one by one from the estimate, and its start is a small fit of its own
/// (`calibration::dh_start`).
pub fn initial_guesses(problem: &Problem, kind: ModelKind) -> Vec<Vec<f64>> {
    let (ModelKind::Htm, Some(c)) = (kind, coarse_cell(problem)) else {
        return Vec::new();
    };
    let gc = wrap(c.camera_yaw - 180.0);
    [1.0, -1.0]
        .iter()
        .map(|sign| {
            vec![
                c.camera_xy[0],
                c.camera_xy[1],
                0.0,
                0.0,
                gc,
                c.pen[0],
                c.pen[1],
                c.tablet_tilt[0],
                sign * c.tablet_tilt[1],
                c.tablet_yaw,
                c.tablet_origin[0],
                c.tablet_origin[1],
            ]
        })
        .collect()
}
