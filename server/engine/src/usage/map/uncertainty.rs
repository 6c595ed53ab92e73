//! A target's uncertainty ([`TargetUncertainty`]): the calibration's
//! parameter covariance pushed through the mapping to the hand's x, y
//! ([`Propagation`]), the noise floor, and the radius that holds the true hand
//! position with a given probability ([`radius_for`]).

use serde::{Deserialize, Serialize};

use super::*;

/// What the calibration says about the accuracy of a target.
///
/// The propagated figures (`sigma_mm`, `covariance_mm2`, `radius95_mm`) are
/// the uncertainty of the returned hand x, y at this point: the calibration's
/// parameter covariance pushed through the target's Jacobian, J Σ Jᵀ (stage 1;
/// stage 1 + 2 adds stage 2's, the two taken as independent), plus the noise
/// floor σ²·I of the target's own pixel + depth reading: the per-axis σ of
/// the fit's camera–tablet residuals (f1: camera points against exact page
/// points). The hand residuals' σ (f2) would also count the digitiser's error
/// of the calibration touches, which a run-time target does not have, and
/// over-covers (measured 97 % for a nominal 95 %). They are `None`
/// for calibrations saved without a covariance (older files): refit to get
/// them. Inside the calibrated area the measured 95 % coverage is in
/// `tests/it/usage.rs` (`target_uncertainty_covers_the_true_error`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetUncertainty {
    /// The fit's mean touching error on its landmarks for the stages used,
    /// mm (in-sample).
    pub touch_error_mm: f64,
    /// The worst landmark's touching error, mm (in-sample).
    pub worst_landmark_mm: f64,
    /// Propagated 1σ of the hand x and y, mm (base frame axes).
    pub sigma_mm: Option<[f64; 2]>,
    /// Propagated 2 × 2 covariance of the hand x, y, mm².
    pub covariance_mm2: Option<[[f64; 2]; 2]>,
    /// The radius (mm) of the circle about the target that holds the true
    /// hand position with 95 % probability under that covariance (a 2-D
    /// Gaussian; 2.448σ when round).
    pub radius95_mm: Option<f64>,
    /// How far outside the calibrated area the point is, mm (0 inside): the
    /// figures above do not cover extrapolation (the propagated ones grow
    /// with it, but the model is not known to hold there).
    pub extrapolated_by_mm: f64,
    /// What the figures are.
    pub basis: String,
}

/// What the run-time mapping needs to propagate a calibration's parameter
/// covariance to a target: the model, its parameter vectors and their
/// covariances ([`crate::calibration::fit::FitCovariance`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Propagation {
    /// The stage-1 model.
    pub model: Model,
    /// The capture pose as the model uses it.
    pub capture: Capture,
    /// Stage-1 parameters, model order.
    pub stage1: Vec<f64>,
    /// Their covariance, row-major.
    pub stage1_covariance: Vec<Vec<f64>>,
    /// Stage-2 parameters (X1, Y1, th1, Sx1, Sy1, X2, …), when calibrated.
    pub stage2: Option<Vec<f64>>,
    /// Their covariance with stage 1 fixed.
    pub stage2_covariance: Option<Vec<Vec<f64>>>,
    /// Noise floor of a target, per-axis σ, mm (stage 1): the fit's
    /// camera–tablet residual σ, the noise of one camera point in the base
    /// frame.
    pub floor_sigma_mm: f64,
    /// The same after stage 2.
    pub floor_sigma_stage2_mm: Option<f64>,
}

/// G Σ Gᵀ for a 2 × P Jacobian given as P columns.
pub(super) fn push_through(g: &[[f64; 2]], cov: &[Vec<f64>]) -> [[f64; 2]; 2] {
    let mut c = [[0.0; 2]; 2];
    for (i, gi) in g.iter().enumerate() {
        for (j, gj) in g.iter().enumerate() {
            let s = cov.get(i).and_then(|r| r.get(j)).copied().unwrap_or(0.0);
            for a in 0..2 {
                for b in 0..2 {
                    c[a][b] += s * gi[a] * gj[b];
                }
            }
        }
    }
    c
}

/// P(|e| ≤ r) for a zero-mean 2-D Gaussian e with eigenvalues `l1` ≥ `l2`
/// of its covariance: e = (√l1·z₁, √l2·z₂), so P = ∫ φ(z₁)·P(|z₂| ≤
/// √((r² − l1·z₁²)/l2)) dz₁ over |z₁| ≤ r/√l1; with z₁ = (r/√l1)·sin t the
/// integrand is smooth on [−π/2, π/2] (Simpson's rule).
pub(super) fn inside_probability(l1: f64, l2: f64, r: f64) -> f64 {
    const N: usize = 400; // even
    let a = r / l1.sqrt();
    let f = |t: f64| {
        let (s, c) = t.sin_cos();
        let z = a * s;
        let inner = if l2 > 0.0 {
            erf(r * c / (2.0 * l2).sqrt())
        } else {
            1.0
        };
        (-z * z / 2.0).exp() / (std::f64::consts::TAU).sqrt() * inner * a * c
    };
    let (lo, hi) = (-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2);
    let h = (hi - lo) / N as f64;
    let mut sum = f(lo) + f(hi);
    for k in 1..N {
        sum += f(lo + k as f64 * h) * if k % 2 == 1 { 4.0 } else { 2.0 };
    }
    sum * h / 3.0
}

/// The radius of the circle about the mean that holds a 2-D Gaussian of
/// covariance `c` with probability `p`.
pub fn radius_for(c: &[[f64; 2]; 2], p: f64) -> f64 {
    let (a, b, d) = (c[0][0], c[0][1], c[1][1]);
    let mid = (a + d) / 2.0;
    let half = (((a - d) / 2.0).powi(2) + b * b).sqrt();
    let total = (a + d).max(0.0);
    if total <= 0.0 {
        return 0.0;
    }
    let (l1, l2) = ((mid + half).max(1e-300), (mid - half).max(0.0));
    let (mut lo, mut hi) = (0.0, 3.0 * total.sqrt());
    for _ in 0..60 {
        let r = (lo + hi) / 2.0;
        if inside_probability(l1, l2, r) < p {
            lo = r;
        } else {
            hi = r;
        }
    }
    (lo + hi) / 2.0
}
