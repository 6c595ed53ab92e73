//! Pen re-calibration after a tool change: keep the camera, the tablet and
//! stage 2 of an earlier calibration and fit only the new tool's (x_p, y_p)
//! from a few touches at different hand yaws.
//!
//! Touch m aims at a known base point L_m (a landmark of the calibration or a
//! page point, through the calibration's tablet model); with the hand
//! rotation block B_m, the compensated hand position r_m (Eq. 20) and stage 2's
//! A2(q) = M·q + t, the model says r_m = A2(L_m − B_m·p), that is
//! (M·B_m)·p = M·L_m + t − r_m: linear least squares in p (2 unknowns, 2
//! equations per touch). One touch determines p; touches at different yaws
//! make a common error of the targets (a slightly moved tablet, a camera
//! error) average out instead of landing in p, and leave residuals that say
//! how well the touches agree. Pure.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use super::map::{Stages, TargetMap, TouchErrors};
use crate::calibration::fit::rotation_block;
use crate::geometry::DensoPose;

/// Touches must span at least this range of hand yaws, degrees.
pub const MIN_YAW_SPREAD_DEG: f64 = 30.0;

/// What a touch aimed at.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TouchTarget {
    /// A landmark of the calibration, by id (its base position as the camera
    /// saw it at calibration time).
    Landmark(u32),
    /// A page point, CSS px (through the calibration's tablet model).
    Page {
        /// x, CSS px.
        x: f64,
        /// y, CSS px.
        y: f64,
    },
}

/// One touch: where it aimed, the hand pose read from the controller at
/// contact, and the tablet's offset of the contact from the target.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PenTouch {
    /// What was aimed at.
    pub target: TouchTarget,
    /// The hand (flange) pose at contact.
    pub hand: DensoPose,
    /// Contact minus target, CSS px, as the tablet reported it.
    pub delta_css: [f64; 2],
}

/// Why the pen cannot be re-fitted from these touches.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PenError {
    /// Fewer than two touches.
    #[error("{0} touch(es) are too few: give at least 2, at different hand yaws")]
    TooFewTouches(usize),
    /// The touches' yaws are (nearly) equal.
    #[error(
        "the touches' hand yaws span only {spread_deg:.1}° (need at least {MIN_YAW_SPREAD_DEG}°): \
         touch at clearly different yaws, e.g. 90°, 0° and −90°"
    )]
    SameYaw {
        /// The yaw range spanned, degrees.
        spread_deg: f64,
    },
    /// A touch names a landmark the calibration does not have.
    #[error("touch {index}: the calibration has no landmark {id}")]
    UnknownLandmark {
        /// Touch index.
        index: usize,
        /// The id.
        id: u32,
    },
    /// A number is NaN or infinite.
    #[error("touch {index}: {what} must be finite")]
    NotFinite {
        /// Touch index.
        index: usize,
        /// The field.
        what: &'static str,
    },
}

/// The result of a pen re-calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PenFit {
    /// The new pen tip (x_p, y_p) in the hand frame, mm.
    pub pen: [f64; 2],
    /// The earlier calibration's pen, mm.
    pub previous_pen: [f64; 2],
    /// Standard errors of x_p, y_p from the residuals, mm (2n − 2 degrees of
    /// freedom: rough with two touches).
    pub standard_error: [f64; 2],
    /// Per-touch touching error with the new pen, mm (the stages the map uses).
    pub residuals_mm: Vec<f64>,
    /// Mean of `residuals_mm`.
    pub mean_mm: f64,
    /// The range of hand yaws spanned, degrees.
    pub yaw_spread_deg: f64,
}

/// The yaw a rotation block turns the hand's x axis to, degrees.
fn block_yaw(b: &[[f64; 2]; 2]) -> f64 {
    b[1][0].atan2(b[0][0]).to_degrees()
}

/// The smallest arc (degrees) containing every angle.
pub(crate) fn yaw_spread(yaws: &[f64]) -> f64 {
    if yaws.len() < 2 {
        return 0.0;
    }
    let mut a: Vec<f64> = yaws.iter().map(|y| y.rem_euclid(360.0)).collect();
    a.sort_by(f64::total_cmp);
    // The largest gap between neighbours (cyclically) is what the arc leaves out.
    let mut gap = a[0] + 360.0 - a[a.len() - 1];
    for w in a.windows(2) {
        gap = gap.max(w[1] - w[0]);
    }
    360.0 - gap
}

/// The base point a touch aimed at, through the tablet model (the frame the
/// mapping aims the tip in: the fit aligns x^bi, or A1(x^bi), to it).
pub(crate) fn aimed_xy(
    map: &TargetMap,
    target: &TouchTarget,
    index: usize,
) -> Result<[f64; 2], PenError> {
    match *target {
        TouchTarget::Landmark(id) => {
            // The tablet model's position of the landmark, not the camera's
            // sighting of it: the model is fitted over every landmark, so it
            // carries less of one image's noise, and the fit aligned the
            // camera (A1(x^bi) with stage 2) to it.
            let l = map
                .landmark(id)
                .ok_or(PenError::UnknownLandmark { index, id })?;
            Ok(l.tablet_xy)
        }
        TouchTarget::Page { x, y } => {
            if !(x.is_finite() && y.is_finite()) {
                return Err(PenError::NotFinite {
                    index,
                    what: "target",
                });
            }
            let k = map.mm_per_css_px;
            Ok(map.kinematics().page_to_base([k * x, k * y]))
        }
    }
}

/// The prepared touch: aimed point, compensated hand, rotation block.
pub(crate) struct Prepared {
    pub aimed: [f64; 2],
    pub hand: [f64; 2],
    pub block: [[f64; 2]; 2],
}

