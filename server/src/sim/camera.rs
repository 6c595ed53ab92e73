//! The simulated camera: renders what the hand camera sees at the capture pose
//! from the cell's ground truth ([`Cell`]), as a [`FrameSource`].
//!
//! The picture: the tablet's white screen (bright, with vignetting and a light
//! gradient), the bezel outside the page, each landmark as the exact area its
//! square covers on each sensor pixel (a single CSS px, 0.19 mm, is smaller than
//! a camera pixel at 17 cm: the polygon of its footprint is clipped against
//! every pixel), optional dark specks and bars (a reflection, the pen), lens blur
//! (Gaussian), sensor noise (Gaussian, 8-bit). Depth: the tablet plane along the
//! optical axis, SR300-like noise, random dropouts and optional holes. All
//! noise comes from a seeded ChaCha8 stream, so a seed gives the same frame.

use std::time::SystemTime;

use image::{ImageBuffer, Luma, Rgb, RgbImage};
use nalgebra::{Matrix3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::camera::{CameraError, DepthImage, Frame, FrameSource};
use crate::sim::cell::Cell;

/// A round dark speck in the image (dust, a reflection of something dark).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Speck {
    /// Centre, px.
    pub u: f64,
    /// Centre, px.
    pub v: f64,
    /// Radius, px.
    pub radius_px: f64,
    /// How much light it takes away, 0..1.
    pub darkness: f64,
}

/// A dark bar in the image (the pen, or the arm's shadow, over the screen).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DarkBar {
    /// One end, px.
    pub from: [f64; 2],
    /// The other end, px.
    pub to: [f64; 2],
    /// Width, px.
    pub width_px: f64,
    /// How much light it takes away, 0..1.
    pub darkness: f64,
}

/// A disc of missing depth (an SR300 hole: a reflection, an IR shadow).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthHole {
    /// Centre, px.
    pub u: f64,
    /// Centre, px.
    pub v: f64,
    /// Radius, px.
    pub radius_px: f64,
}

/// How the simulated camera renders.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimCameraConfig {
    /// Seed of the first capture's noise (each later capture adds one).
    pub seed: u64,
    /// The page's size, CSS px (the Surface Pro 7 at 200 %: 1368 × 912).
    pub page_size_css: [f64; 2],
    /// Side of each landmark's square, CSS px (the page draws 1 by default).
    pub landmark_size_css: f64,
    /// Grey level of the white screen at the image centre, 0–255.
    pub white_level: f64,
    /// Brightness of a black screen pixel relative to a white one.
    pub landmark_reflectance: f64,
    /// Grey level of the bezel around the page.
    pub bezel_level: f64,
    /// Fraction of light lost in the image corners (vignetting).
    pub vignetting: f64,
    /// Fraction by which the light changes from the left to the right edge.
    pub light_gradient: f64,
    /// Lens blur, Gaussian sigma in px (0: none).
    pub blur_sigma_px: f64,
    /// Sensor noise, Gaussian sigma in grey levels (0: none).
    pub noise_sigma: f64,
    /// Millimetres per depth unit.
    pub depth_scale_mm: f64,
    /// Depth noise, Gaussian sigma in mm.
    pub depth_noise_mm: f64,
    /// Probability that a depth pixel drops out (reads 0).
    pub depth_dropout: f64,
    /// Dark specks to draw.
    pub specks: Vec<Speck>,
    /// Dark bars to draw.
    pub bars: Vec<DarkBar>,
    /// Discs with no depth.
    pub depth_holes: Vec<DepthHole>,
}

impl Default for SimCameraConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            page_size_css: [1368.0, 912.0],
            landmark_size_css: 1.0,
            white_level: 200.0,
            landmark_reflectance: 0.08,
            bezel_level: 20.0,
            vignetting: 0.3,
            light_gradient: 0.15,
            blur_sigma_px: 0.6,
            noise_sigma: 1.5,
            depth_scale_mm: 0.125,
            depth_noise_mm: 0.5,
            depth_dropout: 0.02,
            specks: Vec::new(),
            bars: Vec::new(),
            depth_holes: Vec::new(),
        }
    }
}

