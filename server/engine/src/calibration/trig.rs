//! Sine and cosine of angles in degrees, fast and exact to about 1 ulp on the
//! bounded angles the models use. The optimiser evaluates up to 10⁸ candidate
//! cells with six rotations each, so `f64::sin_cos` (a libm call that handles
//! every input) is replaced by an inlined reduction to ±45° in degrees (exact for
//! the angles we see) and Taylor polynomials to the 15th/16th order, whose
//! truncation error on ±π/4 is below 5·10⁻¹⁷.

/// (sin x, cos x) of `deg` degrees. Accurate for |deg| up to about 10⁹.
#[inline(always)]
pub fn sincos_deg(deg: f64) -> (f64, f64) {
    // Round to the nearest integer without a libm call (`f64::round` is not
    // inlined on the baseline x86-64 target): adding and subtracting 1.5·2⁵²
    // rounds to nearest (ties to even) for |x| < 2⁵¹.
    let k = round_nearest(deg * (1.0 / 90.0));
    // 90·k is exact and the subtraction loses nothing for moderate angles.
    let y = (deg - 90.0 * k) * (std::f64::consts::PI / 180.0);
    let y2 = y * y;
    // Horner forms of the Taylor series of sin and cos.
    let s = y
        * (1.0
            + y2 * (-1.0 / 6.0
                + y2 * (1.0 / 120.0
                    + y2 * (-1.0 / 5040.0
                        + y2 * (1.0 / 362_880.0
                            + y2 * (-1.0 / 39_916_800.0
                                + y2 * (1.0 / 6_227_020_800.0
                                    + y2 * (-1.0 / 1_307_674_368_000.0))))))));
    let c = 1.0
        + y2 * (-0.5
            + y2 * (1.0 / 24.0
                + y2 * (-1.0 / 720.0
                    + y2 * (1.0 / 40_320.0
                        + y2 * (-1.0 / 3_628_800.0
                            + y2 * (1.0 / 479_001_600.0
                                + y2 * (-1.0 / 87_178_291_200.0
                                    + y2 * (1.0 / 20_922_789_888_000.0))))))));
    match (k as i64) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// x rounded to the nearest integer (ties to even), for |x| < 2⁵¹.
#[inline(always)]
pub(crate) fn round_nearest(x: f64) -> f64 {
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 · 2⁵²
    (x + MAGIC) - MAGIC
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_libm_over_a_wide_range() {
        let mut worst: f64 = 0.0;
        let mut x = -725.0;
        while x <= 725.0 {
            let (s, c) = sincos_deg(x);
            let (rs, rc) = x.to_radians().sin_cos();
            worst = worst.max((s - rs).abs()).max((c - rc).abs());
            x += 0.0137;
        }
        // At 700° the reference itself rounds the radian argument by ~1e-15.
        assert!(worst < 2e-15, "worst error {worst:e}");
    }

    #[test]
    fn quadrant_boundaries_are_exact() {
        assert_eq!(sincos_deg(0.0), (0.0, 1.0));
        assert_eq!(sincos_deg(90.0), (1.0, -0.0));
        let (s, c) = sincos_deg(180.0);
        assert!(s.abs() < 1e-300 && c == -1.0);
        let (s, c) = sincos_deg(-90.0);
        assert!(s == -1.0 && c.abs() < 1e-300);
    }
}
