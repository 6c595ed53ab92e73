//! Small numeric helpers the engine's modules share: seeded Gaussian draws
//! ([`Gaussian`]: a seed fixes every number), the error function ([`erf`])
//! and central-difference Jacobians ([`jacobian`], [`jacobian_point`]).

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

/// Seeded standard normal numbers (Box–Muller on a ChaCha8 stream).
#[derive(Debug)]
pub struct Gaussian {
    rng: ChaCha8Rng,
    spare: Option<f64>,
}

impl Gaussian {
    /// A stream for `seed`.
    pub fn new(seed: u64) -> Self {
        Gaussian {
            rng: ChaCha8Rng::seed_from_u64(seed),
            spare: None,
        }
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal.
    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let u1 = 1.0 - self.uniform(); // (0, 1]
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// The error function (Abramowitz & Stegun 7.1.26, |error| < 1.5e-7).
pub fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let y = 1.0 - poly * (-x * x).exp();
    if x >= 0.0 { y } else { -y }
}

/// The Jacobian of `residuals` at `x` by central differences (step 1e-6 ×
/// max(|xⱼ|, 1)): element (i, j) is ∂rᵢ/∂xⱼ, a 2-vector.
pub fn jacobian<R: Fn(&[f64], &mut Vec<[f64; 2]>)>(residuals: &R, x: &[f64]) -> Vec<Vec<[f64; 2]>> {
    let p = x.len();
    let (mut rp, mut rm) = (Vec::new(), Vec::new());
    let mut cols = Vec::with_capacity(p);
    for j in 0..p {
        let h = 1e-6 * x[j].abs().max(1.0);
        let mut xp = x.to_vec();
        xp[j] += h;
        residuals(&xp, &mut rp);
        xp[j] = x[j] - h;
        residuals(&xp, &mut rm);
        cols.push(
            rp.iter()
                .zip(&rm)
                .map(|(a, b)| [(a[0] - b[0]) / (2.0 * h), (a[1] - b[1]) / (2.0 * h)])
                .collect::<Vec<_>>(),
        );
    }
    // Transpose to rows.
    let n = cols.first().map_or(0, Vec::len);
    (0..n)
        .map(|i| (0..p).map(|j| cols[j][i]).collect())
        .collect()
}

/// The Jacobian of one 2-vector function `f` at `x` ([`jacobian`]'s only
/// row): ∂f/∂xⱼ for each j.
pub fn jacobian_point<F: Fn(&[f64]) -> [f64; 2]>(f: &F, x: &[f64]) -> Vec<[f64; 2]> {
    let one = |p: &[f64], out: &mut Vec<[f64; 2]>| {
        out.clear();
        out.push(f(p));
    };
    jacobian(&one, x).into_iter().next().unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_has_unit_spread() {
        let mut g = Gaussian::new(3);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| g.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.03,
            "{mean} {var}"
        );
    }
}