impl SimCameraConfig {
    /// The default rendering without any noise (blur and 8-bit quantisation stay).
    pub fn noiseless() -> Self {
        Self {
            noise_sigma: 0.0,
            depth_noise_mm: 0.0,
            depth_dropout: 0.0,
            ..Self::default()
        }
    }
}

/// The page (CSS px) → image (px) homography of the camera at the capture pose.
pub fn page_to_image(cell: &Cell) -> Matrix3<f64> {
    let t = cell.base_to_camera(&cell.capture_pose).inverse() * cell.base_to_tablet.to_isometry();
    let r = t.rotation.to_rotation_matrix();
    let r = r.matrix();
    let k = cell.screen.mm_per_css_px();
    let i = &cell.intrinsics;
    let kk = Matrix3::new(i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0);
    let tv = t.translation.vector;
    let m = Matrix3::from_columns(&[r.column(0) * k, r.column(1) * k, tv]);
    kk * m
}

fn project(h: &Matrix3<f64>, x: f64, y: f64) -> (f64, f64) {
    let q = h * Vector3::new(x, y, 1.0);
    (q.x / q.z, q.y / q.z)
}

/// Renders the frame the camera takes at the capture pose, with noise from `seed`.
pub fn render(cell: &Cell, config: &SimCameraConfig, seed: u64) -> Frame {
    let intr = cell.intrinsics;
    let (w, h) = (intr.width, intr.height);
    let (wu, hu) = (w as usize, h as usize);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let hom = page_to_image(cell);
    let inv = hom.try_inverse().unwrap_or_else(Matrix3::identity);

    // Darkness field: the fraction of light each pixel loses. Landmarks are
    // blurred before pixel integration (optics come before the sensor): without
    // that order a dot smaller than a pixel would lock to pixel centres.
    let mut dark = vec![0f32; wu * hu];
    let mut landmarks = vec![0f32; wu * hu];
    let loss = (1.0 - config.landmark_reflectance).clamp(0.0, 1.0);
    for l in &cell.layout.landmarks {
        render_landmark(&mut landmarks, (w, h), &hom, (l.x, l.y), config, loss);
    }
    let supersample = |dark: &mut Vec<f32>,
                       bbox: (f64, f64, f64, f64),
                       inside: &dyn Fn(f64, f64) -> bool,
                       d: f64| {
        let x0 = (bbox.0.floor() as i64).max(0);
        let x1 = (bbox.1.ceil() as i64).min(w as i64 - 1);
        let y0 = (bbox.2.floor() as i64).max(0);
        let y1 = (bbox.3.ceil() as i64).min(h as i64 - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let mut hits = 0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let su = x as f64 - 0.375 + 0.25 * f64::from(sx);
                        let sv = y as f64 - 0.375 + 0.25 * f64::from(sy);
                        if inside(su, sv) {
                            hits += 1;
                        }
                    }
                }
                dark[y as usize * wu + x as usize] += (f64::from(hits) / 16.0 * d) as f32;
            }
        }
    };
    for s in &config.specks {
        let r = s.radius_px;
        supersample(
            &mut dark,
            (s.u - r, s.u + r, s.v - r, s.v + r),
            &|u, v| (u - s.u).hypot(v - s.v) <= r,
            s.darkness,
        );
    }
    for b in &config.bars {
        let r = b.width_px / 2.0;
        let bbox = (
            b.from[0].min(b.to[0]) - r,
            b.from[0].max(b.to[0]) + r,
            b.from[1].min(b.to[1]) - r,
            b.from[1].max(b.to[1]) + r,
        );
        supersample(
            &mut dark,
            bbox,
            &|u, v| segment_distance((u, v), b.from, b.to) <= r,
            b.darkness,
        );
    }
    if config.blur_sigma_px > 0.0 {
        dark = blur(&dark, wu, hu, config.blur_sigma_px);
    }
    for (d, l) in dark.iter_mut().zip(&landmarks) {
        *d = (*d + l).min(1.0);
    }

    let mut colour = RgbImage::new(w, h);
    let mut depth: DepthImage = ImageBuffer::new(w, h);
    let half_diag = (f64::from(w) / 2.0).hypot(f64::from(h) / 2.0);
    let [page_w, page_h] = config.page_size_css;
    // The tablet plane in the camera frame: n·X = d.
    let t = cell.base_to_camera(&cell.capture_pose).inverse() * cell.base_to_tablet.to_isometry();
    let n = t.rotation * Vector3::z();
    let d_plane = n.dot(&t.translation.vector);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (f64::from(x), f64::from(y));
            let (px, py) = project(&inv, u, v);
            let on_page = (0.0..=page_w).contains(&px) && (0.0..=page_h).contains(&py);
            let level = if on_page {
                let rho = (u - f64::from(w) / 2.0).hypot(v - f64::from(h) / 2.0) / half_diag;
                let light = config.white_level
                    * (1.0 - config.vignetting * rho * rho)
                    * (1.0 + config.light_gradient * (u / f64::from(w) - 0.5));
                light * (1.0 - f64::from(dark[y as usize * wu + x as usize]))
            } else {
                config.bezel_level
            };
            let g = (level + config.noise_sigma * gaussian(&mut rng))
                .round()
                .clamp(0.0, 255.0) as u8;
            colour.put_pixel(x, y, Rgb([g, g, g]));

            let ray = Vector3::new((u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0);
            let denom = n.dot(&ray);
            let mut z = if denom.abs() > 1e-9 {
                d_plane / denom
            } else {
                0.0
            };
            z += config.depth_noise_mm * gaussian(&mut rng);
            let dropped = rng.random::<f64>() < config.depth_dropout
                || config
                    .depth_holes
                    .iter()
                    .any(|hole| (u - hole.u).hypot(v - hole.v) <= hole.radius_px);
            let raw = if dropped || z <= 0.0 {
                0
            } else {
                (z / config.depth_scale_mm).round().clamp(1.0, 65535.0) as u16
            };
            depth.put_pixel(x, y, Luma([raw]));
        }
    }
    Frame {
        colour,
        depth,
        depth_scale_mm: config.depth_scale_mm,
        intrinsics: intr,
        captured_at: SystemTime::UNIX_EPOCH,
    }
}

