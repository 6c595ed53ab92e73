//! The landmark's image as a model, fitted for its sub-pixel centre: a
//! Gaussian spot integrated over each pixel, on a local background,
//!
//! m(x, y) = b + bx·(x − x₀) + by·(y − y₀) + A·P(x − u)·P(y − v),
//! P(d) = Φ((d + ½)/s) − Φ((d − ½)/s),
//!
//! with A the spot's volume (grey levels × px²), s its width, (u, v) its centre
//! and the background's slope optional. A one-CSS-px landmark is smaller than
//! a camera pixel, so its image is the camera's blur (a square of 0.7 px under a
//! blur of σ ≥ 0.6 px is a Gaussian within 1 % of its width); integrating over
//! the pixel keeps the fit from pulling centres towards pixel centres, as a
//! plain centroid of a sampled spot does. Levenberg–Marquardt on the patch's
//! pixels, analytic derivatives. Pure.

use nalgebra::{SMatrix, SVector};

use super::plane::Plane;
use crate::numeric::erf;

/// A fitted spot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spot {
    /// Centre, px (pixel centres at integers).
    pub u: f64,
    /// Centre, px.
    pub v: f64,
    /// Gaussian sigma, px.
    pub width: f64,
    /// Volume, grey levels × px² (the darkness summed over the spot).
    pub volume: f64,
    /// Background level under the spot.
    pub background: f64,
    /// RMS of the fit's residuals, grey levels.
    pub residual_rms: f64,
}

impl Spot {
    /// The model's value at the spot's own centre pixel above the background:
    /// its peak, grey levels.
    pub fn peak(&self) -> f64 {
        let p = pixel_share(0.0, self.width);
        self.volume * p * p
    }
}

/// How a fit may move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitLimits {
    /// Half-side of the patch fitted, px.
    pub radius: usize,
    /// Fit a sloping background (single frames: the moiré and the light vary
    /// under the spot) or a flat one (difference images).
    pub slope: bool,
    /// Narrowest and widest spot accepted, px.
    pub width: (f64, f64),
}

/// Why a spot could not be fitted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FitFailure {
    /// The patch does not fit inside the image.
    AtBorder,
    /// The fit did not settle on a spot (no minimum, or one off the patch,
    /// or a width outside the limits).
    NoSpot,
}

/// Φ((d + ½)/s) − Φ((d − ½)/s): the share of a unit Gaussian spot of sigma `s`
/// centred at offset `d` that falls on the pixel.
pub fn pixel_share(d: f64, s: f64) -> f64 {
    0.5 * (erf((d + 0.5) / (s * std::f64::consts::SQRT_2))
        - erf((d - 0.5) / (s * std::f64::consts::SQRT_2)))
}

/// P(d), ∂P/∂d, ∂P/∂s.
fn share_and_derivatives(d: f64, s: f64) -> (f64, f64, f64) {
    let (a, b) = ((d + 0.5) / s, (d - 0.5) / s);
    let phi = |t: f64| (-0.5 * t * t).exp() / (2.0 * std::f64::consts::PI).sqrt();
    let p = 0.5 * (erf(a / std::f64::consts::SQRT_2) - erf(b / std::f64::consts::SQRT_2));
    let dd = (phi(a) - phi(b)) / s;
    let ds = -(a * phi(a) - b * phi(b)) / s;
    (p, dd, ds)
}

const PARAMS: usize = 7;
type Vec7 = SVector<f64, PARAMS>;
type Mat7 = SMatrix<f64, PARAMS, PARAMS>;

