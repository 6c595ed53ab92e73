//! The simulated camera: what the hand camera sees of the cell's tablet. A
//! [`Scene`] is rendered once per camera pose (the screen, the light, each
//! landmark's dip apart); a frame of it is the scene with the landmarks the
//! page shows at that moment and fresh sensor noise. [`SimCamera`] is the
//! scene as a [`FrameSource`]; the running cell's camera (`sim::world`) takes
//! what its simulated tablet shows into account.
//!
//! # The screen is a real LCD
//! Every device pixel is three sub-pixel stripes, red, green and blue from left
//! to right, with a black matrix between them and between the rows, at the
//! panel's pitch (`cell.screen.ppi`; 0.095 mm on a Surface Pro 7, about a
//! third of a camera pixel at the capture distance). A landmark turns the
//! sub-pixels of its device pixels dark (`landmark_reflectance` of the light
//! stays: reflection and leakage).
//!
//! # The optics
//! The whole blur (`blur_sigma_px`: focus, lens, the sensor's cross-talk)
//! happens in front of the sampling, as in a camera: the light reaching a
//! pixel is already spread, so a landmark's image is a smooth spot whose
//! centre the samples carry to a small fraction of a pixel. A lens's point
//! spread is not one Gaussian, though: it has a sharp core, and the part of the
//! light in it (`sharp_fraction`, at `sharp_sigma_px`) passes the panel's
//! stripes, which each pixel integrates over its sensitive area (`pixel_fill`)
//! and the sampling folds into low-frequency colour moiré. There is no blur
//! after the sensor: a blur of the samples would smooth the moiré and the
//! pixel grid alike, which no camera does to the scene's detail. The
//! rendering follows that order: the screen's emission as a Fourier series of
//! the sub-pixel pattern, each harmonic attenuated by the point spread's and
//! the pixel's transfer function at its local frequency (perspective
//! included) and evaluated at the pixel centres — which is the sampling,
//! aliasing and all; each landmark as the sub-pixel stripes it turns off,
//! split into parts whose light is integrated over the pixels through the
//! same point spread.
//!
//! On top: vignetting and a light gradient, a glare spot (a lamp reflected on
//! the glass, added light), the D4xx emitter's dot pattern (infrared leaking
//! into the colour sensor, strongest in red, speckled), dark specks and bars
//! in front of the screen (dust, the pen), sensor noise per channel (8-bit).
//! Depth: the tablet plane along the optical axis, SR300-like noise, random
//! dropouts and optional holes. All randomness comes from seeded ChaCha8
//! streams, so a seed gives the same frame.

use std::time::SystemTime;

use image::{ImageBuffer, RgbImage};
use nalgebra::{Matrix3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::camera::{CameraError, DepthImage, Frame, FrameSource};
use crate::geometry::Intrinsics;
use crate::numeric::erf;
use crate::sim::cell::Cell;
use crate::vision::{Pages, Plan};

mod artefacts;
mod optics;

use artefacts::*;
use optics::*;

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

/// A lamp reflected on the screen's glass: light added to every channel, a
/// Gaussian profile (it may saturate the sensor).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Glare {
    /// Centre, px.
    pub u: f64,
    /// Centre, px.
    pub v: f64,
    /// Standard deviation of the profile, px.
    pub radius_px: f64,
    /// Light added at the centre, grey levels.
    pub level: f64,
}

/// The sub-pixel structure of the LCD: three stripes per device pixel (red,
/// green, blue from left to right, each centred in its third), the black
/// matrix around them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Panel {
    /// Width of a sub-pixel's opening, fraction of the device pixel pitch (a
    /// third at most).
    pub stripe_width: f64,
    /// Height of a sub-pixel's opening, fraction of the pitch.
    pub row_height: f64,
}

impl Default for Panel {
    /// A high-density IPS panel: openings of 0.25 × 0.84 pitch (the black
    /// matrix takes a quarter of each third and a sixth of each row).
    fn default() -> Self {
        Self {
            stripe_width: 0.25,
            row_height: 0.84,
        }
    }
}

/// The RealSense D4xx's infrared projector, seen by the colour sensor: a fixed
/// pattern of dots (it moves with the camera), each speckled (exponential
/// brightness, as laser speckle is), added light strongest in red.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Emitter {
    /// Dots per 1000 image px².
    pub dots_per_kpx: f64,
    /// Mean brightness of a dot's peak in the red channel, grey levels.
    pub level: f64,
    /// The pattern (the projector's, not the frame's, so it stays between
    /// frames).
    pub seed: u64,
}