/// Adds one landmark's darkness: its square (side `landmark_size_css`, centred
/// on the landmark) projected into the image, blurred by the lens and integrated
/// over each pixel. Without blur the square's footprint polygon is clipped
/// against each pixel exactly; with blur the footprint is split into 16×16 equal
/// parts, each a point spread whose integral over a pixel is a product of
/// Gaussian CDF differences.
fn render_landmark(
    field: &mut [f32],
    (w, h): (u32, u32),
    hom: &Matrix3<f64>,
    (x, y): (f64, f64),
    config: &SimCameraConfig,
    loss: f64,
) {
    let half = config.landmark_size_css / 2.0;
    let quad = [
        project(hom, x - half, y - half),
        project(hom, x + half, y - half),
        project(hom, x + half, y + half),
        project(hom, x - half, y + half),
    ];
    if quad.iter().any(|p| !(p.0.is_finite() && p.1.is_finite())) {
        return;
    }
    let sigma = config.blur_sigma_px;
    let reach = if sigma > 0.0 {
        (4.0 * sigma).ceil() + 1.0
    } else {
        1.0
    };
    let (min_u, max_u) = quad
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
            (a.0.min(p.0), a.1.max(p.0))
        });
    let (min_v, max_v) = quad
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
            (a.0.min(p.1), a.1.max(p.1))
        });
    let x0 = ((min_u - reach).round() as i64).max(0);
    let x1 = ((max_u + reach).round() as i64).min(i64::from(w) - 1);
    let y0 = ((min_v - reach).round() as i64).max(0);
    let y1 = ((max_v + reach).round() as i64).min(i64::from(h) - 1);
    if x0 > x1 || y0 > y1 {
        return;
    }
    let wu = w as usize;
    if sigma <= 0.0 {
        for py in y0..=y1 {
            for px in x0..=x1 {
                let a = clipped_area(&quad, px as f64, py as f64);
                field[py as usize * wu + px as usize] += (a * loss) as f32;
            }
        }
        return;
    }
    const PARTS: usize = 16;
    let area = polygon_area(&quad);
    let weight = area * loss / (PARTS * PARTS) as f64;
    let cdf = |t: f64| 0.5 * (1.0 + erf(t / (sigma * std::f64::consts::SQRT_2)));
    for i in 0..PARTS {
        for j in 0..PARTS {
            let s = (i as f64 + 0.5) / PARTS as f64 - 0.5;
            let t = (j as f64 + 0.5) / PARTS as f64 - 0.5;
            let (pu, pv) = project(
                hom,
                x + s * config.landmark_size_css,
                y + t * config.landmark_size_css,
            );
            let gx: Vec<f64> = (x0..=x1)
                .map(|px| cdf(px as f64 + 0.5 - pu) - cdf(px as f64 - 0.5 - pu))
                .collect();
            for py in y0..=y1 {
                let gy = cdf(py as f64 + 0.5 - pv) - cdf(py as f64 - 0.5 - pv);
                let row = py as usize * wu;
                for (k, px) in (x0..=x1).enumerate() {
                    field[row + px as usize] += (weight * gx[k] * gy) as f32;
                }
            }
        }
    }
}

