//! The expected touching error over the calibrated area: the held-out errors
//! of [`super::holdout`] corrected for leverage. Pure.
//!
//! Why a correction: a held-out landmark is predicted by a fit that has not
//! seen it, so its error includes the fit's prediction error *at that
//! landmark*. On the paper's 3×3 grid eight of nine landmarks are on the hull:
//! holding one out makes the refit extrapolate there, and the raw leave-one-out
//! mean overstates the error a user meets inside the area (measured ≈ 1.2× on
//! simulated cells); on a 4×4 grid it is closer to the truth.
//!
//! The correction, for the locally linearised fit (the sandwich of
//! [`super::uncertainty`], which already carries the IRLS weights of the
//! sum-of-distances objective: A = Σ √(π/2)/(2σ) JᵢᵀJᵢ): a held-out landmark m
//! has E|e₍ₘ₎|² = 2σ² + tr(gₘ Σ₍₋F₎ gₘᵀ), with gₘ the 2 × P Jacobian of its
//! prediction error, Σ₍₋F₎ the parameter covariance of the fit without m's fold
//! F (A and B with F's terms removed, linearised at the full optimum: no refit)
//! and σ the per-axis noise of a hand residual. A fresh point x touched at a
//! recorded hand orientation has 2σ² + tr(g_x Σ g_xᵀ) under the full fit. Each
//! held-out error is rescaled by √(T̄ / Tₘ), T̄ the mean of the latter over the
//! area and the recorded orientations and Tₘ the former, which keeps the
//! empirical part (the errors themselves: model misfit shows up in them) and
//! replaces only the leverage. [`Leverage`] reports the two leverages
//! h = tr(g Σ gᵀ) / (2σ²) as well, and the model-only prediction √(π/4 · T̄).
//!
//! Stage 1 + 2: the same with Tₘ = 2σ₂² + tr(g₁ Σ₁ g₁ᵀ) + tr(g₂ Σ₂ g₂ᵀ), g₁
//! and g₂ the derivatives of the stage-1+2 prediction error by the stage-1 and
//! stage-2 parameters and Σ₂ stage 2's covariance with stage 1 held fixed. The
//! two terms are added as if independent; stage 2 partly absorbs stage 1's
//! error, so that sum errs on the large side for both Tₘ and T̄.
//!
//! "The area" comes in two versions ([`AreaKind`]):
//! - `Cells`: the landmarks' bounding box widened by half the typical spacing
//!   on each side, the cells a grid's landmarks are the centres of. It is
//!   the server's `sim::synth::layout_area` definition (the same function), where the
//!   simulated fresh landmarks of the acceptance test are drawn.
//! - `Hull`: the landmarks' convex hull on the page, the area
//!   [`crate::usage::TargetMap::target`] accepts without extrapolation (it
//!   takes the hull of the landmarks' x^bi in the base frame, the same points
//!   seen through the fit, with 1 mm tolerance).
//!
//! `Cells` reaches past the hull, so its figure is the larger of the two; the
//! target endpoint's area is the hull.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::holdout::{HoldOut, MeanError};
use super::map;
use super::uncertainty::Sandwich;
use crate::area::Area;
use crate::calibration::fit::Calibration;
use crate::calibration::model::{Model, Problem};
use crate::calibration::stage2::{Affine, Stage2Problem};
use crate::numeric::jacobian;

/// Which page region the expected error is averaged over (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AreaKind {
    /// The landmarks' bounding box widened by half the typical spacing.
    Cells,
    /// The landmarks' convex hull.
    Hull,
}

/// Sample points per side of the area's bounding box.
const AREA_GRID: usize = 15;

/// The box ([x0, x1], [y0, y1]) a layout's points sample, in their units: the
/// bounding box widened on each side by half the typical spacing
/// (span / (√M − 1) / 2), i.e. the cells a grid's points are the centres of.
pub fn cells_box(points: &[[f64; 2]]) -> ([f64; 2], [f64; 2]) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in points {
        (x0, x1) = (x0.min(p[0]), x1.max(p[0]));
        (y0, y1) = (y0.min(p[1]), y1.max(p[1]));
    }
    let per_side = ((points.len() as f64).sqrt() - 1.0).max(1.0);
    let (mx, my) = ((x1 - x0) / per_side / 2.0, (y1 - y0) / per_side / 2.0);
    ([x0 - mx, x1 + mx], [y0 - my, y1 + my])
}