impl Default for Emitter {
    fn default() -> Self {
        Self {
            dots_per_kpx: 12.0,
            level: 6.0,
            seed: 405,
        }
    }
}

/// How much of the emitter's infrared each colour channel sees.
const EMITTER_CHANNELS: [f64; 3] = [1.0, 0.4, 0.3];

/// How the simulated camera renders.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimCameraConfig {
    /// Seed of the first capture's noise (each later capture adds one).
    pub seed: u64,
    /// The page's size, CSS px (the Surface Pro 7 at 200 %: 1368 × 912).
    pub page_size_css: [f64; 2],
    /// Side of each landmark's square, CSS px (the page draws 1 by default);
    /// drawn as the nearest whole number of device px, as the page does.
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
    /// The camera's blur in front of the sensor, Gaussian sigma in px (0:
    /// none). The pixel's own area comes on top.
    pub blur_sigma_px: f64,
    /// The fraction of the light in the point spread's sharp core (the rest
    /// spreads over `blur_sigma_px`): what lets the panel's stripes reach the
    /// sensor as moiré.
    pub sharp_fraction: f64,
    /// Gaussian sigma of that sharp core, px (0: below the pixel's size, the
    /// pixel's area alone spreads it).
    pub sharp_sigma_px: f64,
    /// Width of a sensor pixel's light-sensitive area, fraction of its pitch.
    pub pixel_fill: f64,
    /// The LCD's sub-pixel structure; `None`: an even white surface.
    pub panel: Option<Panel>,
    /// Lamps reflected on the glass.
    pub glare: Vec<Glare>,
    /// The D4xx infrared emitter, when it is on.
    pub emitter: Option<Emitter>,
    /// Sensor noise, Gaussian sigma in grey levels per channel (0: none).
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
    /// Frames per second of the running cell's camera (0: a frame whenever
    /// asked).
    pub frame_rate_hz: f64,
    /// Exposure time of a frame, ms: a page that changes during it shows
    /// blended.
    pub exposure_ms: f64,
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
            sharp_fraction: 0.05,
            sharp_sigma_px: 0.0,
            pixel_fill: 0.9,
            panel: Some(Panel::default()),
            glare: Vec::new(),
            emitter: None,
            noise_sigma: 1.5,
            depth_scale_mm: 0.125,
            depth_noise_mm: 0.5,
            depth_dropout: 0.02,
            specks: Vec::new(),
            bars: Vec::new(),
            depth_holes: Vec::new(),
            frame_rate_hz: 30.0,
            exposure_ms: 20.0,
        }
    }
}

impl SimCameraConfig {
    /// The default rendering without any noise (the screen's structure, blur
    /// and 8-bit quantisation stay).
    pub fn noiseless() -> Self {
        Self {
            noise_sigma: 0.0,
            depth_noise_mm: 0.0,
            depth_dropout: 0.0,
            ..Self::default()
        }
    }