fn polygon_area(poly: &[(f64, f64)]) -> f64 {
    let mut area = 0.0;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        area += a.0 * b.1 - b.0 * a.1;
    }
    (area / 2.0).abs()
}

/// The error function (Abramowitz & Stegun 7.1.26, |error| < 1.5e-7).
fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let y = 1.0 - poly * (-x * x).exp();
    if x >= 0.0 { y } else { -y }
}

/// A standard normal deviate (Box–Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn segment_distance(p: (f64, f64), a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p.0 - a[0]) * dx + (p.1 - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p.0 - a[0] - t * dx).hypot(p.1 - a[1] - t * dy)
}

/// Area of the convex polygon `quad` inside the unit pixel centred at (x, y)
/// (Sutherland–Hodgman against the pixel's four edges).
fn clipped_area(quad: &[(f64, f64); 4], x: f64, y: f64) -> f64 {
    let mut poly: Vec<(f64, f64)> = quad.to_vec();
    // Each edge: keep points with s·(coordinate) ≤ limit.
    let edges = [
        (0usize, -1.0, -(x - 0.5)),
        (0, 1.0, x + 0.5),
        (1, -1.0, -(y - 0.5)),
        (1, 1.0, y + 0.5),
    ];
    for (axis, sign, limit) in edges {
        let coord = |p: &(f64, f64)| sign * if axis == 0 { p.0 } else { p.1 };
        let mut next = Vec::with_capacity(poly.len() + 2);
        for i in 0..poly.len() {
            let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
            let (ca, cb) = (coord(&a), coord(&b));
            if ca <= limit {
                next.push(a);
            }
            if (ca <= limit) != (cb <= limit) {
                let t = (limit - ca) / (cb - ca);
                next.push((a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1)));
            }
        }
        poly = next;
        if poly.is_empty() {
            return 0.0;
        }
    }
    polygon_area(&poly)
}

/// Separable Gaussian blur of a w×h field (edges clamped).
fn blur(src: &[f32], w: usize, h: usize, sigma: f64) -> Vec<f32> {
    let r = (3.0 * sigma).ceil() as i64;
    let kernel: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let sum: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / sum).collect();
    let rows = blur_pass(src, w, h, &kernel, r, true);
    blur_pass(&rows, w, h, &kernel, r, false)
}

/// One pass of [`blur`]: along rows (`along_x`) or along columns.
fn blur_pass(src: &[f32], w: usize, h: usize, kernel: &[f32], r: i64, along_x: bool) -> Vec<f32> {
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (k, kv) in kernel.iter().enumerate() {
                let offset = k as i64 - r;
                let at = if along_x {
                    y * w + (x as i64 + offset).clamp(0, w as i64 - 1) as usize
                } else {
                    (y as i64 + offset).clamp(0, h as i64 - 1) as usize * w + x
                };
                acc += kv * src[at];
            }
            out[y * w + x] = acc;
        }
    }
    out
}

