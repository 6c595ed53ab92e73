//! Parameter standard errors and correlations from the Jacobian of the
//! residuals at the optimum (an M-estimator sandwich), not a bootstrap.
//!
//! Why the Jacobian: with the paper's nine landmarks a bootstrap over landmarks
//! resamples only about six distinct ones per draw, which leaves the twelve
//! parameters barely determined in many draws (a bootstrap then measures its
//! own degeneracy); the Jacobian is exact at the optimum, costs 2·P residual
//! evaluations (microseconds) and is checked for calibration (1σ ≈ 68 %
//! coverage over simulated cells) in `tests/it/quality.rs`.
//!
//! The estimator minimises Σ |r_i| over 2-D residuals (F¹ is a mean distance,
//! not a mean square). For such an M-estimator with ψ(r) = r/|r| the asymptotic
//! covariance is A⁻¹ B A⁻¹ with A = E[∂ψ] and B = E[ψ ψᵀ]. Under isotropic
//! Gaussian residuals of σ per axis, E[∂ψ/∂r] = E[1/|r|]·I/2 = √(π/2)/(2σ)·I
//! and E[ψ ψᵀ] = I/2. The camera–tablet residuals (f1) and the hand residuals
//! (f2) have their own σ (estimated from the residuals, degrees of freedom
//! shared out), and a landmark's two residuals are correlated (both contain
//! the same camera point): with a per-axis correlation ρ, E[ψ₁ ψ₂ᵀ] =
//! c(ρ)/2·I with c(ρ) = (π/4)·ρ·₂F₁(½, ½; 2; ρ²) (the mean cosine between two
//! correlated circular Gaussians). So
//!   A = Σ_i √(π/2)/(2σ_g(i)) J_iᵀ J_i,
//!   B = Σ_i ½ J_iᵀ J_i + Σ_m c(ρ)/2 (J_f1,mᵀ J_f2,m + J_f2,mᵀ J_f1,m).
//! With one σ and ρ = 0 this is (4/π)·σ²·(JᵀJ)⁻¹: least squares' covariance
//! divided by the spatial median's efficiency π/4.
//!
//! Exact flat directions (the DH model's θ1 + γ sums) make A singular: the
//! inverse is taken in bound-scaled coordinates by SVD, the null directions are
//! returned for the warnings, and parameters that move along them get no
//! standard error (linear combinations orthogonal to them, like θ1c + γc, do:
//! [`Uncertainty::combination_se`]). Pure.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// A parameter's estimate and standard error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParameterError {
    /// Name as in the paper's tables.
    pub name: String,
    /// `mm`, `deg` or `1`.
    pub unit: String,
    /// The fitted value.
    pub value: f64,
    /// 1σ standard error; `None` when the parameter is not identifiable on its
    /// own (it moves along a flat direction).
    pub se: Option<f64>,
    /// The search bounds.
    pub bounds: [f64; 2],
    /// True when the value sits at (within 0.1 % of the range of) a bound: its
    /// standard error then describes the unconstrained fit and is optimistic.
    pub at_bound: bool,
}

/// A direction in parameter space the data do not constrain.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlatDirection {
    /// (parameter name, weight) of the unit direction in bound-scaled
    /// coordinates, largest weights first, weights below 0.05 dropped.
    pub components: Vec<(String, f64)>,
    /// Flat directions: the singular value relative to the largest (0: exactly
    /// flat). Weak directions: the 1σ extent along it, in search ranges.
    pub size: f64,
    /// The full unit vector in bound-scaled coordinates (parameter order).
    pub vector: Vec<f64>,
}

/// Standard errors and correlations of one stage's parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Uncertainty {
    /// Per parameter.
    pub parameters: Vec<ParameterError>,
    /// Correlation matrix (row-major, P × P); `None` for parameters without SE.
    pub correlation: Vec<Vec<Option<f64>>>,
    /// Covariance matrix (row-major, P × P), units of the parameters.
    pub covariance: Vec<Vec<f64>>,
    /// Estimated residual σ per axis of the camera–tablet residuals (f1), mm.
    pub sigma_f1_mm: f64,
    /// Estimated residual σ per axis of the hand residuals (f2), mm.
    pub sigma_f2_mm: f64,
    /// Estimated per-axis correlation of a landmark's f1 and f2 residuals.
    pub rho: f64,
    /// Directions with a relative singular value below [`FLAT`].
    pub flat: Vec<FlatDirection>,
    /// Identifiable directions whose 1σ extent exceeds [`WEAK`] search ranges
    /// (principal axes of the scaled covariance).
    pub weak: Vec<FlatDirection>,
}