/// Fits a spot to `plane` (darkness: the spot positive) around the start
/// (u, v) with width `s0`.
///
/// # Errors
/// [`FitFailure`] when the patch leaves the image or no spot settles.
pub fn fit(
    plane: &Plane,
    (u0, v0): (f64, f64),
    s0: f64,
    limits: &FitLimits,
) -> Result<Spot, FitFailure> {
    let r = limits.radius as i64;
    let (cx, cy) = (u0.round() as i64, v0.round() as i64);
    if cx - r < 0 || cy - r < 0 || cx + r >= plane.width as i64 || cy + r >= plane.height as i64 {
        return Err(FitFailure::AtBorder);
    }
    let n = (2 * r + 1) as usize;
    let patch: Vec<f64> = (0..n * n)
        .map(|i| {
            let (x, y) = (cx - r + (i % n) as i64, cy - r + (i / n) as i64);
            f64::from(plane.at(x as usize, y as usize))
        })
        .collect();
    // Start: the border's median as the background, the volume from the sum.
    let mut border: Vec<f64> = (0..n * n)
        .filter(|i| i % n == 0 || i % n == n - 1 || i / n == 0 || i / n == n - 1)
        .map(|i| patch[i])
        .collect();
    border.sort_by(f64::total_cmp);
    let b0 = border[border.len() / 2];
    let volume0: f64 = patch.iter().map(|p| p - b0).sum::<f64>().max(1e-3);
    // Parameters: u, v, s, A, b, bx, by (offsets relative to the patch centre).
    let mut p = Vec7::from([u0 - cx as f64, v0 - cy as f64, s0, volume0, b0, 0.0, 0.0]);
    let free: [bool; PARAMS] = [true, true, true, true, true, limits.slope, limits.slope];
    let mut lambda = 1e-3;
    let mut cost = residuals(&patch, n, r, &p).1;
    for _ in 0..40 {
        let (jtj, jtr) = normal_equations(&patch, n, r, &p, &free);
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj;
            for k in 0..PARAMS {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&jtr)) else {
                lambda *= 10.0;
                continue;
            };
            // Small, trusted steps: a position moves at most a pixel and the
            // width by half of itself per step, and never off the patch (a
            // noisy patch's flat background can look better than a poor
            // start).
            let mut next = p;
            next[0] += step[0].clamp(-1.0, 1.0);
            next[1] += step[1].clamp(-1.0, 1.0);
            next[2] += step[2].clamp(-0.5 * p[2], 0.5 * p[2]);
            for k in 3..PARAMS {
                next[k] += step[k];
            }
            next[2] = next[2].clamp(0.2, 3.0 * limits.width.1.max(0.5));
            if next[0].abs() > r as f64 - 1.0 || next[1].abs() > r as f64 - 1.0 {
                lambda *= 10.0;
                continue;
            }
            let next_cost = residuals(&patch, n, r, &next).1;
            if next_cost < cost {
                let gain = (cost - next_cost) / cost.max(1e-30);
                p = next;
                cost = next_cost;
                lambda = (lambda / 3.0).max(1e-9);
                improved = gain > 1e-10;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let spot = Spot {
        u: cx as f64 + p[0],
        v: cy as f64 + p[1],
        width: p[2],
        volume: p[3],
        background: p[4],
        residual_rms: (cost / (n * n) as f64).sqrt(),
    };
    let inside = p[0].abs() <= r as f64 - 1.0 && p[1].abs() <= r as f64 - 1.0;
    let plausible = (limits.width.0..=limits.width.1).contains(&spot.width) && spot.volume > 0.0;
    if inside && plausible && spot.u.is_finite() && spot.v.is_finite() {
        Ok(spot)
    } else {
        Err(FitFailure::NoSpot)
    }
}

/// The model on the patch: values and the summed squared residual.
fn residuals(patch: &[f64], n: usize, r: i64, p: &Vec7) -> (Vec<f64>, f64) {
    let s = p[2].max(1e-3);
    let px: Vec<f64> = (0..n)
        .map(|i| pixel_share(i as f64 - r as f64 - p[0], s))
        .collect();
    let py: Vec<f64> = (0..n)
        .map(|j| pixel_share(j as f64 - r as f64 - p[1], s))
        .collect();
    let mut sum = 0.0;
    let mut res = Vec::with_capacity(n * n);
    for j in 0..n {
        for i in 0..n {
            let (dx, dy) = (i as f64 - r as f64, j as f64 - r as f64);
            let m = p[4] + p[5] * dx + p[6] * dy + p[3] * px[i] * py[j];
            let e = patch[j * n + i] - m;
            sum += e * e;
            res.push(e);
        }
    }
    (res, sum)
}

/// JᵀJ and Jᵀr of the residuals at `p`, fixed parameters left out.
fn normal_equations(
    patch: &[f64],
    n: usize,
    r: i64,
    p: &Vec7,
    free: &[bool; PARAMS],
) -> (Mat7, Vec7) {
    let s = p[2].max(1e-3);
    let ax: Vec<(f64, f64, f64)> = (0..n)
        .map(|i| share_and_derivatives(i as f64 - r as f64 - p[0], s))
        .collect();
    let ay: Vec<(f64, f64, f64)> = (0..n)
        .map(|j| share_and_derivatives(j as f64 - r as f64 - p[1], s))
        .collect();
    let mut jtj = Mat7::zeros();
    let mut jtr = Vec7::zeros();
    let a = p[3];
    for j in 0..n {
        for i in 0..n {
            let (dx, dy) = (i as f64 - r as f64, j as f64 - r as f64);
            let (gx, gx_d, gx_s) = ax[i];
            let (gy, gy_d, gy_s) = ay[j];
            let m = p[4] + p[5] * dx + p[6] * dy + a * gx * gy;
            let e = patch[j * n + i] - m;
            let mut g = Vec7::from([
                -a * gx_d * gy,
                -a * gx * gy_d,
                a * (gx_s * gy + gx * gy_s),
                gx * gy,
                1.0,
                dx,
                dy,
            ]);
            for (k, f) in free.iter().enumerate() {
                if !f {
                    g[k] = 0.0;
                }
            }
            jtj += g * g.transpose();
            jtr += g * e;
        }
    }
    for (k, f) in free.iter().enumerate() {
        if !f {
            jtj[(k, k)] = 1.0;
        }
    }
    (jtj, jtr)
}

/// The volume of a spot of known centre and width in `plane`, with a flat
/// background (linear least squares): how strongly a page shows a landmark
/// already found. Returns (volume, its standard error for pixel noise
/// `sigma`).
pub fn volume_at(plane: &Plane, spot: &Spot, radius: usize, sigma: f64) -> Option<(f64, f64)> {
    let r = radius as i64;
    let (cx, cy) = (spot.u.round() as i64, spot.v.round() as i64);
    if cx - r < 0 || cy - r < 0 || cx + r >= plane.width as i64 || cy + r >= plane.height as i64 {
        return None;
    }
    let (mut s11, mut s1p, mut spp, mut sy, mut syp) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for y in cy - r..=cy + r {
        let gy = pixel_share(y as f64 - spot.v, spot.width);
        for x in cx - r..=cx + r {
            let g = pixel_share(x as f64 - spot.u, spot.width) * gy;
            let value = f64::from(plane.at(x as usize, y as usize));
            s11 += 1.0;
            s1p += g;
            spp += g * g;
            sy += value;
            syp += value * g;
        }
    }
    let det = s11 * spp - s1p * s1p;
    if det <= 1e-12 {
        return None;
    }
    let volume = (s11 * syp - s1p * sy) / det;
    let se = sigma * (s11 / det).sqrt();
    Some((volume, se))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spot_plane(u: f64, v: f64, s: f64, volume: f64, noise: f64, seed: u64) -> Plane {
        let mut p = Plane::zeros(40, 40);
        let mut state = seed;
        for y in 0..40 {
            for x in 0..40 {
                let mut n = -6.0;
                for _ in 0..12 {
                    state = state
                        .wrapping_mul(6_364_136_223_846_793_005)
                        .wrapping_add(1);
                    n += (state >> 40) as f64 / (1u64 << 24) as f64;
                }
                let g = pixel_share(x as f64 - u, s) * pixel_share(y as f64 - v, s);
                p.data[y * 40 + x] = (10.0 + volume * g + noise * n) as f32;
            }
        }
        p
    }

    const LIMITS: FitLimits = FitLimits {
        radius: 5,
        slope: false,
        width: (0.3, 4.0),
    };

    #[test]
    fn a_noiseless_spot_is_fitted_exactly_wherever_it_sits_in_the_pixel() {
        for (u, v) in [(20.0, 20.0), (20.37, 19.81), (19.5, 20.5), (20.12, 20.49)] {
            for s in [0.6, 1.0, 1.6] {
                let plane = spot_plane(u, v, s, 40.0, 0.0, 1);
                let spot = fit(&plane, (u.round(), v.round()), 1.0, &LIMITS).unwrap();
                assert!(
                    (spot.u - u).abs() < 2e-3 && (spot.v - v).abs() < 2e-3,
                    "({u}, {v}) σ {s}: {spot:?}"
                );
                assert!((spot.width - s).abs() < 5e-3, "{spot:?}");
                assert!((spot.volume - 40.0).abs() < 0.1, "{spot:?}");
            }
        }
    }

    /// The centre's scatter under white noise is what the Cramér–Rao bound
    /// allows: σ_u = σ_n / √(Σ (∂m/∂u)²) ≈ σ_n · √(8π) · s² / A for a volume
    /// A (s² grows by 1/12 for the pixel's area).
    #[test]
    fn the_centre_scatters_as_the_noise_allows() {
        let (s, volume, noise) = (1.0, 40.0, 1.0);
        let bound = noise * (8.0 * std::f64::consts::PI).sqrt() * (s * s + 1.0 / 12.0) / volume;
        let mut errors = Vec::new();
        for seed in 0..60 {
            let (u, v) = (20.0 + 0.013 * seed as f64, 19.7 + 0.011 * seed as f64);
            let plane = spot_plane(u, v, s, volume, noise, 100 + seed);
            let spot = fit(&plane, (u.round(), v.round()), 1.2, &LIMITS).unwrap();
            errors.push(spot.u - u);
        }
        let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        // 60 samples: the RMS is within ±20 % of the truth at 2 sigma; the
        // fit's extra parameters (width, background) cost a little more.
        assert!(
            rms < 1.4 * bound && rms > 0.7 * bound,
            "rms {rms} vs bound {bound}"
        );
    }

    #[test]
    fn a_bright_spot_or_the_border_is_no_dark_spot() {
        let bright = spot_plane(20.0, 20.0, 1.0, -40.0, 0.5, 3);
        assert_eq!(
            fit(&bright, (20.0, 20.0), 1.0, &LIMITS),
            Err(FitFailure::NoSpot)
        );
        let dark = spot_plane(2.0, 20.0, 1.0, 40.0, 0.5, 3);
        assert_eq!(
            fit(&dark, (2.0, 20.0), 1.0, &LIMITS),
            Err(FitFailure::AtBorder)
        );
    }

    #[test]
    fn the_volume_of_a_known_spot_is_measured_with_its_error() {
        let truth = spot_plane(20.3, 19.6, 1.1, 30.0, 0.0, 1);
        let spot = fit(&truth, (20.0, 20.0), 1.0, &LIMITS).unwrap();
        let half = spot_plane(20.3, 19.6, 1.1, 15.0, 0.0, 1);
        let (volume, se) = volume_at(&half, &spot, 5, 1.0).unwrap();
        assert!((volume - 15.0).abs() < 0.05, "{volume}");
        assert!(se > 0.5 && se < 5.0, "{se}");
    }
}