/// The simulated camera as a frame source: each capture renders the cell with
/// the next seed and stamps the current time.
#[derive(Debug, Clone)]
pub struct SimCamera {
    cell: Cell,
    config: SimCameraConfig,
    captures: u64,
}

impl SimCamera {
    /// A simulated camera looking at `cell` from its capture pose.
    pub fn new(cell: Cell, config: SimCameraConfig) -> Self {
        Self {
            cell,
            config,
            captures: 0,
        }
    }
}

impl FrameSource for SimCamera {
    fn describe(&self) -> String {
        format!(
            "simulated {}×{} RGB-D camera",
            self.cell.intrinsics.width, self.cell.intrinsics.height
        )
    }

    fn capture(&mut self) -> Result<Frame, CameraError> {
        let seed = self.config.seed.wrapping_add(self.captures);
        self.captures += 1;
        let mut frame = render(&self.cell, &self.config, seed);
        frame.captured_at = SystemTime::now();
        Ok(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn homography_agrees_with_the_cell() {
        let cell = Cell::paper();
        let h = page_to_image(&cell);
        for l in &cell.layout.landmarks {
            let (u, v, _) = cell.image_of_page_point(l.x, l.y).unwrap();
            let (hu, hv) = project(&h, l.x, l.y);
            assert!((u - hu).abs() < 1e-9 && (v - hv).abs() < 1e-9);
        }
    }

    #[test]
    fn clipped_area_is_exact() {
        let sq = [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)];
        assert!((clipped_area(&sq, 0.0, 0.0) - 1.0).abs() < 1e-12);
        assert!((clipped_area(&sq, 0.5, 0.0) - 0.5).abs() < 1e-12);
        assert!(clipped_area(&sq, 2.0, 0.0).abs() < 1e-12);
    }

    #[test]
    fn clipped_areas_of_a_small_square_have_its_centroid() {
        for (cu, cv) in [(133.25, 111.81), (10.5, 7.0), (3.93, 4.41), (7.49, 2.51)] {
            let s = 0.65 / 2.0;
            let quad = [
                (cu - s, cv - s),
                (cu + s, cv - s),
                (cu + s, cv + s),
                (cu - s, cv + s),
            ];
            let (mut a, mut ax, mut ay) = (0.0, 0.0, 0.0);
            for y in (cv as i64 - 2)..=(cv as i64 + 2) {
                for x in (cu as i64 - 2)..=(cu as i64 + 2) {
                    let area = clipped_area(&quad, x as f64, y as f64);
                    a += area;
                    ax += area * x as f64;
                    ay += area * y as f64;
                }
            }
            assert!((a - 0.65 * 0.65).abs() < 1e-9, "area {a}");
            // The area-weighted pixel centres are not the square's centre (pixel
            // sampling), but within a quarter pixel of it.
            assert!(
                (ax / a - cu).abs() < 0.25 && (ay / a - cv).abs() < 0.25,
                "({}, {})",
                ax / a,
                ay / a
            );
        }
    }

    #[test]
    fn depth_image_is_the_tablet_plane() {
        let cell = Cell::paper();
        let frame = render(&cell, &SimCameraConfig::noiseless(), 0);
        for l in &cell.layout.landmarks {
            let (u, v, z) = cell.image_of_page_point(l.x, l.y).unwrap();
            let d = frame.depth_mm(u.round() as u32, v.round() as u32).unwrap();
            // Rounding to the pixel moves ≤ 0.7 px along a 12° tilt (< 0.1 mm),
            // plus half a depth unit.
            assert!((d - z).abs() < 0.2, "landmark {}: {d} vs {z}", l.id);
        }
    }

    #[test]
    fn same_seed_same_frame() {
        let cell = Cell::paper();
        let config = SimCameraConfig::default();
        assert_eq!(render(&cell, &config, 7), render(&cell, &config, 7));
        assert_ne!(
            render(&cell, &config, 7).colour,
            render(&cell, &config, 8).colour
        );
    }
}
