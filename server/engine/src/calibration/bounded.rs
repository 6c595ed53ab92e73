//! Iterative decompositions that always end: nalgebra's `svd()` and
//! `symmetric_eigen()` iterate until convergence with no cap, and a NaN or
//! an overflow to ±∞ in the matrix means they never converge (a
//! dataset with one number at 1e308 spun the quality report's SVD for ever).
//!
//! These wrappers check that every entry is finite first and cap the
//! iterations; on a finite matrix that converges within the cap the result
//! is bit for bit nalgebra's own (same algorithm, same tolerance), so the
//! paper's tables do not move. Pure.

use nalgebra::linalg::{SVD, SymmetricEigen};
use nalgebra::{DMatrix, Dyn, SMatrix};

/// Most implicit-shift iterations a decomposition may take. Convergence
/// needs a few per singular value; the matrices here are at most a few
/// hundred rows by tens of columns.
pub const MAX_ITERATIONS: usize = 100_000;

/// nalgebra's own SVD tolerance (what `svd()` uses).
fn svd_eps() -> f64 {
    f64::EPSILON * 5.0
}

/// The SVD of `m` (sorted, as `m.svd(true, true)`); `None` if an entry is
/// not finite or it did not converge within [`MAX_ITERATIONS`].
pub fn svd(m: DMatrix<f64>) -> Option<SVD<f64, Dyn, Dyn>> {
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    SVD::try_new(m, true, true, svd_eps(), MAX_ITERATIONS)
}

/// The eigen-decomposition of the symmetric `m` (as `m.symmetric_eigen()`);
/// `None` if an entry is not finite or it did not converge.
pub fn symmetric_eigen(m: DMatrix<f64>) -> Option<SymmetricEigen<f64, Dyn>> {
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    SymmetricEigen::try_new(m, f64::EPSILON, MAX_ITERATIONS)
}

/// [`symmetric_eigen`] for a 9×9 matrix (the homography's normal matrix).
pub fn symmetric_eigen9(m: SMatrix<f64, 9, 9>) -> Option<SymmetricEigen<f64, nalgebra::U9>> {
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    SymmetricEigen::try_new(m, f64::EPSILON, MAX_ITERATIONS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finite_matrices_decompose_as_nalgebra_does_and_others_are_refused() {
        let m = DMatrix::from_row_slice(3, 2, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.5]);
        let ours = svd(m.clone()).unwrap();
        let theirs = m.clone().svd(true, true);
        assert_eq!(ours.singular_values, theirs.singular_values);
        assert_eq!(ours.u, theirs.u);
        let s = &m.transpose() * &m;
        let e = symmetric_eigen(s.clone()).unwrap();
        assert_eq!(e.eigenvalues, s.symmetric_eigen().eigenvalues);
        let mut bad = m.clone();
        bad[(1, 1)] = f64::NAN;
        assert!(svd(bad).is_none());
        let mut huge = m;
        huge[(0, 0)] = f64::INFINITY;
        assert!(svd(huge).is_none());
        let mut nine = SMatrix::<f64, 9, 9>::identity();
        nine[(3, 4)] = f64::NAN;
        assert!(symmetric_eigen9(nine).is_none());
    }
}
