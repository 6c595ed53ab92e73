//! The robust statistics both weighted fits share (the 3-D model,
//! [`super::rigid`], and the planar models' weighted objective,
//! [`super::weighted`]): a residual group's σ from its median absolute
//! value, and the Huber threshold. Pure.

/// Whitened residual norm (per sample) beyond which a sample's weight falls
/// as k/|r| (Huber).
pub const HUBER_K: f64 = 3.0;

/// Smallest noise level an estimate may reach (exact data would otherwise
/// give infinite weights): px, mm.
pub const NOISE_FLOOR: f64 = 1e-4;

/// 1.4826 × the median absolute value (a zero-mean group's σ), floored at
/// [`NOISE_FLOOR`].
pub fn robust_sigma(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return NOISE_FLOOR;
    }
    for x in v.iter_mut() {
        *x = x.abs();
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    (1.4826 * median).max(NOISE_FLOOR)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robust_sigma_is_a_gaussian_sigma_and_ignores_one_outlier() {
        let mut g = crate::numeric::Gaussian::new(3);
        let mut v: Vec<f64> = (0..2001).map(|_| 0.7 * g.normal()).collect();
        let clean = robust_sigma(&mut v.clone());
        assert!((clean - 0.7).abs() < 0.05, "{clean}");
        v[0] = 1e6;
        let with_outlier = robust_sigma(&mut v);
        assert!(
            (with_outlier - clean).abs() < 0.01,
            "{with_outlier} vs {clean}"
        );
        assert_eq!(robust_sigma(&mut [0.0, 0.0]), NOISE_FLOOR);
        assert_eq!(robust_sigma(&mut []), NOISE_FLOOR);
    }
}