/// Relative singular value (of the scaled A) below which a direction is flat.
pub const FLAT: f64 = 1e-7;
/// 1σ extent, in units of the search ranges, above which a direction is weak.
pub const WEAK: f64 = 0.1;

fn direction(col: &DVector<f64>, params: &[(&str, &str)], size: f64) -> FlatDirection {
    let p = col.len();
    let sign = {
        let (mut best, mut at) = (0.0, 0);
        for j in 0..p {
            if col[j].abs() > best {
                (best, at) = (col[j].abs(), j);
            }
        }
        if col[at] < 0.0 { -1.0 } else { 1.0 }
    };
    let mut comps: Vec<(String, f64)> = (0..p)
        .filter(|&j| col[j].abs() >= 0.05)
        .map(|j| (params[j].0.to_string(), sign * col[j]))
        .collect();
    comps.sort_by(|x, y| y.1.abs().total_cmp(&x.1.abs()));
    FlatDirection {
        components: comps,
        size,
        vector: col.iter().map(|v| sign * v).collect(),
    }
}

/// c(ρ) = (π/4)·ρ·₂F₁(½, ½; 2; ρ²): E(cos) between two correlated circular
/// Gaussian vectors with per-axis correlation ρ (c(1) = 1, c(0) = 0).
pub fn mean_cosine(rho: f64) -> f64 {
    let r = rho.clamp(-1.0, 1.0);
    let x = r * r;
    // ₂F₁(½, ½; 2; x) = Σ ((½)_n)² / ((2)_n n!) xⁿ; converges slowly at x = 1,
    // where the closed value 4/π is used.
    if x > 1.0 - 1e-12 {
        return r.signum();
    }
    let (mut term, mut sum) = (1.0, 1.0);
    for n in 0..2000 {
        let nf = n as f64;
        term *= (nf + 0.5) * (nf + 0.5) / ((nf + 2.0) * (nf + 1.0)) * x;
        sum += term;
        if term < 1e-15 * sum {
            break;
        }
    }
    std::f64::consts::FRAC_PI_4 * r * sum
}

/// The sandwich's ingredients at an optimum, kept per landmark so that the
/// covariance of the fit *without* some landmarks can be had without refitting
/// (the locally linearised leave-one-out of [`super::expected`]).
#[derive(Debug, Clone)]
pub struct Sandwich {
    /// Bound-scaled coordinates: each parameter in units of its search range.
    scale: Vec<f64>,
    /// Per landmark: its contribution to A (scaled coordinates).
    a: Vec<DMatrix<f64>>,
    /// Per landmark: its contribution to B (scaled coordinates).
    b: Vec<DMatrix<f64>>,
    /// ∂r/∂x per residual (pair order), parameter units.
    pub jacobian: Vec<Vec<[f64; 2]>>,
    /// The residuals at the optimum.
    pub residuals: Vec<[f64; 2]>,
    /// Residual σ per axis of the f1 and the f2 residuals, mm.
    pub sigma: [f64; 2],
    /// Per-axis correlation of a landmark's f1 and f2 residuals.
    pub rho: f64,
}

