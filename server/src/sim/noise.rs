//! The simulated cell's error sources, explicit and seeded: what makes simulated
//! data look like a real cell's. Pure: configuration, the error models as
//! functions of their inputs, and the frame post-processing; the running cell
//! ([`crate::sim::world`]) decides when to apply them.
//!
//! Random errors (on by default, sized like the paper's cell):
//! - depth noise per depth pixel (the SR300's), mm;
//! - camera sensor noise (grey levels) and an extra blob-centre jitter, image px;
//! - the operator's jog error: where the pen lands around the landmark, CSS px
//!   (the paper's Table 2 Δ column: a few px);
//! - robot repeatability: each move settles within ± this many mm per axis.
//!
//! Systematic errors (off by default): things the fitted models do not contain,
//! so that stage 2 has something real to correct and the gap to a real cell can
//! be studied:
//! - a depth scale bias (the depth reads (1 + bias) × the true depth);
//! - radial lens distortion (k1, k2 on normalised image coordinates);
//! - a smooth robot positioning error over the workspace (a sum of sines of the
//!   commanded position, amplitude in mm, wavelength in mm).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::camera::Frame;
use crate::geometry::{DensoPose, Intrinsics};

/// Every error source of the simulated cell, with its seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseConfig {
    /// Seeds every random stream of the cell (camera, operator, robot).
    pub seed: u64,
    /// Standard deviation of each depth pixel, mm.
    pub depth_noise_mm: f64,
    /// Fraction of depth pixels that read "no depth".
    pub depth_dropout: f64,
    /// Standard deviation of the camera's sensor noise, grey levels (0–255).
    pub sensor_noise_grey: f64,
    /// Standard deviation of an extra shift of each landmark's blob centre per
    /// capture, image px per axis (what the optics and the screen's sub-pixel
    /// structure add to the sensor noise).
    pub blob_jitter_px: f64,
    /// Standard deviation of where the operator's jog puts the pen around the
    /// landmark, CSS px per axis.
    pub jog_error_css_px: f64,
    /// Each move settles within ± this many mm of its target, per axis
    /// (uniform); DENSO VS-series arms are specified at ±0.02 mm.
    pub repeatability_mm: f64,
    /// Depth reads (1 + this) × the true depth. Systematic; 0 = off.
    pub depth_scale_bias: f64,
    /// Radial lens distortion k1 on normalised coordinates. Systematic; 0 = off.
    pub radial_k1: f64,
    /// Radial lens distortion k2. Systematic; 0 = off.
    pub radial_k2: f64,
    /// Amplitude of the smooth robot positioning error, mm. Systematic; 0 = off.
    pub robot_error_mm: f64,
    /// Wavelength of the smooth robot positioning error over the workspace, mm.
    pub robot_error_wavelength_mm: f64,
}

impl Default for NoiseConfig {
    /// The paper-like cell: SR300 depth noise, 8-bit sensor noise, a small blob
    /// jitter, a few px of jog error, ±0.02 mm repeatability, no systematic error.
    fn default() -> Self {
        Self {
            seed: 7,
            depth_noise_mm: 0.5,
            depth_dropout: 0.02,
            sensor_noise_grey: 1.5,
            blob_jitter_px: 0.1,
            jog_error_css_px: 2.5,
            repeatability_mm: 0.02,
            depth_scale_bias: 0.0,
            radial_k1: 0.0,
            radial_k2: 0.0,
            robot_error_mm: 0.0,
            robot_error_wavelength_mm: 400.0,
        }
    }
}

impl NoiseConfig {
    /// No error at all (the renderer's blur and 8-bit quantisation stay).
    pub fn none() -> Self {
        Self {
            depth_noise_mm: 0.0,
            depth_dropout: 0.0,
            sensor_noise_grey: 0.0,
            blob_jitter_px: 0.0,
            jog_error_css_px: 0.0,
            repeatability_mm: 0.0,
            ..Self::default()
        }
    }

