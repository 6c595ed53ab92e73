//! Single-channel float images and the filters the detector runs on them: the
//! equal-weight grey of a colour image, a separable Gaussian (the matched
//! filter at the camera's blur), robust noise figures, and a tile-wise noise
//! map for thresholds that follow the image. Pure.
//!
//! Why equal weights: an LCD's red, green and blue sub-pixels sit a third of a
//! pitch apart, so the moiré the camera folds them into has the same amplitude
//! in each channel with phases a third of a turn apart; their plain mean
//! cancels it (what is left is the black matrix between the rows). The luma
//! weights (77/150/29) leave two thirds of it in.

use image::RgbImage;

/// A single-channel image of `f32`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// `width × height` values, row by row.
    pub data: Vec<f32>,
}

impl Plane {
    /// A plane of zeros.
    pub fn zeros(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    /// The equal-weight grey (R + G + B) / 3 of a colour image.
    pub fn grey(rgb: &RgbImage) -> Self {
        let (w, h) = rgb.dimensions();
        let data = rgb
            .as_raw()
            .chunks_exact(3)
            .map(|p| (f32::from(p[0]) + f32::from(p[1]) + f32::from(p[2])) / 3.0)
            .collect();
        Self {
            width: w as usize,
            height: h as usize,
            data,
        }
    }

    /// The value at (x, y).
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// `self − other`, pixel by pixel (same size).
    pub fn minus(&self, other: &Plane) -> Plane {
        Plane {
            width: self.width,
            height: self.height,
            data: self
                .data
                .iter()
                .zip(&other.data)
                .map(|(a, b)| a - b)
                .collect(),
        }
    }

    /// Convolved with a normalised Gaussian of `sigma` px (separable, edges
    /// clamped).
    pub fn smoothed(&self, sigma: f64) -> Plane {
        if sigma <= 0.0 || self.data.is_empty() {
            return self.clone();
        }
        let r = (3.0 * sigma).ceil().max(1.0) as usize;
        let kernel: Vec<f32> = (0..=2 * r)
            .map(|i| {
                let d = i as f64 - r as f64;
                (-(d * d) / (2.0 * sigma * sigma)).exp() as f32
            })
            .collect();
        let sum: f32 = kernel.iter().sum();
        let kernel: Vec<f32> = kernel.iter().map(|k| k / sum).collect();
        let (w, h) = (self.width, self.height);
        let mut rows = vec![0f32; w * h];
        for y in 0..h {
            let src = &self.data[y * w..(y + 1) * w];
            let dst = &mut rows[y * w..(y + 1) * w];
            for (x, out) in dst.iter_mut().enumerate() {
                let mut acc = 0.0;
                if x >= r && x + r < w {
                    for (k, kv) in kernel.iter().enumerate() {
                        acc += kv * src[x + k - r];
                    }
                } else {
                    for (k, kv) in kernel.iter().enumerate() {
                        let xx = (x + k).saturating_sub(r).min(w - 1);
                        acc += kv * src[xx];
                    }
                }
                *out = acc;
            }
        }
        let mut out = vec![0f32; w * h];
        for (k, kv) in kernel.iter().enumerate() {
            for y in 0..h {
                let yy = (y + k).saturating_sub(r).min(h - 1);
                let src = &rows[yy * w..(yy + 1) * w];
                let dst = &mut out[y * w..(y + 1) * w];
                for (o, s) in dst.iter_mut().zip(src) {
                    *o += kv * s;
                }
            }
        }
        Plane {
            width: w,
            height: h,
            data: out,
        }
    }
}

/// 1.4826 × the median absolute deviation of `values` (the standard deviation
/// of Gaussian noise, unmoved by a few outliers).
pub fn robust_sigma(values: &mut [f32]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mid = values.len() / 2;
    let median = *values.select_nth_unstable_by(mid, f32::total_cmp).1;
    for v in values.iter_mut() {
        *v = (*v - median).abs();
    }
    1.4826 * f64::from(*values.select_nth_unstable_by(mid, f32::total_cmp).1)
}

/// Side of the tiles of a [`NoiseMap`], px.
const NOISE_TILE: usize = 48;

/// The noise of a plane tile by tile (robust sigma of each tile), for
/// thresholds that follow it: the moiré's strength and the sensor's noise
/// change across an image (vignetting, glare, the bezel).
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseMap {
    nx: usize,
    ny: usize,
    sigmas: Vec<f32>,
    /// The median of the tiles' sigmas.
    pub typical: f64,
}

impl NoiseMap {
    /// Measures `plane`'s noise per tile; no tile's figure goes below
    /// `floor × ` the typical one (a saturated or flat tile would otherwise
    /// make every speck in it significant).
    pub fn measure(plane: &Plane, floor: f64) -> Self {
        let (w, h) = (plane.width, plane.height);
        let nx = w.div_ceil(NOISE_TILE).max(1);
        let ny = h.div_ceil(NOISE_TILE).max(1);
        let mut sigmas = vec![0f32; nx * ny];
        let mut buf = Vec::with_capacity(NOISE_TILE * NOISE_TILE);
        for ty in 0..ny {
            for tx in 0..nx {
                buf.clear();
                for y in ty * NOISE_TILE..((ty + 1) * NOISE_TILE).min(h) {
                    let row = &plane.data[y * w..(y + 1) * w];
                    buf.extend_from_slice(&row[tx * NOISE_TILE..((tx + 1) * NOISE_TILE).min(w)]);
                }
                sigmas[ty * nx + tx] = robust_sigma(&mut buf) as f32;
            }
        }
        let mut sorted = sigmas.clone();
        let typical = robust_median(&mut sorted);
        let low = (floor * typical) as f32;
        for s in &mut sigmas {
            *s = s.max(low);
        }
        Self {
            nx,
            ny,
            sigmas,
            typical,
        }
    }