    /// The point spread in front of the sensor and the pixel's area.
    fn optics(&self) -> Optics {
        Optics {
            sigma: self.blur_sigma_px.max(0.0),
            sharp_sigma: self.sharp_sigma_px.max(0.0),
            sharp: self.sharp_fraction.clamp(0.0, 1.0),
            fill: self.pixel_fill.clamp(0.05, 1.0),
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

/// Renders the frame the camera takes at the capture pose with every landmark
/// drawn, with noise from `seed`.
pub fn render(cell: &Cell, config: &SimCameraConfig, seed: u64) -> Frame {
    let scene = Scene::new(cell, config, &[]);
    scene.frame(&scene.all_drawn(), seed)
}

/// A coded capture of `scene` as the daemon takes it, without the timing:
/// `frames_per_page` frames of each page of `plan` (the scene's layout's),
/// noise seeded from `seed` on.
pub fn coded_pages(scene: &Scene, plan: &Plan, frames_per_page: u32, seed: u64) -> Pages {
    let mut pages = Pages::new(plan, scene.intrinsics, scene.depth_scale_mm);
    let mut n = seed;
    for page in 0..plan.pages.len() {
        let drawn: Vec<f32> = (0..scene.landmarks())
            .map(|k| f32::from(u8::from(plan.drawn(page, k))))
            .collect();
        for _ in 0..frames_per_page {
            let frame = scene.frame(&drawn, n);
            n = n.wrapping_add(1);
            pages
                .add(page, &frame.colour, &frame.depth)
                .expect("the scene's frames fit its pages");
        }
    }
    pages
}

/// One landmark's dip: the light it takes away from each channel when drawn,
/// on a patch of the image, grey levels, RGB interleaved.
#[derive(Debug, Clone, PartialEq)]
struct Sprite {
    x0: usize,
    y0: usize,
    w: usize,
    h: usize,
    rgb: Vec<f32>,
}

/// What the camera sees from one pose, before the page chooses its landmarks
/// and before the sensor's noise: the blank page and each landmark's dip.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    intrinsics: Intrinsics,
    /// The picture with no landmark drawn, grey levels, RGB interleaved.
    blank: Vec<f32>,
    /// Each landmark's dip, in the layout's order.
    dips: Vec<Sprite>,
    /// Noise-free depth along the optical axis, mm (0: no depth).
    depth_mm: Vec<f32>,
    noise_sigma: f64,
    depth_scale_mm: f64,
    depth_noise_mm: f64,
    depth_dropout: f64,
    depth_holes: Vec<DepthHole>,
}

impl Scene {
    /// Renders the scene the camera sees at the cell's capture pose. `jitter`
    /// moves each landmark's image by (du, dv) px (layout order; shorter: the
    /// rest stay).
    pub fn new(cell: &Cell, config: &SimCameraConfig, jitter: &[(f64, f64)]) -> Self {
        let intr = cell.intrinsics;
        let (w, h) = (intr.width as usize, intr.height as usize);
        let hom = page_to_image(cell);
        let inv = hom.try_inverse().unwrap_or_else(Matrix3::identity);
        let dpr = cell.screen.device_pixel_ratio.max(1e-6);
        // Device px → image px, and back.
        let dev = hom * Matrix3::new(1.0 / dpr, 0.0, 0.0, 0.0, 1.0 / dpr, 0.0, 0.0, 0.0, 1.0);
        let dev_inv = dev.try_inverse().unwrap_or_else(Matrix3::identity);
        let optics = config.optics();
        let [page_w, page_h] = config.page_size_css;
        let half_diag = (w as f64 / 2.0).hypot(h as f64 / 2.0);
        let light = |u: f64, v: f64| -> f64 {
            let rho = (u - w as f64 / 2.0).hypot(v - h as f64 / 2.0) / half_diag;
            config.white_level
                * (1.0 - config.vignetting * rho * rho)
                * (1.0 + config.light_gradient * (u / w as f64 - 0.5))
        };

        // The blank page.
        let emission = config
            .panel
            .map(|p| panel_emission(&dev_inv, (w, h), &p, optics));
        let mut blank = vec![0f32; 3 * w * h];
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (x as f64, y as f64);
                let (px, py) = project(&inv, u, v);
                let on_page = (0.0..=page_w).contains(&px) && (0.0..=page_h).contains(&py);
                let i = y * w + x;
                for c in 0..3 {
                    blank[3 * i + c] = if on_page {
                        let e = emission.as_ref().map_or(1.0, |e| e[3 * i + c]);
                        (light(u, v) * f64::from(e)) as f32
                    } else {
                        config.bezel_level as f32
                    };
                }
            }
        }

        // Each landmark's dip.
        let loss = (1.0 - config.landmark_reflectance).clamp(0.0, 1.0);
        let n_dev = (config.landmark_size_css * dpr).round().max(1.0);
        let mut dips: Vec<Sprite> = cell
            .layout
            .landmarks
            .iter()
            .enumerate()
            .map(|(k, l)| {
                let shift = jitter.get(k).copied().unwrap_or((0.0, 0.0));
                landmark_dip(
                    &dev,
                    (l.x * dpr, l.y * dpr),
                    n_dev,
                    shift,
                    (w, h),
                    config.panel.as_ref(),
                    optics,
                    &|u, v| light(u, v) * loss,
                )
            })
            .collect();

        // Added light: the glare and the emitter's dots.
        for g in &config.glare {
            add_glare(&mut blank, (w, h), g);
        }
        if let Some(e) = &config.emitter {
            add_emitter(&mut blank, (w, h), e, config.blur_sigma_px.max(0.3));
        }

        // Things in front of the screen take light away from everything.
        let occlusion = occlusion(config, (w, h));
        if let Some(occ) = &occlusion {
            for (i, o) in occ.iter().enumerate() {
                for c in 0..3 {
                    blank[3 * i + c] *= o;
                }
            }
            for s in &mut dips {
                for sy in 0..s.h {
                    for sx in 0..s.w {
                        let o = occ[(s.y0 + sy) * w + s.x0 + sx];
                        for c in 0..3 {
                            s.rgb[3 * (sy * s.w + sx) + c] *= o;
                        }
                    }
                }
            }
        }

        Self {
            intrinsics: intr,
            blank,
            dips,
            depth_mm: plane_depth(cell, (w, h)),
            noise_sigma: config.noise_sigma,
            depth_scale_mm: config.depth_scale_mm,
            depth_noise_mm: config.depth_noise_mm,
            depth_dropout: config.depth_dropout,
            depth_holes: config.depth_holes.clone(),
        }
    }