pub(crate) fn prepare(map: &TargetMap, touches: &[PenTouch]) -> Result<Vec<Prepared>, PenError> {
    touches
        .iter()
        .enumerate()
        .map(|(i, t)| {
            if t.hand.to_array().iter().any(|v| !v.is_finite()) {
                return Err(PenError::NotFinite {
                    index: i,
                    what: "hand",
                });
            }
            if t.delta_css.iter().any(|v| !v.is_finite()) {
                return Err(PenError::NotFinite {
                    index: i,
                    what: "delta_css",
                });
            }
            let k = map.mm_per_css_px;
            Ok(Prepared {
                aimed: aimed_xy(map, &t.target, i)?,
                hand: map.kinematics().compensated_hand(
                    [t.hand.x, t.hand.y],
                    [k * t.delta_css[0], k * t.delta_css[1]],
                ),
                block: rotation_block(&t.hand),
            })
        })
        .collect()
}

/// A2 as (M, t) (identity without stage 2).
fn a2_linear(map: &TargetMap, stage2: bool) -> (Matrix2<f64>, Vector2<f64>) {
    match (&map.stage2, stage2) {
        (Some(s), true) => {
            let t = s.a2.apply(s.centre2, [0.0, 0.0]);
            let ex = s.a2.apply(s.centre2, [1.0, 0.0]);
            let ey = s.a2.apply(s.centre2, [0.0, 1.0]);
            (
                Matrix2::new(ex[0] - t[0], ey[0] - t[0], ex[1] - t[1], ey[1] - t[1]),
                Vector2::new(t[0], t[1]),
            )
        }
        _ => (Matrix2::identity(), Vector2::zeros()),
    }
}

/// Fits the new pen to `touches`, keeping everything else of `map`; returns
/// the fit and the map with the new pen (its touch errors are the touches').
///
/// # Errors
/// Fewer than 2 touches, yaws spanning less than [`MIN_YAW_SPREAD_DEG`],
/// unknown landmarks, non-finite numbers.
pub fn refit_pen(map: &TargetMap, touches: &[PenTouch]) -> Result<(PenFit, TargetMap), PenError> {
    if touches.len() < 2 {
        return Err(PenError::TooFewTouches(touches.len()));
    }
    let stage2 = map.uses_stage2(Stages::Calibrated);
    let prep = prepare(map, touches)?;
    let yaws: Vec<f64> = prep.iter().map(|p| block_yaw(&p.block)).collect();
    let spread = yaw_spread(&yaws);
    if spread < MIN_YAW_SPREAD_DEG {
        return Err(PenError::SameYaw { spread_deg: spread });
    }
    let (m, t) = a2_linear(map, stage2);
    let mut ata = Matrix2::zeros();
    let mut atb = Vector2::zeros();
    let rows: Vec<(Matrix2<f64>, Vector2<f64>)> = prep
        .iter()
        .map(|p| {
            let b = Matrix2::new(p.block[0][0], p.block[0][1], p.block[1][0], p.block[1][1]);
            let a = m * b;
            let rhs =
                m * Vector2::new(p.aimed[0], p.aimed[1]) + t - Vector2::new(p.hand[0], p.hand[1]);
            (a, rhs)
        })
        .collect();
    for (a, rhs) in &rows {
        ata += a.transpose() * a;
        atb += a.transpose() * rhs;
    }
    let inv = ata
        .try_inverse()
        .expect("Σ BᵀMᵀMB is positive definite for rotation blocks and a near-identity A2");
    let p = inv * atb;
    let res: Vec<f64> = rows.iter().map(|(a, rhs)| (a * p - rhs).norm()).collect();
    let n = res.len();
    let ssr: f64 = rows
        .iter()
        .map(|(a, rhs)| (a * p - rhs).norm_squared())
        .sum();
    let dof = 2 * n - 2;
    let s2 = ssr / dof as f64;
    let standard_error = [(s2 * inv[(0, 0)]).sqrt(), (s2 * inv[(1, 1)]).sqrt()];
    let mean = res.iter().sum::<f64>() / n as f64;
    let max = res.iter().copied().fold(0.0, f64::max);
    let pen = [p.x, p.y];
    let mut new_map = map.with_pen(pen);
    // Stage-1 figures of the new pen on the same touches (without A2).
    let k1 = new_map.kinematics();
    let r1: Vec<f64> = prep
        .iter()
        .map(|q| {
            let o = k1.pen_offset(&q.block);
            ((q.aimed[0] - o[0] - q.hand[0]).powi(2) + (q.aimed[1] - o[1] - q.hand[1]).powi(2))
                .sqrt()
        })
        .collect();
    new_map.touch_errors = TouchErrors {
        stage1_mean: r1.iter().sum::<f64>() / n as f64,
        stage1_max: r1.iter().copied().fold(0.0, f64::max),
        stage2_mean: stage2.then_some(mean),
        stage2_max: stage2.then_some(max),
    };
    Ok((
        PenFit {
            pen,
            previous_pen: map.pen,
            standard_error,
            residuals_mm: res,
            mean_mm: mean,
            yaw_spread_deg: spread,
        },
        new_map,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_spread_is_the_smallest_covering_arc() {
        assert_eq!(yaw_spread(&[10.0]), 0.0);
        assert!((yaw_spread(&[90.0, -90.0]) - 180.0).abs() < 1e-12);
        assert!((yaw_spread(&[170.0, -170.0]) - 20.0).abs() < 1e-12);
        assert!((yaw_spread(&[90.0, 0.0, -90.0, 45.0]) - 180.0).abs() < 1e-12);
    }
}