/// Page points (mm) sampling the area: a grid over its bounding box, the
/// points inside it.
pub fn area_points(problem: &Problem, kind: AreaKind) -> Vec<[f64; 2]> {
    let pts: Vec<[f64; 2]> = problem.observations.iter().map(|o| o.page_mm).collect();
    let hull = Area::hull_of(&pts);
    let ([x0, x1], [y0, y1]) = match kind {
        AreaKind::Cells => cells_box(&pts),
        AreaKind::Hull => {
            // The hull's own bounding box.
            let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            for p in &hull.hull {
                (x0, x1) = (x0.min(p[0]), x1.max(p[0]));
                (y0, y1) = (y0.min(p[1]), y1.max(p[1]));
            }
            ([x0, x1], [y0, y1])
        }
    };
    let n = AREA_GRID;
    let mut out = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            let p = [
                x0 + (x1 - x0) * (i as f64 + 0.5) / n as f64,
                y0 + (y1 - y0) * (j as f64 + 0.5) / n as f64,
            ];
            if kind == AreaKind::Cells || hull.outside_by(p) <= 1e-9 {
                out.push(p);
            }
        }
    }
    out
}

/// One landmark's leverage and corrected errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorrectedLandmark {
    /// Landmark id.
    pub id: u32,
    /// Stage 1: its leverage under the fit without its fold, h₍ₘ₎.
    pub leverage1: f64,
    /// Stage 1: the factor √(T̄ / Tₘ) its held-out error is scaled by.
    pub factor1: f64,
    /// Stage 1: the corrected error, mm.
    pub stage1_mm: f64,
    /// Stage 1 + 2: the factor, when stage 2 ran.
    pub factor2: Option<f64>,
    /// Stage 1 + 2: the corrected error, mm.
    pub stage2_mm: Option<f64>,
}

/// The mean leverage of a fresh touch over the area and the model-only
/// prediction of the error there.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Leverage {
    /// Mean h(x) = tr(g_x Σ g_xᵀ) / (2σ²) over the area and the recorded hand
    /// orientations, stage 1.
    pub area1: f64,
    /// Mean h₍ₘ₎ over the held-out landmarks, stage 1.
    pub held_out1: f64,
    /// Stage 1 noise σ per axis of a hand residual, mm.
    pub sigma1_mm: f64,
    /// √(π/4 · T̄), stage 1: the error the sandwich alone predicts, mm.
    pub predicted1_mm: f64,
    /// Stage 1 + 2: √(π/4 · T̄), mm.
    pub predicted2_mm: Option<f64>,
}

/// The expected touching error over one version of the area.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AreaError {
    /// Which area.
    pub area: AreaKind,
    /// Number of page points sampled (a grid over the area's bounding box).
    pub samples: usize,
    /// Per held-out landmark, dataset order.
    pub landmarks: Vec<CorrectedLandmark>,
    /// Stage 1: the corrected mean (mm, px, its SE, the largest).
    pub stage1: MeanError,
    /// Stage 1 + 2, when stage 2 ran.
    pub stage2: Option<MeanError>,
    /// The leverages behind the factors.
    pub leverage: Leverage,
}

/// The expected error over both versions of the area.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Expected {
    /// Over [`AreaKind::Cells`].
    pub cells: AreaError,
    /// Over [`AreaKind::Hull`].
    pub hull: AreaError,
    /// Wall-clock time of the correction (no refits), seconds.
    pub seconds: f64,
}

/// tr(G Σ Gᵀ) for a 2 × P Jacobian given as P columns of 2-vectors.
fn spread(g: &[[f64; 2]], cov: &DMatrix<f64>) -> f64 {
    let p = g.len();
    let mut v = 0.0;
    for i in 0..p {
        for j in 0..p {
            v += cov[(i, j)] * (g[i][0] * g[j][0] + g[i][1] * g[j][1]);
        }
    }
    v.max(0.0)
}