    /// The default random errors plus a set of systematic ones: +0.5 % depth
    /// scale, k1 = 0.05, a 0.5 mm positioning error over 400 mm.
    pub fn with_systematic() -> Self {
        Self {
            depth_scale_bias: 0.005,
            radial_k1: 0.05,
            robot_error_mm: 0.5,
            ..Self::default()
        }
    }

    /// A seed for one named stream, so that streams do not share numbers.
    pub fn stream_seed(&self, stream: u64) -> u64 {
        // SplitMix64's increment keeps neighbouring seeds far apart.
        self.seed
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(stream)
    }

    /// Checks that every figure is a finite, non-negative number where it must be.
    ///
    /// # Errors
    /// A sentence naming the field.
    pub fn validate(&self) -> Result<(), String> {
        let non_negative = [
            ("depth_noise_mm", self.depth_noise_mm),
            ("sensor_noise_grey", self.sensor_noise_grey),
            ("blob_jitter_px", self.blob_jitter_px),
            ("jog_error_css_px", self.jog_error_css_px),
            ("repeatability_mm", self.repeatability_mm),
            ("robot_error_mm", self.robot_error_mm),
        ];
        for (name, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("noise {name} must be a number ≥ 0, not {v}"));
            }
        }
        if !(0.0..1.0).contains(&self.depth_dropout) {
            return Err(format!(
                "noise depth_dropout must be in [0, 1), not {}",
                self.depth_dropout
            ));
        }
        for (name, v) in [
            ("depth_scale_bias", self.depth_scale_bias),
            ("radial_k1", self.radial_k1),
            ("radial_k2", self.radial_k2),
        ] {
            if !v.is_finite() {
                return Err(format!("noise {name} must be a finite number, not {v}"));
            }
        }
        if !(self.robot_error_wavelength_mm.is_finite() && self.robot_error_wavelength_mm > 0.0) {
            return Err(format!(
                "noise robot_error_wavelength_mm must be positive, not {}",
                self.robot_error_wavelength_mm
            ));
        }
        Ok(())
    }
}

/// Stream ids for [`NoiseConfig::stream_seed`].
pub mod stream {
    /// The camera's renderer and blob jitter.
    pub const CAMERA: u64 = 1;
    /// The operator's jog errors.
    pub const OPERATOR: u64 = 2;
    /// The robot's repeatability.
    pub const REPEATABILITY: u64 = 3;
    /// The smooth positioning error's directions and phases.
    pub const POSITIONING: u64 = 4;
}

/// A standard normal deviate (Box–Muller).
pub fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The robot's smooth positioning error: where the flange really is minus where
/// the controller believes it is, as a function of the commanded position. Three
/// sines per axis along seeded directions; zero amplitude gives zero error.
#[derive(Debug, Clone, PartialEq)]
pub struct PositioningError {
    amplitude_mm: f64,
    /// Per output axis: (wave vector rad/mm, phase rad), three terms each.
    terms: [[([f64; 3], f64); 3]; 3],
}

