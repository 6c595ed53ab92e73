//! The paper's planar models fitted by weighted least squares: maximum
//! likelihood under Gaussian noise, an option beside the paper's
//! mean-distance objective (which stays the default and reproduces the
//! paper's tables). Pure.
//!
//! The paper's F¹ adds, per landmark, |x^bi − x^bt| (the camera point against
//! the page point) and |x^bi − pen − x^r| (the camera point against the
//! touch), with equal weights: the camera's noise enters the second term
//! too, and leaks into the pen and the tablet. Here the two groups are
//! - a **camera** residual x^bi − x^bt (camera noise), and
//! - a **touch** residual x^bt − pen − x^r: the page point, not the camera
//!   point, against the touch (the arm's and the digitiser's noise),
//!
//! each divided by its own σ, re-estimated from the residuals (1.4826·MAD)
//! between Levenberg–Marquardt solves, with a Huber weight against one bad
//! sample (as the 3-D model, [`super::rigid`]). It starts from a fit of the
//! paper's objective (the search stays the paper's DE).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::model::{Model, Problem};
use super::robust::{HUBER_K, robust_sigma};

/// Rounds of (LM solve, re-estimate the noise and the weights).
const ROUNDS: usize = 5;

/// Most Levenberg–Marquardt iterations per solve.
const MAX_ITERATIONS: usize = 100;

/// Where the noise estimate starts, mm: a camera point at 17 cm, a touch.
const START_SIGMA: [f64; 2] = [0.15, 0.05];

/// The weighted fit of a planar model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WeightedFit {
    /// The fitted parameter vector (the model's order).
    pub params: Vec<f64>,
    /// The estimated noise of the camera residuals, mm per axis (1σ).
    pub sigma_camera_mm: f64,
    /// The estimated noise of the touch residuals, mm per axis (1σ).
    pub sigma_touch_mm: f64,
    /// Levenberg–Marquardt iterations over all rounds.
    pub iterations: usize,
}

/// The residual vector of `params`: per landmark the camera residual (x, y)
/// then the touch residual (x, y), in mm.
fn residuals(problem: &Problem, model: &Model, params: &[f64]) -> Vec<f64> {
    let k = model.kinematics(&problem.capture, params);
    let mut out = Vec::with_capacity(4 * problem.observations.len());
    for o in &problem.observations {
        let bi = k.camera_to_base(o.camera_point);
        let bt = k.page_to_base(o.page_mm);
        let r = k.compensated_hand(o.hand_xy, o.delta_mm);
        let pen = k.pen_offset(&o.hand_rotation);
        out.extend_from_slice(&[
            bi[0] - bt[0],
            bi[1] - bt[1],
            bt[0] - pen[0] - r[0],
            bt[1] - pen[1] - r[1],
        ]);
    }
    out
}

/// Per residual scalar: its weight, 1/σ² of its group times the Huber weight
/// of its landmark's group (from the whitened 2-D norm).
fn weights(r: &[f64], sigma: [f64; 2]) -> Vec<f64> {
    let mut w = vec![0.0; r.len()];
    for (i, pair) in r.chunks(2).enumerate() {
        let s = sigma[i % 2];
        let norm = pair[0].hypot(pair[1]) / s;
        let huber = if norm > HUBER_K { HUBER_K / norm } else { 1.0 };
        w[2 * i] = huber / (s * s);
        w[2 * i + 1] = huber / (s * s);
    }
    w
}

fn cost(r: &[f64], w: &[f64]) -> f64 {
    r.iter().zip(w).map(|(r, w)| w * r * r).sum()
}

/// Clamps `x` into `bounds`.
fn clamp(x: &mut [f64], bounds: &[[f64; 2]]) {
    for (v, b) in x.iter_mut().zip(bounds) {
        *v = v.clamp(b[0], b[1]);
    }
}

/// One weighted Levenberg–Marquardt solve from `x`, whose residuals are
/// `r`, with fixed weights `w` (forward-difference Jacobian, steps clamped
/// into `bounds`); `x` and `r` end at the solution. The iterations spent.
fn solve(
    problem: &Problem,
    model: &Model,
    x: &mut Vec<f64>,
    r: &mut Vec<f64>,
    w: &[f64],
    bounds: &[[f64; 2]],
) -> usize {
    let d = x.len();
    let mut c = cost(r, w);
    let mut lambda = 1e-3;
    let mut iterations = 0;
    while iterations < MAX_ITERATIONS {
        iterations += 1;
        let m = r.len();
        let mut jac = DMatrix::<f64>::zeros(m, d);
        for j in 0..d {
            let h = 1e-7 * x[j].abs().max(1.0);
            let mut xh = x.clone();
            xh[j] += h;
            let rh = residuals(problem, model, &xh);
            for i in 0..m {
                jac[(i, j)] = (rh[i] - r[i]) / h;
            }
        }
        let wv = DVector::from_column_slice(w);
        let rv = DVector::from_column_slice(r);
        let jw = DMatrix::from_fn(m, d, |i, j| jac[(i, j)] * wv[i]);
        let a = jac.transpose() * &jw;
        let g = jw.transpose() * &rv;
        let mut improved = false;
        for _ in 0..10 {
            let mut damped = a.clone();
            for p in 0..d {
                damped[(p, p)] += lambda * a[(p, p)].max(1e-12);
            }
            let Some(step) = damped.cholesky().map(|ch| ch.solve(&(-&g))) else {
                lambda *= 10.0;
                continue;
            };
            let mut xt: Vec<f64> = x.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            clamp(&mut xt, bounds);
            let rt = residuals(problem, model, &xt);
            let ct = cost(&rt, w);
            if ct.is_finite() && ct < c {
                let converged = (c - ct) <= 1e-12 * c.max(1e-300);
                *x = xt;
                *r = rt;
                c = ct;
                lambda = (lambda / 10.0).max(1e-12);
                improved = !converged;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    iterations
}

/// Fits `model` to `problem` by weighted least squares from `start` (a fit
/// of the paper's objective) inside `bounds`.
pub fn refine(problem: &Problem, model: &Model, start: &[f64], bounds: &[[f64; 2]]) -> WeightedFit {
    let mut x = start.to_vec();
    clamp(&mut x, bounds);
    let mut sigma = START_SIGMA;
    let mut iterations = 0;
    let mut r = residuals(problem, model, &x);
    for _ in 0..ROUNDS {
        let w = weights(&r, sigma);
        iterations += solve(problem, model, &mut x, &mut r, &w, bounds);
        for (g, s) in sigma.iter_mut().enumerate() {
            let mut v: Vec<f64> = r
                .chunks(2)
                .enumerate()
                .filter(|(i, _)| i % 2 == g)
                .flat_map(|(_, p)| p.iter().copied())
                .collect();
            *s = robust_sigma(&mut v);
        }
    }
    WeightedFit {
        params: x,
        sigma_camera_mm: sigma[0],
        sigma_touch_mm: sigma[1],
        iterations,
    }
}