    /// How many landmarks the scene knows (the cell's layout).
    pub fn landmarks(&self) -> usize {
        self.dips.len()
    }

    /// Every landmark drawn fully.
    pub fn all_drawn(&self) -> Vec<f32> {
        vec![1.0; self.dips.len()]
    }

    /// The noise-free picture with landmark k drawn at strength `drawn[k]`
    /// (1: drawn for the whole exposure, 0: not drawn; missing entries: 0),
    /// grey levels, RGB interleaved.
    pub fn picture(&self, drawn: &[f32]) -> Vec<f32> {
        let mut out = self.blank.clone();
        let w = self.intrinsics.width as usize;
        for (s, &a) in self.dips.iter().zip(drawn) {
            if a == 0.0 {
                continue;
            }
            for sy in 0..s.h {
                let row = 3 * ((s.y0 + sy) * w + s.x0);
                let src = &s.rgb[3 * sy * s.w..3 * (sy + 1) * s.w];
                for (o, d) in out[row..row + 3 * s.w].iter_mut().zip(src) {
                    *o -= a * d;
                }
            }
        }
        out
    }

    /// A frame: [`Scene::picture`] with the sensor's noise from `seed`,
    /// quantised to 8 bits, and a noisy depth image.
    pub fn frame(&self, drawn: &[f32], seed: u64) -> Frame {
        let intr = self.intrinsics;
        let (w, h) = (intr.width, intr.height);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut picture = self.picture(drawn);
        add_gaussian(&mut rng, &mut picture, self.noise_sigma as f32);
        let colour = RgbImage::from_raw(
            w,
            h,
            picture
                .iter()
                .map(|v| v.round().clamp(0.0, 255.0) as u8)
                .collect(),
        )
        .expect("one RGB triple per pixel");

        let mut depth_noise = vec![0f32; self.depth_mm.len()];
        add_gaussian(&mut rng, &mut depth_noise, self.depth_noise_mm as f32);
        let mut depth: DepthImage = ImageBuffer::new(w, h);
        for (i, p) in depth.pixels_mut().enumerate() {
            let (u, v) = ((i % w as usize) as f64, (i / w as usize) as f64);
            let z = f64::from(self.depth_mm[i]);
            let dropped = z <= 0.0
                || rng.random::<f64>() < self.depth_dropout
                || self
                    .depth_holes
                    .iter()
                    .any(|hole| (u - hole.u).hypot(v - hole.v) <= hole.radius_px);
            let z = z + f64::from(depth_noise[i]);
            p.0[0] = if dropped || z <= 0.0 {
                0
            } else {
                (z / self.depth_scale_mm).round().clamp(1.0, 65535.0) as u16
            };
        }
        Frame {
            colour,
            depth,
            depth_scale_mm: self.depth_scale_mm,
            intrinsics: intr,
            captured_at: SystemTime::UNIX_EPOCH,
        }
    }
}

/// The simulated camera as a frame source: every landmark drawn, each capture
/// with the next seed and stamped with the current time.
#[derive(Debug, Clone)]
pub struct SimCamera {
    cell: Cell,
    config: SimCameraConfig,
    scene: Option<Scene>,
    captures: u64,
}

