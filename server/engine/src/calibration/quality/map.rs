//! The predicted touching-error map over the tablet area (its picture is the
//! server's `plots::error_map`).
//!
//! For a page point p the camera point t(p) is affine in p (the screen is a
//! plane), so it is fitted to the landmarks' (page, camera point) pairs by
//! least squares. The stage-1 hand target h(θ) = x^bi(t(p)) − x'(H) then has
//! the covariance J Σ_θ Jᵀ (Σ_θ from [`super::uncertainty`], J by central
//! differences), averaged over the recorded touch orientations H. A touch on a
//! fresh point also carries the measurement noise σ_f2 of the hand residuals,
//! so the predicted mean touching error is √(π/4 · (tr JΣJᵀ + 2σ_f2²)) (the mean
//! length of a 2-D Gaussian error with that total variance). Points outside the
//! landmarks' hull are extrapolation: the map shows how fast the error grows
//! there. Stage 1 only (stage 2's corrections are fitted after stage 1 and are
//! not part of Σ_θ). Pure.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::uncertainty::Uncertainty;
use crate::calibration::model::{Model, Problem};

/// The map: a grid of predicted mean touching errors over the page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorMap {
    /// Page x of the grid columns, CSS px.
    pub xs: Vec<f64>,
    /// Page y of the grid rows, CSS px.
    pub ys: Vec<f64>,
    /// Predicted mean touching error, mm, `mm[row][column]`.
    pub mm: Vec<Vec<f64>>,
    /// The landmarks: (id, page x, page y CSS px, predicted mm, held-out mm if known).
    pub landmarks: Vec<MapLandmark>,
    /// The noise floor: √(π/4 · 2σ_f2²), the error with perfectly known parameters.
    pub floor_mm: f64,
    /// Mean of the predicted error over the landmarks, mm.
    pub mean_at_landmarks_mm: f64,
    /// The screen's mm per CSS px (the plot's axes in mm); absent in maps
    /// kept before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mm_per_css_px: Option<f64>,
}

/// A landmark on the map.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MapLandmark {
    /// Landmark id.
    pub id: u32,
    /// Page x, CSS px.
    pub x: f64,
    /// Page y, CSS px.
    pub y: f64,
    /// Predicted mean touching error there, mm.
    pub predicted_mm: f64,
    /// Its held-out error, mm, when known.
    pub held_out_mm: Option<f64>,
}

/// Fits t(p) = C·(p_x, p_y, 1) to the landmarks (None if degenerate).
pub(super) fn page_to_camera(problem: &Problem) -> Option<DMatrix<f64>> {
    let m = problem.len();
    let a = DMatrix::from_fn(m, 3, |i, j| match j {
        0 => problem.observations[i].page_mm[0],
        1 => problem.observations[i].page_mm[1],
        _ => 1.0,
    });
    let svd = crate::calibration::bounded::svd(a)?;
    let mut c = DMatrix::zeros(3, 3);
    for k in 0..3 {
        let b = DVector::from_fn(m, |i, _| problem.observations[i].camera_point[k]);
        let x = svd.solve(&b, 1e-9).ok()?;
        for j in 0..3 {
            c[(k, j)] = x[j];
        }
    }
    Some(c)
}