impl Sandwich {
    /// The ingredients for residual pairs in the
    /// [`crate::calibration::Problem::pair_residuals`] order at `x`.
    pub fn new<R: Fn(&[f64], &mut Vec<[f64; 2]>)>(
        residuals: &R,
        x: &[f64],
        bounds: &[[f64; 2]],
    ) -> Sandwich {
        let p = x.len();
        let mut r = Vec::new();
        residuals(x, &mut r);
        let m = r.len() / 2;
        let jac = crate::numeric::jacobian(residuals, x);
        // Residual σ per group, sharing the P degrees of freedom out equally.
        let ss = |g: usize| {
            r.iter()
                .skip(g)
                .step_by(2)
                .map(|v| v[0] * v[0] + v[1] * v[1])
                .sum::<f64>()
        };
        let (s1, s2) = (ss(0), ss(1));
        let dof = (2.0 * m as f64 - p as f64 / 2.0).max(1.0);
        let sigma = [(s1 / dof).sqrt().max(1e-12), (s2 / dof).sqrt().max(1e-12)];
        let cross: f64 = (0..m)
            .map(|i| r[2 * i][0] * r[2 * i + 1][0] + r[2 * i][1] * r[2 * i + 1][1])
            .sum();
        let rho = if s1 > 0.0 && s2 > 0.0 {
            (cross / (s1 * s2).sqrt()).clamp(-1.0, 1.0)
        } else {
            0.0
        };
        let c = mean_cosine(rho);
        let scale: Vec<f64> = bounds
            .iter()
            .map(|b| (b[1] - b[0]).abs().max(1e-12))
            .collect();
        let jt = |i: usize| -> DMatrix<f64> {
            // 2 × P block of residual i, scaled.
            DMatrix::from_fn(2, p, |a, j| jac[i][j][a] * scale[j])
        };
        let k = (std::f64::consts::PI / 2.0).sqrt() / 2.0;
        let (mut av, mut bv) = (Vec::with_capacity(m), Vec::with_capacity(m));
        for i in 0..m {
            let j1 = jt(2 * i);
            let j2 = jt(2 * i + 1);
            let g1 = j1.transpose() * &j1;
            let g2 = j2.transpose() * &j2;
            av.push(&g1 * (k / sigma[0]) + &g2 * (k / sigma[1]));
            let x12 = j1.transpose() * &j2;
            bv.push((&g1 + &g2) * 0.5 + (&x12 + x12.transpose()) * (c / 2.0));
        }
        Sandwich {
            scale,
            a: av,
            b: bv,
            jacobian: jac,
            residuals: r,
            sigma,
            rho,
        }
    }

    /// Number of landmarks (residual pairs).
    pub fn len(&self) -> usize {
        self.a.len()
    }

    /// True without landmarks.
    pub fn is_empty(&self) -> bool {
        self.a.is_empty()
    }

    fn sums(&self, without: &[usize]) -> (DMatrix<f64>, DMatrix<f64>) {
        let p = self.scale.len();
        let mut a = DMatrix::<f64>::zeros(p, p);
        let mut b = DMatrix::<f64>::zeros(p, p);
        for i in (0..self.len()).filter(|i| !without.contains(i)) {
            a += &self.a[i];
            b += &self.b[i];
        }
        (a, b)
    }

    /// The covariance (parameter units, P × P) of the fit on the landmarks
    /// not in `without`, linearised at this optimum with this optimum's σ and
    /// ρ: A₋⁻¹ B₋ A₋⁻¹ with the held-out landmarks' terms removed. Flat
    /// directions of A₋ are left out of the inverse (a prediction that does not
    /// move along them is unaffected).
    pub fn covariance_without(&self, without: &[usize]) -> DMatrix<f64> {
        let (a, b) = self.sums(without);
        let cov_s = pseudo_inverse_sandwich(&a, &b).0;
        let s = &self.scale;
        DMatrix::from_fn(s.len(), s.len(), |i, j| cov_s[(i, j)] * s[i] * s[j])
    }

    /// How far `x` lies from the optimum `x0` this sandwich was made at, in
    /// standard deviations of the fit without `without` (the Mahalanobis
    /// distance √(Δᵀ Σ₋⁺ Δ) under [`Sandwich::covariance_without`]'s
    /// covariance). Moves along flat directions do not count: they change no
    /// prediction. A refit without a few landmarks typically moves about
    /// √(P · |without| / M) of them (its shift is the held-out landmarks'
    /// pull on the linearised fit); far more means another basin.
    pub fn distance_without(&self, without: &[usize], x0: &[f64], x: &[f64]) -> f64 {
        let (a, b) = self.sums(without);
        let cov_s = pseudo_inverse_sandwich(&a, &b).0;
        let eig = cov_s.symmetric_eigen();
        let top = eig.eigenvalues.max().max(1e-300);
        let delta = DVector::from_iterator(
            self.scale.len(),
            x.iter()
                .zip(x0)
                .zip(&self.scale)
                .map(|((v, v0), s)| (v - v0) / s),
        );
        let mut d2 = 0.0;
        for (i, &l) in eig.eigenvalues.iter().enumerate() {
            if l > FLAT * top {
                d2 += eig.eigenvectors.column(i).dot(&delta).powi(2) / l;
            }
        }
        d2.sqrt()
    }
}