impl SimCamera {
    /// A simulated camera looking at `cell` from its capture pose.
    pub fn new(cell: Cell, config: SimCameraConfig) -> Self {
        Self {
            cell,
            config,
            scene: None,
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
        let scene = self
            .scene
            .get_or_insert_with(|| Scene::new(&self.cell, &self.config, &[]));
        let mut frame = scene.frame(&scene.all_drawn(), seed);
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

    /// With pixels that collect all the light (fill 1) a point's spread over a
    /// row of pixels sums to one, wherever it falls; with gaps between the
    /// sensitive areas it does on average over where it falls (a sharp point
    /// in a gap is lost, one inside counts 1/fill: the sampling that makes
    /// the moiré).
    #[test]
    fn the_point_spread_keeps_the_light() {
        for sigma in [0.0, 0.1, 0.7] {
            let full = Optics {
                sigma,
                sharp_sigma: 0.1,
                sharp: 0.15,
                fill: 1.0,
            };
            for offset in [0.0, 0.31, -0.45] {
                for core in [false, true] {
                    let sum: f64 = (-8..=8)
                        .map(|d| full.spread(f64::from(d) - offset, core))
                        .sum();
                    assert!((sum - 1.0).abs() < 1e-6, "σ {sigma}, core {core}: {sum}");
                }
            }
            let gaps = Optics { fill: 0.9, ..full };
            let mean: f64 = (0..1000)
                .map(|i| {
                    let offset = (f64::from(i) + 0.5) / 1000.0 - 0.5;
                    (-8..=8)
                        .map(|d| gaps.spread(f64::from(d) - offset, false))
                        .sum::<f64>()
                })
                .sum::<f64>()
                / 1000.0;
            assert!((mean - 1.0).abs() < 1e-3, "σ {sigma}: mean {mean}");
        }
    }

    /// A landmark's dip holds exactly the light of the device pixels it turns
    /// off: n² device px of the mean emission, less what a black pixel keeps.
    #[test]
    fn a_landmark_takes_away_the_light_of_its_device_pixels() {
        let cell = Cell::paper();
        let config = SimCameraConfig {
            vignetting: 0.0,
            light_gradient: 0.0,
            // Pixels without gaps keep every part's light (see above).
            pixel_fill: 1.0,
            ..SimCameraConfig::noiseless()
        };
        let scene = Scene::new(&cell, &config, &[]);
        let hom = page_to_image(&cell);
        let l = cell.layout.landmarks[4];
        let (u0, v0) = project(&hom, l.x, l.y);
        let (u1, _) = project(&hom, l.x + 1.0, l.y);
        let (_, v1) = project(&hom, l.x, l.y + 1.0);
        // 1 CSS px² in image px² (the grid is nearly axis-aligned here).
        let css_area = (u1 - u0).abs() * (v1 - v0).abs();
        let s = &scene.dips[4];
        for c in 0..3 {
            let total: f64 = s.rgb.iter().skip(c).step_by(3).map(|&d| f64::from(d)).sum();
            let expected = config.white_level * (1.0 - config.landmark_reflectance) * css_area;
            assert!(
                (total - expected).abs() < 0.03 * expected,
                "channel {c}: {total} vs {expected}"
            );
        }
    }

    /// The sub-pixel stripes alias into moiré: visible in each channel and in
    /// the luma of the detector this project had, and cancelled (all but the
    /// black matrix's rows) when the three channels are weighted equally.
    #[test]
    fn the_panel_shows_as_colour_moire() {
        let cell = Cell::paper();
        let config = SimCameraConfig {
            vignetting: 0.0,
            light_gradient: 0.0,
            ..SimCameraConfig::noiseless()
        };
        let scene = Scene::new(&cell, &config, &[]);
        let blank = scene.picture(&[]);
        // The spread of each combination over the image's centre (on the page).
        let spread = |weights: [f64; 3]| {
            let mut values = Vec::new();
            for y in 140..340 {
                for x in 160..480 {
                    let i = 3 * (y * 640 + x);
                    values.push(
                        (0..3)
                            .map(|c| weights[c] * f64::from(blank[i + c]))
                            .sum::<f64>(),
                    );
                }
            }
            let n = values.len() as f64;
            let mean = values.iter().sum::<f64>() / n;
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt()
        };
        let red = spread([1.0, 0.0, 0.0]);
        let luma = spread([77.0 / 256.0, 150.0 / 256.0, 29.0 / 256.0]);
        let equal = spread([1.0 / 3.0; 3]);
        println!("moiré RMS: red {red:.2}, luma {luma:.2}, equal weights {equal:.2} grey levels");
        // Its size follows the point spread's sharp core (`sharp_fraction`);
        // what lifts the luma detector's threshold above the landmarks is the
        // integration test `issue_18_in_the_luma_the_moire_hides_…`.
        assert!(luma > 0.3, "luma {luma}");
        assert!(red > 1.5 * luma, "red {red} vs luma {luma}");
        assert!(equal < 0.6 * luma, "equal {equal} vs luma {luma}");
    }
}