/// Stage-1+2 hand targets of camera points `t` at hand rotations `rot` for
/// stage-1 parameters `theta` and stage-2 parameters `q` (centres as the fit
/// derives them from the centre landmark), minus the constant `hand`.
fn stage2_targets(
    problem: &Problem,
    model: &Model,
    theta: &[f64],
    q: &[f64],
    points: &[([f64; 3], [[f64; 2]; 2])],
) -> Vec<[f64; 2]> {
    let k = model.kinematics(&problem.capture, theta);
    let sp = Stage2Problem::new(problem, model, theta);
    let a1 = Affine::from_slice(&q[0..5]);
    let a2 = Affine::from_slice(&q[5..10]);
    let (c1, c2) = (sp.centre1(), sp.centre2(&a1));
    points
        .iter()
        .map(|(t, r)| {
            let a = a1.apply(c1, k.camera_to_base(*t));
            let pen = k.pen_offset(r);
            a2.apply(c2, [a[0] - pen[0], a[1] - pen[1]])
        })
        .collect()
}

/// Jacobian rows (per point: P 2-vectors) of `f` at `x` by central differences.
fn point_jacobians<F: Fn(&[f64]) -> Vec<[f64; 2]>>(f: &F, x: &[f64]) -> Vec<Vec<[f64; 2]>> {
    jacobian(&|p: &[f64], out: &mut Vec<[f64; 2]>| *out = f(p), x)
}

/// The folds of `hold_out` as landmark index lists.
fn folds(hold_out: &HoldOut) -> Vec<Vec<usize>> {
    let n = hold_out.folds;
    let mut f = vec![Vec::new(); n];
    for (i, l) in hold_out.landmarks.iter().enumerate() {
        f[l.fold].push(i);
    }
    f
}

