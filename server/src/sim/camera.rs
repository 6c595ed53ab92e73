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
use crate::sim::cell::Cell;
use crate::vision::{Pages, Plan};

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

/// The point spread in front of the sensor — a sharp core holding `sharp` of
/// the light and a blur holding the rest, both Gaussian — and the pixel's
/// sensitive area.
#[derive(Debug, Clone, Copy)]
struct Optics {
    /// Gaussian sigma of the blur, px.
    sigma: f64,
    /// Gaussian sigma of the sharp core, px.
    sharp_sigma: f64,
    /// Fraction of the light in the sharp core.
    sharp: f64,
    /// Width of a pixel's sensitive area, px.
    fill: f64,
}

impl Optics {
    /// The point spread and the pixel's area together, as a transfer function
    /// of an image frequency (cycles per px along u and v).
    fn mtf(&self, fu: f64, fv: f64) -> f64 {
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
    fn spread(&self, d: f64, sharp: bool) -> f64 {
        let sigma = if sharp { self.sharp_sigma } else { self.sigma };
        let half = self.fill / 2.0;
        if sigma <= 1e-6 {
            return if d.abs() < half { 1.0 / self.fill } else { 0.0 };
        }
        let s = sigma * std::f64::consts::SQRT_2;
        0.5 * (erf((d + half) / s) - erf((d - half) / s)) / self.fill
    }

    /// How far (px) from a point its spread still reaches a pixel.
    fn reach(&self) -> f64 {
        self.fill / 2.0 + 4.0 * self.sigma.max(self.sharp_sigma) + 1.0
    }
}

/// sin(πx)/(πx).
fn sinc(x: f64) -> f64 {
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
fn openings(panel: Option<&Panel>) -> [(f64, f64, f64, f64); 3] {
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
const MAX_HARMONIC: i32 = 3;
/// A harmonic whose amplitude stays below this fraction of the mean is left out.
const NEGLIGIBLE_HARMONIC: f64 = 1e-4;

/// The panel's emission as the sensor samples it, relative to its mean (1),
/// RGB interleaved. Each channel's emission is a product of two pulse trains
/// (across the stripes, across the rows), so a Fourier series whose term
/// (k, l) has amplitude sinc(k·width)·sinc(l·height); the image of that term
/// near a pixel has the local frequency k∇X + l∇Y (X, Y: device coordinates
/// of the pixel centre), at which the optics pass `mtf` of it.
fn panel_emission(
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
const PARTS_ACROSS: usize = 3;
const PARTS_ALONG: usize = 6;

/// One landmark's dip: the n×n device pixels the
/// page turns dark (starting at round(centre − n/2), as the page does), each
/// sub-pixel opening split into parts whose light the pixels collect through
/// the optics. `light(u, v)` is the light lost per unit of emission there.
#[allow(clippy::too_many_arguments)]
fn landmark_dip(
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

fn add_glare(rgb: &mut [f32], (w, h): (usize, usize), g: &Glare) {
    let r = g.radius_px.max(0.1);
    let reach = 4.0 * r;
    let x0 = (g.u - reach).floor().max(0.0) as usize;
    let y0 = (g.v - reach).floor().max(0.0) as usize;
    let x1 = ((g.u + reach).ceil().max(0.0) as usize).min(w.saturating_sub(1));
    let y1 = ((g.v + reach).ceil().max(0.0) as usize).min(h.saturating_sub(1));
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d2 = (x as f64 - g.u).powi(2) + (y as f64 - g.v).powi(2);
            let add = (g.level * (-d2 / (2.0 * r * r)).exp()) as f32;
            for c in 0..3 {
                rgb[3 * (y * w + x) + c] += add;
            }
        }
    }
}

fn add_emitter(rgb: &mut [f32], (w, h): (usize, usize), e: &Emitter, sigma: f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(e.seed);
    let count = (e.dots_per_kpx.max(0.0) * (w * h) as f64 / 1000.0).round() as usize;
    let reach = (3.0 * sigma).ceil() as i64;
    for _ in 0..count {
        let u = rng.random::<f64>() * w as f64;
        let v = rng.random::<f64>() * h as f64;
        // Laser speckle: exponentially distributed intensity.
        let peak = -e.level * rng.random::<f64>().max(1e-12).ln();
        let (cx, cy) = (u.round() as i64, v.round() as i64);
        for y in (cy - reach).max(0)..=(cy + reach).min(h as i64 - 1) {
            for x in (cx - reach).max(0)..=(cx + reach).min(w as i64 - 1) {
                let d2 = (x as f64 - u).powi(2) + (y as f64 - v).powi(2);
                let a = peak * (-d2 / (2.0 * sigma * sigma)).exp();
                let i = 3 * (y as usize * w + x as usize);
                for (c, k) in EMITTER_CHANNELS.iter().enumerate() {
                    rgb[i + c] += (a * k) as f32;
                }
            }
        }
    }
}

/// The fraction of light the specks and bars leave, blurred like the rest;
/// `None` when there are none.
fn occlusion(config: &SimCameraConfig, (w, h): (usize, usize)) -> Option<Vec<f32>> {
    if config.specks.is_empty() && config.bars.is_empty() {
        return None;
    }
    let mut dark = vec![0f32; w * h];
    let mut supersample =
        |bbox: (f64, f64, f64, f64), inside: &dyn Fn(f64, f64) -> bool, d: f64| {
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
                    dark[y as usize * w + x as usize] += (f64::from(hits) / 16.0 * d) as f32;
                }
            }
        };
    for s in &config.specks {
        let r = s.radius_px;
        supersample(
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
            bbox,
            &|u, v| segment_distance((u, v), b.from, b.to) <= r,
            b.darkness,
        );
    }
    if config.blur_sigma_px > 0.0 {
        dark = blur(&dark, w, h, config.blur_sigma_px);
    }
    Some(dark.into_iter().map(|d| 1.0 - d.min(1.0)).collect())
}

/// Depth along the optical axis of the tablet plane at each pixel, mm (0
/// where the ray misses it).
fn plane_depth(cell: &Cell, (w, h): (usize, usize)) -> Vec<f32> {
    let intr = cell.intrinsics;
    // The tablet plane in the camera frame: n·X = d.
    let t = cell.base_to_camera(&cell.capture_pose).inverse() * cell.base_to_tablet.to_isometry();
    let n = t.rotation * Vector3::z();
    let d_plane = n.dot(&t.translation.vector);
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let ray = Vector3::new(
                (x as f64 - intr.cx) / intr.fx,
                (y as f64 - intr.cy) / intr.fy,
                1.0,
            );
            let denom = n.dot(&ray);
            let z = if denom.abs() > 1e-9 {
                d_plane / denom
            } else {
                0.0
            };
            out[y * w + x] = z.max(0.0) as f32;
        }
    }
    out
}

/// Adds Gaussian noise of `sigma` to every value (Box–Muller, both deviates
/// of each pair used: a frame needs about a million of them).
fn add_gaussian(rng: &mut ChaCha8Rng, values: &mut [f32], sigma: f32) {
    if sigma <= 0.0 {
        return;
    }
    for pair in values.chunks_mut(2) {
        let u1 = rng.random::<f32>().max(f32::MIN_POSITIVE);
        let u2 = rng.random::<f32>();
        let r = sigma * (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f32::consts::TAU * u2).sin_cos();
        pair[0] += r * c;
        if let Some(second) = pair.get_mut(1) {
            *second += r * s;
        }
    }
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

/// Separable Gaussian blur of a w×h field (edges clamped).
fn blur(src: &[f32], w: usize, h: usize, sigma: f64) -> Vec<f32> {
    if w == 0 || h == 0 {
        return src.to_vec();
    }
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
