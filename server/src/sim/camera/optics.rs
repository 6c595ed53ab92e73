//! The screen as the camera's optics see it: the point spread and the pixel's
//! area as a transfer function, the LCD's emission as a Fourier series of its
//! sub-pixel stripes evaluated at the pixel centres (the sampling, aliasing and
//! all), and a landmark's dip (the stripes it turns off, integrated over the
//! pixels through the same point spread). See [`super`] for the model.

use super::*;

/// The point spread in front of the sensor — a sharp core holding `sharp` of
/// the light and a blur holding the rest, both Gaussian — and the pixel's
/// sensitive area.
#[derive(Debug, Clone, Copy)]
pub(super) struct Optics {
    /// Gaussian sigma of the blur, px.
    pub(super) sigma: f64,
    /// Gaussian sigma of the sharp core, px.
    pub(super) sharp_sigma: f64,
    /// Fraction of the light in the sharp core.
    pub(super) sharp: f64,
    /// Width of a pixel's sensitive area, px.
    pub(super) fill: f64,
}

impl Optics {
    /// The point spread and the pixel's area together, as a transfer function
    /// of an image frequency (cycles per px along u and v).
    pub(super) fn mtf(&self, fu: f64, fv: f64) -> f64 {
        let pi2 = std::f64::consts::PI * std::f64::consts::PI;
        let gauss = |s: f64| (-2.0 * pi2 * s * s * (fu * fu + fv * fv)).exp();
        ((1.0 - self.sharp) * gauss(self.sigma) + self.sharp * gauss(self.sharp_sigma))
            * sinc(self.fill * fu)
            * sinc(self.fill * fv)
    }

    /// The light a pixel at offset `d` (px, one axis) collects from a point
    /// through one Gaussian of the point spread (`sharp`: the core, else the
    /// blur), integrated over the sensitive width, per px of it. The 2-D
    /// spread is `(1 − sharp)·blur(du)·blur(dv) + sharp·core(du)·core(dv)`.
    pub(super) fn spread(&self, d: f64, sharp: bool) -> f64 {
        let sigma = if sharp { self.sharp_sigma } else { self.sigma };
        let half = self.fill / 2.0;
        if sigma <= 1e-6 {
            return if d.abs() < half { 1.0 / self.fill } else { 0.0 };
        }
        let s = sigma * std::f64::consts::SQRT_2;
        0.5 * (erf((d + half) / s) - erf((d - half) / s)) / self.fill
    }

    /// How far (px) from a point its spread still reaches a pixel.
    pub(super) fn reach(&self) -> f64 {
        self.fill / 2.0 + 4.0 * self.sigma.max(self.sharp_sigma) + 1.0
    }
}

/// sin(πx)/(πx).
pub(super) fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-9 {
        1.0
    } else {
        let px = std::f64::consts::PI * x;
        px.sin() / px
    }
}

/// Where each sub-pixel's opening lies in its device pixel: (centre x,
/// centre y, width, height), device px, for red, green, blue. Without a panel
/// every channel is the whole pixel.
pub(super) fn openings(panel: Option<&Panel>) -> [(f64, f64, f64, f64); 3] {
    match panel {
        Some(p) => {
            let sw = p.stripe_width.clamp(0.01, 1.0 / 3.0);
            let rh = p.row_height.clamp(0.01, 1.0);
            [0.0, 1.0, 2.0].map(|c| ((2.0 * c + 1.0) / 6.0, 0.5, sw, rh))
        }
        None => [(0.5, 0.5, 1.0, 1.0); 3],
    }
}

/// Harmonics of the sub-pixel pattern past which nothing reaches the sensor.
pub(super) const MAX_HARMONIC: i32 = 3;
/// A harmonic whose amplitude stays below this fraction of the mean is left out.
pub(super) const NEGLIGIBLE_HARMONIC: f64 = 1e-4;