/// Predicted mean touching error (mm) at page point `p_mm`.
fn predicted_at(
    problem: &Problem,
    model: &Model,
    theta: &[f64],
    u: &Uncertainty,
    c: &DMatrix<f64>,
    p_mm: [f64; 2],
) -> f64 {
    let t = [0, 1, 2].map(|k| c[(k, 0)] * p_mm[0] + c[(k, 1)] * p_mm[1] + c[(k, 2)]);
    let np = theta.len();
    let mut var = 0.0;
    for o in &problem.observations {
        let h = |th: &[f64]| {
            model
                .kinematics(&problem.capture, th)
                .hand_target(t, &o.hand_rotation)
        };
        let mut jac = vec![[0.0; 2]; np];
        for (j, col) in jac.iter_mut().enumerate() {
            let step = 1e-6 * theta[j].abs().max(1.0);
            let mut a = theta.to_vec();
            a[j] += step;
            let hp = h(&a);
            a[j] = theta[j] - step;
            let hm = h(&a);
            *col = [
                (hp[0] - hm[0]) / (2.0 * step),
                (hp[1] - hm[1]) / (2.0 * step),
            ];
        }
        for i in 0..np {
            for j in 0..np {
                let cij = u.covariance[i][j];
                if cij != 0.0 {
                    var += cij * (jac[i][0] * jac[j][0] + jac[i][1] * jac[j][1]);
                }
            }
        }
    }
    var /= problem.len().max(1) as f64;
    (std::f64::consts::FRAC_PI_4 * (var.max(0.0) + 2.0 * u.sigma_f2_mm.powi(2))).sqrt()
}

/// The map on a `columns` × `rows` grid over the landmarks' bounding box
/// widened by 15 % of its size on each side. `held_out` gives each landmark's
/// held-out error (in dataset order) when known. `None` when the landmarks do
/// not span a plane.
pub fn error_map(
    problem: &Problem,
    model: &Model,
    theta: &[f64],
    u: &Uncertainty,
    held_out: Option<&[f64]>,
    (columns, rows): (usize, usize),
) -> Option<ErrorMap> {
    let c = page_to_camera(problem)?;
    let k = problem.mm_per_css_px;
    let xs_mm = problem.observations.iter().map(|o| o.page_mm[0]);
    let ys_mm = problem.observations.iter().map(|o| o.page_mm[1]);
    let (x0, x1) = (
        xs_mm.clone().fold(f64::MAX, f64::min),
        xs_mm.fold(f64::MIN, f64::max),
    );
    let (y0, y1) = (
        ys_mm.clone().fold(f64::MAX, f64::min),
        ys_mm.fold(f64::MIN, f64::max),
    );
    let (mx, my) = (0.15 * (x1 - x0).max(1.0), 0.15 * (y1 - y0).max(1.0));
    let lin = |a: f64, b: f64, n: usize| -> Vec<f64> {
        let n = n.max(2);
        (0..n)
            .map(|i| a + (b - a) * i as f64 / (n - 1) as f64)
            .collect()
    };
    let gx = lin(x0 - mx, x1 + mx, columns);
    let gy = lin(y0 - my, y1 + my, rows);
    let mm: Vec<Vec<f64>> = gy
        .iter()
        .map(|&y| {
            gx.iter()
                .map(|&x| predicted_at(problem, model, theta, u, &c, [x, y]))
                .collect()
        })
        .collect();
    let landmarks: Vec<MapLandmark> = problem
        .observations
        .iter()
        .enumerate()
        .map(|(i, o)| MapLandmark {
            id: o.id,
            x: o.page_mm[0] / k,
            y: o.page_mm[1] / k,
            predicted_mm: predicted_at(problem, model, theta, u, &c, o.page_mm),
            held_out_mm: held_out.and_then(|h| h.get(i).copied()),
        })
        .collect();
    let mean =
        landmarks.iter().map(|l| l.predicted_mm).sum::<f64>() / landmarks.len().max(1) as f64;
    Some(ErrorMap {
        xs: gx.iter().map(|x| x / k).collect(),
        ys: gy.iter().map(|y| y / k).collect(),
        mm,
        landmarks,
        floor_mm: (std::f64::consts::FRAC_PI_4 * 2.0 * u.sigma_f2_mm.powi(2)).sqrt(),
        mean_at_landmarks_mm: mean,
        mm_per_css_px: Some(k),
    })
}

impl ErrorMap {
    /// The largest value on the grid, mm.
    pub fn max_mm(&self) -> f64 {
        self.mm.iter().flatten().copied().fold(0.0, f64::max)
    }
}

/// `s` as SVG/XML text: `&`, `<` and `>` escaped (for the plots' own text).
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}