impl PositioningError {
    /// The field of `config` (amplitude, wavelength, seed).
    pub fn new(config: &NoiseConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(config.stream_seed(stream::POSITIONING));
        let k = std::f64::consts::TAU / config.robot_error_wavelength_mm;
        let mut terms = [[([0.0; 3], 0.0); 3]; 3];
        for axis in &mut terms {
            for term in axis.iter_mut() {
                let d = [gaussian(&mut rng), gaussian(&mut rng), gaussian(&mut rng)];
                let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-12);
                let phase = rng.random::<f64>() * std::f64::consts::TAU;
                *term = ([k * d[0] / n, k * d[1] / n, k * d[2] / n], phase);
            }
        }
        Self {
            amplitude_mm: config.robot_error_mm,
            terms,
        }
    }

    /// The error at commanded position `p` (mm), mm per axis. Each axis's sum
    /// of three unit sines is scaled so its RMS over the workspace is the
    /// amplitude.
    pub fn at(&self, p: [f64; 3]) -> [f64; 3] {
        if self.amplitude_mm == 0.0 {
            return [0.0; 3];
        }
        // Three independent unit sines have RMS sqrt(3/2).
        let scale = self.amplitude_mm / 1.5f64.sqrt();
        let mut e = [0.0; 3];
        for (axis, terms) in self.terms.iter().enumerate() {
            e[axis] = scale
                * terms
                    .iter()
                    .map(|(k, phase)| (k[0] * p[0] + k[1] * p[1] + k[2] * p[2] + phase).sin())
                    .sum::<f64>();
        }
        e
    }

    /// The pose the flange really has when the controller reports `reported`,
    /// with an extra settling `offset` (repeatability), mm.
    pub fn physical(&self, reported: &DensoPose, offset: [f64; 3]) -> DensoPose {
        let e = self.at([reported.x, reported.y, reported.z]);
        DensoPose {
            x: reported.x + e[0] + offset[0],
            y: reported.y + e[1] + offset[1],
            z: reported.z + e[2] + offset[2],
            ..*reported
        }
    }

    /// The pose to command so that the flange really reaches `wanted` (what an
    /// operator does by eye): a few fixed-point steps, exact for a smooth field
    /// much smaller than its wavelength.
    pub fn command_for(&self, wanted: &DensoPose) -> DensoPose {
        let mut cmd = *wanted;
        for _ in 0..6 {
            let e = self.at([cmd.x, cmd.y, cmd.z]);
            cmd.x = wanted.x - e[0];
            cmd.y = wanted.y - e[1];
            cmd.z = wanted.z - e[2];
        }
        cmd
    }
}

/// One settling offset within ± `r` mm per axis.
pub fn settling_offset(rng: &mut ChaCha8Rng, r: f64) -> [f64; 3] {
    if r == 0.0 {
        return [0.0; 3];
    }
    [
        rng.random_range(-r..=r),
        rng.random_range(-r..=r),
        rng.random_range(-r..=r),
    ]
}

/// Applies the camera's systematic errors to a rendered (ideal) frame: the depth
/// scale bias, then radial distortion of both images (the renderer draws an
/// ideal pinhole camera; a real lens bends rays away from it).
pub fn distort_frame(frame: &mut Frame, config: &NoiseConfig) {
    if config.depth_scale_bias != 0.0 {
        let s = 1.0 + config.depth_scale_bias;
        for p in frame.depth.pixels_mut() {
            if p.0[0] != 0 {
                p.0[0] = (f64::from(p.0[0]) * s).round().clamp(1.0, 65535.0) as u16;
            }
        }
    }
    if config.radial_k1 != 0.0 || config.radial_k2 != 0.0 {
        radial_remap(frame, config.radial_k1, config.radial_k2);
    }
}

/// Where an ideal (undistorted) pixel appears through a lens with (k1, k2).
pub fn distort_point(i: &Intrinsics, (u, v): (f64, f64), k1: f64, k2: f64) -> (f64, f64) {
    let (x, y) = ((u - i.cx) / i.fx, (v - i.cy) / i.fy);
    let r2 = x * x + y * y;
    let f = 1.0 + k1 * r2 + k2 * r2 * r2;
    (i.cx + i.fx * x * f, i.cy + i.fy * y * f)
}

/// The ideal pixel that a lens with (k1, k2) shows at distorted pixel (u, v)
/// (fixed-point inversion; exact to well below a pixel for |k| < 0.3).
pub fn undistort_point(i: &Intrinsics, (u, v): (f64, f64), k1: f64, k2: f64) -> (f64, f64) {
    let (xd, yd) = ((u - i.cx) / i.fx, (v - i.cy) / i.fy);
    let (mut x, mut y) = (xd, yd);
    for _ in 0..10 {
        let r2 = x * x + y * y;
        let f = 1.0 + k1 * r2 + k2 * r2 * r2;
        x = xd / f;
        y = yd / f;
    }
    (i.cx + i.fx * x, i.cy + i.fy * y)
}