/// The panel's emission as the sensor samples it, relative to its mean (1),
/// RGB interleaved. Each channel's emission is a product of two pulse trains
/// (across the stripes, across the rows), so a Fourier series whose term
/// (k, l) has amplitude sinc(k·width)·sinc(l·height); the image of that term
/// near a pixel has the local frequency k∇X + l∇Y (X, Y: device coordinates
/// of the pixel centre), at which the optics pass `mtf` of it.
pub(super) fn panel_emission(
    dev_inv: &Matrix3<f64>,
    (w, h): (usize, usize),
    panel: &Panel,
    optics: Optics,
) -> Vec<f32> {
    let open = openings(Some(panel));
    let (sw, rh) = (open[0].2, open[0].3);
    let g = dev_inv;
    // Device coordinates of a pixel centre and their derivatives along u, v.
    let at = |u: f64, v: f64| {
        let den = g[(2, 0)] * u + g[(2, 1)] * v + g[(2, 2)];
        let x = (g[(0, 0)] * u + g[(0, 1)] * v + g[(0, 2)]) / den;
        let y = (g[(1, 0)] * u + g[(1, 1)] * v + g[(1, 2)]) / den;
        let (xu, xv) = (
            (g[(0, 0)] - x * g[(2, 0)]) / den,
            (g[(0, 1)] - x * g[(2, 1)]) / den,
        );
        let (yu, yv) = (
            (g[(1, 0)] - y * g[(2, 0)]) / den,
            (g[(1, 1)] - y * g[(2, 1)]) / den,
        );
        (x, y, xu, xv, yu, yv)
    };
    // The terms that matter somewhere in the image (checked on a coarse grid).
    let mut terms: Vec<(f64, f64, f64)> = Vec::new();
    for k in 0..=MAX_HARMONIC {
        for l in -MAX_HARMONIC..=MAX_HARMONIC {
            if k == 0 && l <= 0 {
                continue;
            }
            let (kf, lf) = (f64::from(k), f64::from(l));
            let amplitude = 2.0 * sinc(kf * sw) * sinc(lf * rh);
            let mut largest: f64 = 0.0;
            for gy in 0..=4 {
                for gx in 0..=4 {
                    let (u, v) = (gx as f64 * w as f64 / 4.0, gy as f64 * h as f64 / 4.0);
                    let (_, _, xu, xv, yu, yv) = at(u, v);
                    let m = optics.mtf(kf * xu + lf * yu, kf * xv + lf * yv);
                    largest = largest.max((amplitude * m).abs());
                }
            }
            if largest >= NEGLIGIBLE_HARMONIC {
                terms.push((kf, lf, amplitude));
            }
        }
    }
    let tau = std::f64::consts::TAU;
    let mut out = vec![1f32; 3 * w * h];
    if terms.is_empty() {
        return out;
    }
    for y in 0..h {
        for x in 0..w {
            let (dx, dy, xu, xv, yu, yv) = at(x as f64, y as f64);
            let mut e = [1.0f64; 3];
            for &(k, l, amplitude) in &terms {
                let a = amplitude * optics.mtf(k * xu + l * yu, k * xv + l * yv);
                let theta = tau * (k * dx + l * dy);
                for (c, ec) in e.iter_mut().enumerate() {
                    let (cx, cy, _, _) = open[c];
                    *ec += a * (theta - tau * (k * cx + l * cy)).cos();
                }
            }
            let i = 3 * (y * w + x);
            for c in 0..3 {
                out[i + c] = e[c] as f32;
            }
        }
    }
    out
}

/// Parts each sub-pixel opening is split into, across and along the stripe.
pub(super) const PARTS_ACROSS: usize = 3;
pub(super) const PARTS_ALONG: usize = 6;