/// A⁺ B A⁺ by SVD (directions below [`FLAT`] dropped), with the SVD's
/// singular values and left vectors for the flat-direction report.
fn pseudo_inverse_sandwich(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
) -> (
    DMatrix<f64>,
    nalgebra::linalg::SVD<f64, nalgebra::Dyn, nalgebra::Dyn>,
) {
    let p = a.nrows();
    // A non-finite or non-converging matrix (never from a validated
    // dataset) reads as "every direction flat" instead of spinning.
    let svd = crate::calibration::bounded::svd(a.clone())
        .unwrap_or_else(|| DMatrix::<f64>::zeros(p, p).svd(true, true));
    let smax = svd.singular_values.max().max(1e-300);
    let u = svd.u.as_ref().expect("requested U");
    let mut inv = DMatrix::<f64>::zeros(p, p);
    for (idx, &s) in svd.singular_values.iter().enumerate() {
        if s > FLAT * smax {
            let col = u.column(idx).into_owned();
            inv += &col * col.transpose() / s;
        }
    }
    (&inv * b * &inv, svd)
}

/// The sandwich estimate for a stage whose residual pairs come in the
/// [`crate::calibration::Problem::pair_residuals`] order (f1 of landmark 0, f2
/// of landmark 0, f1 of landmark 1, …). `params` are (name, unit) per entry.
pub fn estimate<R: Fn(&[f64], &mut Vec<[f64; 2]>)>(
    residuals: &R,
    x: &[f64],
    bounds: &[[f64; 2]],
    params: &[(&str, &str)],
) -> Uncertainty {
    let p = x.len();
    let sw = Sandwich::new(residuals, x, bounds);
    let (sigma, rho, scale) = (sw.sigma, sw.rho, &sw.scale);
    let (a, b) = sw.sums(&[]);
    let (cov_s, svd) = pseudo_inverse_sandwich(&a, &b);
    let smax = svd.singular_values.max().max(1e-300);
    let u = svd.u.as_ref().expect("requested U");
    let mut null: Vec<DVector<f64>> = Vec::new();
    let mut flat = Vec::new();
    for (idx, &s) in svd.singular_values.iter().enumerate() {
        if s <= FLAT * smax {
            let col = u.column(idx).into_owned();
            flat.push(direction(&col, params, s / smax));
            null.push(col);
        }
    }
    let eig = crate::calibration::bounded::symmetric_eigen(cov_s.clone())
        .unwrap_or_else(|| DMatrix::<f64>::zeros(p, p).symmetric_eigen());
    let mut weak: Vec<FlatDirection> = (0..p)
        .filter(|&i| eig.eigenvalues[i].max(0.0).sqrt() > WEAK)
        .map(|i| {
            let col = eig.eigenvectors.column(i).into_owned();
            direction(&col, params, eig.eigenvalues[i].sqrt())
        })
        .collect();
    weak.sort_by(|a, b| b.size.total_cmp(&a.size));
    let identifiable: Vec<bool> = (0..p)
        .map(|j| null.iter().all(|v| v[j].abs() < 0.05))
        .collect();
    let cov: Vec<Vec<f64>> = (0..p)
        .map(|i| {
            (0..p)
                .map(|j| cov_s[(i, j)] * scale[i] * scale[j])
                .collect()
        })
        .collect();
    let se: Vec<Option<f64>> = (0..p)
        .map(|j| identifiable[j].then(|| cov[j][j].max(0.0).sqrt()))
        .collect();
    let correlation = (0..p)
        .map(|i| {
            (0..p)
                .map(|j| match (se[i], se[j]) {
                    (Some(a), Some(b)) if a > 0.0 && b > 0.0 => Some(cov[i][j] / (a * b)),
                    _ => None,
                })
                .collect()
        })
        .collect();
    let parameters = (0..p)
        .map(|j| {
            let [lo, hi] = bounds[j];
            let tol = 1e-3 * (hi - lo).abs();
            ParameterError {
                name: params[j].0.to_string(),
                unit: params[j].1.to_string(),
                value: x[j],
                se: se[j],
                bounds: bounds[j],
                at_bound: x[j] <= lo + tol || x[j] >= hi - tol,
            }
        })
        .collect();
    Uncertainty {
        parameters,
        correlation,
        covariance: cov,
        sigma_f1_mm: sigma[0],
        sigma_f2_mm: sigma[1],
        rho,
        flat,
        weak,
    }
}