    /// The noise at pixel (x, y): bilinear between the tile centres.
    pub fn at(&self, x: usize, y: usize) -> f32 {
        let fx = ((x as f32 + 0.5) / NOISE_TILE as f32 - 0.5).clamp(0.0, (self.nx - 1) as f32);
        let fy = ((y as f32 + 0.5) / NOISE_TILE as f32 - 0.5).clamp(0.0, (self.ny - 1) as f32);
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.nx - 1), (y0 + 1).min(self.ny - 1));
        let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
        let s = |i: usize, j: usize| self.sigmas[j * self.nx + i];
        let top = s(x0, y0) * (1.0 - tx) + s(x1, y0) * tx;
        let bottom = s(x0, y1) * (1.0 - tx) + s(x1, y1) * tx;
        top * (1.0 - ty) + bottom * ty
    }
}

fn robust_median(values: &mut [f32]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mid = values.len() / 2;
    f64::from(*values.select_nth_unstable_by(mid, f32::total_cmp).1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_weights_cancel_three_stripes_a_third_apart() {
        // One row of a moiré: the three channels' ripples a third of a turn
        // apart.
        let w = 64;
        let mut rgb = RgbImage::new(w, 1);
        for x in 0..w {
            let t = std::f64::consts::TAU * f64::from(x) / 9.0;
            let c =
                |k: f64| (150.0 + 12.0 * (t - k * std::f64::consts::TAU / 3.0).cos()).round() as u8;
            rgb.put_pixel(x, 0, image::Rgb([c(0.0), c(1.0), c(2.0)]));
        }
        let grey = Plane::grey(&rgb);
        for v in &grey.data {
            // What is left is the channels' rounding.
            assert!((v - 150.0).abs() <= 0.5, "{v}");
        }
    }

    #[test]
    fn smoothing_keeps_the_sum_and_the_centre() {
        let mut p = Plane::zeros(31, 21);
        p.data[10 * 31 + 15] = 100.0;
        let s = p.smoothed(1.3);
        let sum: f32 = s.data.iter().sum();
        assert!((sum - 100.0).abs() < 1e-3, "{sum}");
        let (mut mx, mut my) = (0.0, 0.0);
        for y in 0..21 {
            for x in 0..31 {
                mx += s.at(x, y) * x as f32 / sum;
                my += s.at(x, y) * y as f32 / sum;
            }
        }
        assert!((mx - 15.0).abs() < 1e-3 && (my - 10.0).abs() < 1e-3);
        // Smoothed white noise of sigma 1 has sigma 1 / (2 √π σ).
        let mut state = 1u64;
        let mut noise = Plane::zeros(200, 200);
        for v in &mut noise.data {
            // Sum of 12 uniforms − 6: sigma 1.
            let mut acc = -6.0;
            for _ in 0..12 {
                state = state
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1);
                acc += (state >> 40) as f32 / (1u64 << 24) as f32;
            }
            *v = acc;
        }
        let mut smoothed = noise.smoothed(1.3).data;
        let sigma = robust_sigma(&mut smoothed);
        let expected = 1.0 / (2.0 * std::f64::consts::PI.sqrt() * 1.3);
        assert!(
            (sigma - expected).abs() < 0.1 * expected,
            "{sigma} vs {expected}"
        );
    }

    #[test]
    fn the_noise_map_follows_the_noise_and_keeps_a_floor() {
        let mut p = Plane::zeros(96, 48);
        let mut state = 7u64;
        for y in 0..48 {
            for x in 0..96 {
                state = state
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1);
                let u = (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
                // Left tile: noise; right tile: flat (a saturated glare).
                p.data[y * 96 + x] = if x < 48 { 4.0 * u } else { 0.0 };
            }
        }
        let map = NoiseMap::measure(&p, 0.5);
        assert!(map.at(0, 24) > 0.9, "{}", map.at(0, 24));
        assert!(map.at(95, 24) >= 0.5 * map.typical as f32 - 1e-6);
    }
}