/// The leverage-corrected held-out errors of `full` (the fit on all of
/// `problem`) over both versions of the area. `hold_out` is the raw estimate
/// for the same fit.
pub fn expected(problem: &Problem, full: &Calibration, hold_out: &HoldOut) -> Expected {
    let started = std::time::Instant::now();
    let model = full.settings.model;
    let theta = &full.stage1.vector;
    let res1 = |p: &[f64], out: &mut Vec<[f64; 2]>| problem.pair_residuals(&model, p, out);
    let sw1 = Sandwich::new(&res1, theta, &full.stage1.bounds);
    let folds = folds(hold_out);
    let cov1_full = sw1.covariance_without(&[]);
    let cov1_fold: Vec<DMatrix<f64>> = folds.iter().map(|f| sw1.covariance_without(f)).collect();
    // Stage 2: its own sandwich (stage 1 fixed) and the stage-1+2 prediction's
    // derivatives by the stage-1 parameters.
    let s2 = full.stage2.as_ref().map(|s2| {
        let q: Vec<f64> = s2.parameters.iter().map(|p| p.value).collect();
        let sp = Stage2Problem::new(problem, &model, theta);
        let res2 = |q: &[f64], out: &mut Vec<[f64; 2]>| sp.pair_residuals(q, out);
        let sw2 = Sandwich::new(&res2, &q, &full.settings.stage2_bounds);
        let by_theta = |th: &[f64], out: &mut Vec<[f64; 2]>| {
            Stage2Problem::new(problem, &model, th).pair_residuals(&q, out)
        };
        let g1 = jacobian(&by_theta, theta);
        let cov2_fold: Vec<DMatrix<f64>> =
            folds.iter().map(|f| sw2.covariance_without(f)).collect();
        let cov2_full = sw2.covariance_without(&[]);
        (q, sw2, g1, cov2_fold, cov2_full)
    });
    let noise1 = 2.0 * sw1.sigma[1].powi(2);
    let noise2 = s2.as_ref().map(|s| 2.0 * s.1.sigma[1].powi(2));
    // Tₘ per held-out landmark.
    let t_held: Vec<(f64, Option<f64>)> = hold_out
        .landmarks
        .iter()
        .enumerate()
        .map(|(m, l)| {
            let t1 = noise1 + spread(&sw1.jacobian[2 * m + 1], &cov1_fold[l.fold]);
            let t2 = s2.as_ref().map(|(_, sw2, g1, cov2_fold, _)| {
                noise2.unwrap_or(0.0)
                    + spread(&g1[2 * m + 1], &cov1_fold[l.fold])
                    + spread(&sw2.jacobian[2 * m + 1], &cov2_fold[l.fold])
            });
            (t1, t2)
        })
        .collect();
    let area = |kind: AreaKind| -> AreaError {
        let pages = area_points(problem, kind);
        let points: Vec<([f64; 3], [[f64; 2]; 2])> = match map::page_to_camera(problem) {
            Some(c) => pages
                .iter()
                .flat_map(|p| {
                    let t = [0, 1, 2].map(|k| c[(k, 0)] * p[0] + c[(k, 1)] * p[1] + c[(k, 2)]);
                    problem
                        .observations
                        .iter()
                        .map(move |o| (t, o.hand_rotation))
                })
                .collect(),
            None => Vec::new(),
        };
        let n = points.len().max(1) as f64;
        let f1 = |th: &[f64]| {
            let k = model.kinematics(&problem.capture, th);
            points
                .iter()
                .map(|(t, r)| {
                    let h = k.hand_target(*t, r);
                    // The touch compensation's θ-dependence (the DH quirk's shift).
                    [h[0] + k.touch_shift[0], h[1] + k.touch_shift[1]]
                })
                .collect::<Vec<_>>()
        };
        let g = point_jacobians(&f1, theta);
        let v1 = g.iter().map(|g| spread(g, &cov1_full)).sum::<f64>() / n;
        let t1_area = noise1 + v1;
        let t2_area = s2.as_ref().map(|(q, _, _, _, cov2_full)| {
            let by_theta = |th: &[f64]| stage2_targets(problem, &model, th, q, &points);
            let by_q = |qq: &[f64]| stage2_targets(problem, &model, theta, qq, &points);
            let (ga, gb) = (point_jacobians(&by_theta, theta), point_jacobians(&by_q, q));
            let v = ga
                .iter()
                .zip(&gb)
                .map(|(a, b)| spread(a, &cov1_full) + spread(b, cov2_full))
                .sum::<f64>()
                / n;
            noise2.unwrap_or(0.0) + v
        });
        let landmarks: Vec<CorrectedLandmark> = hold_out
            .landmarks
            .iter()
            .zip(&t_held)
            .map(|(l, (t1, t2))| {
                let factor1 = (t1_area / t1).sqrt();
                let factor2 = t2.zip(t2_area).map(|(t2, ta)| (ta / t2).sqrt());
                CorrectedLandmark {
                    id: l.id,
                    leverage1: (t1 - noise1) / noise1,
                    factor1,
                    stage1_mm: factor1 * l.stage1_mm,
                    factor2,
                    stage2_mm: l.stage2_mm.zip(factor2).map(|(e, f)| e * f),
                }
            })
            .collect();
        let k = problem.mm_per_css_px;
        let e1: Vec<f64> = landmarks.iter().map(|l| l.stage1_mm).collect();
        let e2: Option<Vec<f64>> = landmarks.iter().map(|l| l.stage2_mm).collect();
        let quarter_pi = std::f64::consts::FRAC_PI_4;
        AreaError {
            area: kind,
            samples: pages.len(),
            stage1: MeanError::of(&e1, k),
            stage2: e2.map(|e| MeanError::of(&e, k)),
            leverage: Leverage {
                area1: v1 / noise1,
                held_out1: landmarks.iter().map(|l| l.leverage1).sum::<f64>()
                    / landmarks.len().max(1) as f64,
                sigma1_mm: sw1.sigma[1],
                predicted1_mm: (quarter_pi * t1_area).sqrt(),
                predicted2_mm: t2_area.map(|t| (quarter_pi * t).sqrt()),
            },
            landmarks,
        }
    };
    let cells = area(AreaKind::Cells);
    let hull = area(AreaKind::Hull);
    Expected {
        cells,
        hull,
        seconds: started.elapsed().as_secs_f64(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_box_of_a_grid_is_its_cells() {
        let mut pts = Vec::new();
        for i in 0..3 {
            for j in 0..3 {
                pts.push([100.0 * i as f64, 50.0 * j as f64]);
            }
        }
        assert_eq!(cells_box(&pts), ([-50.0, 250.0], [-25.0, 125.0]));
    }
}