impl Uncertainty {
    /// The standard error of Σ w_j·x_j over named parameters, when that
    /// combination is orthogonal to every flat direction (e.g. θ1c + γc in the
    /// DH model); `None` for unknown names.
    pub fn combination_se(&self, weights: &[(&str, f64)]) -> Option<f64> {
        let idx: Vec<(usize, f64)> = weights
            .iter()
            .map(|(n, w)| {
                self.parameters
                    .iter()
                    .position(|p| p.name == *n)
                    .map(|i| (i, *w))
            })
            .collect::<Option<_>>()?;
        let mut v = 0.0;
        for &(i, wi) in &idx {
            for &(j, wj) in &idx {
                v += wi * wj * self.covariance[i][j];
            }
        }
        Some(v.max(0.0).sqrt())
    }

    /// The parameter named `name`.
    pub fn get(&self, name: &str) -> Option<&ParameterError> {
        self.parameters.iter().find(|p| p.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_cosine_ends_and_small_rho() {
        assert!(mean_cosine(0.0).abs() < 1e-15);
        assert!((mean_cosine(1.0) - 1.0).abs() < 1e-12);
        assert!((mean_cosine(0.999_999) - 1.0).abs() < 1e-3);
        assert!((mean_cosine(0.1) - std::f64::consts::FRAC_PI_4 * 0.1).abs() < 1e-3);
        assert!((mean_cosine(-0.5) + mean_cosine(0.5)).abs() < 1e-15);
    }

    /// A 2-D location fitted by the spatial median: the sandwich gives the
    /// textbook (4/π)·σ²/n per axis.
    #[test]
    fn location_model_gives_the_spatial_median_variance() {
        let mut g = crate::numeric::Gaussian::new(5);
        let n = 4000;
        let pts: Vec<[f64; 2]> = (0..n)
            .map(|_| [g.normal() * 2.0, g.normal() * 2.0])
            .collect();
        // Pairs: both residuals of a "landmark" are independent draws.
        let res = |x: &[f64], out: &mut Vec<[f64; 2]>| {
            out.clear();
            out.extend(pts.iter().map(|p| [x[0] - p[0], x[1] - p[1]]));
        };
        let u = estimate(
            &res,
            &[0.0, 0.0],
            &[[-10.0, 10.0]; 2],
            &[("x", "mm"), ("y", "mm")],
        );
        let expect = (4.0 / std::f64::consts::PI * 4.0 / n as f64).sqrt();
        let se = u.parameters[0].se.unwrap();
        assert!((se / expect - 1.0).abs() < 0.05, "{se} vs {expect}");
        assert!(u.flat.is_empty());
    }

    #[test]
    fn an_exact_flat_direction_is_found_and_its_parameters_get_no_se() {
        // Residual depends on x0 + x1 only.
        let res = |x: &[f64], out: &mut Vec<[f64; 2]>| {
            out.clear();
            for i in 0..10 {
                let t = i as f64;
                out.push([x[0] + x[1] - t * 0.1, x[2] - 1.0 + 0.01 * t]);
            }
        };
        let u = estimate(
            &res,
            &[0.2, 0.3, 1.0],
            &[[-1.0, 1.0]; 3],
            &[("a", "1"), ("b", "1"), ("c", "1")],
        );
        assert_eq!(u.flat.len(), 1, "{:?}", u.flat);
        let names: Vec<&str> = u.flat[0].components.iter().map(|c| c.0.as_str()).collect();
        assert_eq!(names.len(), 2);
        assert!(names.contains(&"a") && names.contains(&"b"));
        assert!(u.parameters[0].se.is_none() && u.parameters[1].se.is_none());
        assert!(u.parameters[2].se.is_some());
        assert!(u.combination_se(&[("a", 1.0), ("b", 1.0)]).unwrap() > 0.0);
    }
}