fn radial_remap(frame: &mut Frame, k1: f64, k2: f64) {
    let (w, h) = frame.colour.dimensions();
    let src_c = frame.colour.clone();
    let src_d = frame.depth.clone();
    let i = frame.intrinsics;
    for y in 0..h {
        for x in 0..w {
            let (su, sv) = undistort_point(&i, (f64::from(x), f64::from(y)), k1, k2);
            // Colour: bilinear per channel; outside the ideal image: the
            // bezel's dark grey.
            let (x0, y0) = (su.floor(), sv.floor());
            let (fx, fy) = (su - x0, sv - y0);
            let level = |xx: f64, yy: f64, c: usize| -> f64 {
                if xx < 0.0 || yy < 0.0 || xx >= f64::from(w) || yy >= f64::from(h) {
                    20.0
                } else {
                    f64::from(src_c.get_pixel(xx as u32, yy as u32).0[c])
                }
            };
            let rgb = [0, 1, 2].map(|c| {
                let g = level(x0, y0, c) * (1.0 - fx) * (1.0 - fy)
                    + level(x0 + 1.0, y0, c) * fx * (1.0 - fy)
                    + level(x0, y0 + 1.0, c) * (1.0 - fx) * fy
                    + level(x0 + 1.0, y0 + 1.0, c) * fx * fy;
                g.round().clamp(0.0, 255.0) as u8
            });
            frame.colour.put_pixel(x, y, image::Rgb(rgb));
            // Depth: nearest (averaging across a dropout would invent depths).
            let (nx, ny) = (su.round(), sv.round());
            let d = if nx < 0.0 || ny < 0.0 || nx >= f64::from(w) || ny >= f64::from(h) {
                0
            } else {
                src_d.get_pixel(nx as u32, ny as u32).0[0]
            };
            frame.depth.put_pixel(x, y, image::Luma([d]));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positioning_error_is_off_by_default_and_smooth_when_on() {
        let off = PositioningError::new(&NoiseConfig::default());
        assert_eq!(off.at([300.0, 0.0, 200.0]), [0.0; 3]);
        let on = PositioningError::new(&NoiseConfig::with_systematic());
        let a = on.at([300.0, 0.0, 200.0]);
        let b = on.at([301.0, 0.0, 200.0]);
        let size = a.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!(size > 0.0 && size < 3.0, "{a:?}");
        // 1 mm along the workspace changes it by a small fraction of the amplitude.
        let step = (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt();
        assert!(step < 0.02, "step {step}");
    }

    #[test]
    fn commanding_for_a_pose_cancels_the_positioning_error() {
        let e = PositioningError::new(&NoiseConfig::with_systematic());
        let wanted = DensoPose::downward(320.0, -40.0, 150.0, 30.0);
        let cmd = e.command_for(&wanted);
        let real = e.physical(&cmd, [0.0; 3]);
        assert!((real.x - wanted.x).abs() < 1e-6 && (real.y - wanted.y).abs() < 1e-6);
        assert!((real.z - wanted.z).abs() < 1e-6);
    }

    #[test]
    fn distortion_round_trips() {
        let i = Intrinsics::PAPER_SR300;
        for p in [(10.0, 20.0), (320.0, 240.0), (600.0, 450.0)] {
            let d = distort_point(&i, p, 0.08, -0.02);
            let back = undistort_point(&i, d, 0.08, -0.02);
            assert!((back.0 - p.0).abs() < 1e-3 && (back.1 - p.1).abs() < 1e-3);
        }
    }

    #[test]
    fn settling_stays_within_the_repeatability() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..1000 {
            let o = settling_offset(&mut rng, 0.02);
            assert!(o.iter().all(|v| v.abs() <= 0.02));
        }
    }

    #[test]
    fn validation_names_the_field() {
        let bad = NoiseConfig {
            jog_error_css_px: -1.0,
            ..NoiseConfig::default()
        };
        assert!(bad.validate().unwrap_err().contains("jog_error_css_px"));
        assert!(NoiseConfig::default().validate().is_ok());
    }
}