/// One landmark's dip: the n×n device pixels the
/// page turns dark (starting at round(centre − n/2), as the page does), each
/// sub-pixel opening split into parts whose light the pixels collect through
/// the optics. `light(u, v)` is the light lost per unit of emission there.
#[allow(clippy::too_many_arguments)]
pub(super) fn landmark_dip(
    dev: &Matrix3<f64>,
    (cx, cy): (f64, f64),
    n: f64,
    (du, dv): (f64, f64),
    (w, h): (usize, usize),
    panel: Option<&Panel>,
    optics: Optics,
    light: &dyn Fn(f64, f64) -> f64,
) -> Sprite {
    let (x0, y0) = ((cx - n / 2.0).round(), (cy - n / 2.0).round());
    let corners = [
        project(dev, x0, y0),
        project(dev, x0 + n, y0),
        project(dev, x0 + n, y0 + n),
        project(dev, x0, y0 + n),
    ];
    let empty = Sprite {
        x0: 0,
        y0: 0,
        w: 0,
        h: 0,
        rgb: Vec::new(),
    };
    if corners
        .iter()
        .any(|p| !(p.0.is_finite() && p.1.is_finite()))
    {
        return empty;
    }
    let reach = optics.reach() + 1.0;
    let (lo_u, hi_u) = corners
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
            (a.0.min(p.0 + du), a.1.max(p.0 + du))
        });
    let (lo_v, hi_v) = corners
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
            (a.0.min(p.1 + dv), a.1.max(p.1 + dv))
        });
    let sx0 = ((lo_u - reach).floor().max(0.0)) as usize;
    let sy0 = ((lo_v - reach).floor().max(0.0)) as usize;
    let sx1 = ((hi_u + reach).ceil().min(w as f64 - 1.0)).max(0.0) as usize;
    let sy1 = ((hi_v + reach).ceil().min(h as f64 - 1.0)).max(0.0) as usize;
    if lo_u - reach > w as f64
        || lo_v - reach > h as f64
        || hi_u + reach < 0.0
        || hi_v + reach < 0.0
    {
        return empty;
    }
    let (pw, ph) = (sx1 - sx0 + 1, sy1 - sy0 + 1);
    let mut rgb = vec![0f32; 3 * pw * ph];
    // Image area of one device px² near the landmark (the map is locally affine).
    let (a0, a1, a2) = (
        project(dev, cx, cy),
        project(dev, cx + 1.0, cy),
        project(dev, cx, cy + 1.0),
    );
    let area = ((a1.0 - a0.0) * (a2.1 - a0.1) - (a2.0 - a0.0) * (a1.1 - a0.1)).abs();
    let mass = area / (PARTS_ACROSS * PARTS_ALONG) as f64;
    let open = openings(panel);
    let (blurred, sharp) = (1.0 - optics.sharp, optics.sharp);
    let mut gx = vec![0f64; pw];
    let mut gx_sharp = vec![0f64; pw];
    for i in 0..n as usize {
        for j in 0..n as usize {
            for (c, &(ox, oy, ow, oh)) in open.iter().enumerate() {
                for a in 0..PARTS_ACROSS {
                    for b in 0..PARTS_ALONG {
                        let px = x0
                            + i as f64
                            + ox
                            + ow * ((a as f64 + 0.5) / PARTS_ACROSS as f64 - 0.5);
                        let py =
                            y0 + j as f64 + oy + oh * ((b as f64 + 0.5) / PARTS_ALONG as f64 - 0.5);
                        let (pu, pv) = project(dev, px, py);
                        let (pu, pv) = (pu + du, pv + dv);
                        for (k, (g, gs)) in gx.iter_mut().zip(&mut gx_sharp).enumerate() {
                            let d = (sx0 + k) as f64 - pu;
                            *g = blurred * optics.spread(d, false);
                            *gs = sharp * optics.spread(d, true);
                        }
                        for sy in 0..ph {
                            let d = (sy0 + sy) as f64 - pv;
                            let (gy, gys) = (optics.spread(d, false), optics.spread(d, true));
                            if gy == 0.0 && gys == 0.0 {
                                continue;
                            }
                            let row = &mut rgb[3 * sy * pw..3 * (sy + 1) * pw];
                            for (sx, (g, gs)) in gx.iter().zip(&gx_sharp).enumerate() {
                                let a = g * gy + gs * gys;
                                if a != 0.0 {
                                    row[3 * sx + c] += (mass * a) as f32;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    for sy in 0..ph {
        for sx in 0..pw {
            let l = light((sx0 + sx) as f64, (sy0 + sy) as f64) as f32;
            for c in 0..3 {
                rgb[3 * (sy * pw + sx) + c] *= l;
            }
        }
    }
    Sprite {
        x0: sx0,
        y0: sy0,
        w: pw,
        h: ph,
        rgb,
    }
}
