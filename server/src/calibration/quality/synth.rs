//! Synthetic datasets from a known cell ([`crate::sim::cell::Cell`]), for
//! checking the quality estimates against the truth: landmarks projected with
//! `image_of_page_point`, exact touch poses from `hand_pose_touching`, and
//! seeded Gaussian noise of a documented size ([`Noise`]). Also draws fresh
//! check landmarks anywhere on the layout's area to measure the true touching
//! error of a fit. Pure; seeded ChaCha8 streams, so a seed fixes every number.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::calibration::fit::rotation_block;
use crate::calibration::model::Observation;
use crate::dataset::{Dataset, Delta, ImagePoint, LandmarkRecord, PagePoint, Touch};
use crate::devices::default_phi_deg;
use crate::geometry::DensoPose;
use crate::sim::cell::Cell;

/// Standard deviations of the simulated measurement errors (per axis,
/// Gaussian, independent).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Noise {
    /// Blob centre in the image, px (u and v).
    pub pixel: f64,
    /// Depth at the blob centre, mm.
    pub depth_mm: f64,
    /// Where the operator's touch lands relative to the landmark, CSS px (the
    /// tablet measures it, so it only moves the touch, it is not an error).
    pub jog_css_px: f64,
    /// Error of the tablet's reported touch offset Δ, CSS px.
    pub touch_css_px: f64,
    /// Robot position read at the touch (repeatability), mm (x and y).
    pub robot_mm: f64,
}

impl Noise {
    /// The default noise: an SR300 colour blob centre to ±0.25 px, its depth
    /// at 17 cm to ±0.5 mm, the operator's touches within a few px of the
    /// landmark (Table 2's Δ column: σ 3 CSS px), the digitiser's offset to
    /// ±0.5 CSS px (≈ 0.1 mm) and the arm's repeatability ±0.02 mm.
    pub const DEFAULT: Noise = Noise {
        pixel: 0.25,
        depth_mm: 0.5,
        jog_css_px: 3.0,
        touch_css_px: 0.5,
        robot_mm: 0.02,
    };

    /// No noise at all (exact data).
    pub const NONE: Noise = Noise {
        pixel: 0.0,
        depth_mm: 0.0,
        jog_css_px: 0.0,
        touch_css_px: 0.0,
        robot_mm: 0.0,
    };
}

impl Default for Noise {
    fn default() -> Self {
        Noise::DEFAULT
    }
}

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

/// One simulated landmark record: the cell's view of page point (x, y) CSS px,
/// touched with the hand at yaw `phi`, with noise drawn from `g`. `None` when
/// the point is not in the camera's view.
pub fn landmark(
    cell: &Cell,
    id: u32,
    (x, y): (f64, f64),
    phi: f64,
    noise: &Noise,
    g: &mut Gaussian,
) -> Option<LandmarkRecord> {
    let (u, v, z) = cell.image_of_page_point(x, y)?;
    let u = u + noise.pixel * g.normal();
    let v = v + noise.pixel * g.normal();
    let z = z + noise.depth_mm * g.normal();
    if !cell.intrinsics.contains(u, v) || z <= 0.0 {
        return None;
    }
    // The operator lands somewhere near the landmark; the tablet reports where.
    let tx = x + noise.jog_css_px * g.normal();
    let ty = y + noise.jog_css_px * g.normal();
    let hand = cell.hand_pose_touching(tx, ty, phi, 0.0);
    let hand = DensoPose {
        x: hand.x + noise.robot_mm * g.normal(),
        y: hand.y + noise.robot_mm * g.normal(),
        ..hand
    };
    Some(LandmarkRecord {
        id,
        page: PagePoint { x, y },
        image: ImagePoint { u, v },
        depth_mm: z,
        blob: None,
        touch: Touch {
            hand,
            delta: Delta {
                dx: tx - x + noise.touch_css_px * g.normal(),
                dy: ty - y + noise.touch_css_px * g.normal(),
            },
        },
    })
}

/// A dataset of the cell's layout, touched at the paper's yaw schedule, with
/// noise from `seed`. Landmarks out of view are left out.
pub fn dataset(cell: &Cell, noise: &Noise, seed: u64) -> Dataset {
    let mut g = Gaussian::new(seed);
    let count = cell.layout.len();
    let landmarks = cell
        .layout
        .landmarks
        .iter()
        .enumerate()
        .filter_map(|(m, l)| {
            landmark(
                cell,
                l.id,
                (l.x, l.y),
                default_phi_deg(m, count),
                noise,
                &mut g,
            )
        })
        .collect();
    Dataset {
        format: crate::dataset::FORMAT.to_string(),
        version: crate::dataset::VERSION,
        screen: cell.screen,
        intrinsics: cell.intrinsics,
        capture_pose: cell.capture_pose,
        landmarks,
        bounds: None,
        meta: Some(serde_json::json!({
            "source": "tabletcal synthetic dataset (calibration::quality::synth)",
            "seed": seed,
            "noise": noise,
        })),
    }
}

/// The page area a layout samples, CSS px ([x0, x1], [y0, y1]): the landmarks'
/// bounding box widened on each side by half the typical spacing (span /
/// (√M − 1) / 2), i.e. the cells a grid's landmarks are the centres of.
pub fn layout_area(cell: &Cell) -> ([f64; 2], [f64; 2]) {
    let pts: Vec<[f64; 2]> = cell.layout.landmarks.iter().map(|l| [l.x, l.y]).collect();
    super::expected::cells_box(&pts)
}

/// The landmarks' own bounding box, CSS px: for a grid layout, their convex
/// hull (the area [`crate::usage::TargetMap::target`] accepts).
pub fn layout_hull_box(cell: &Cell) -> ([f64; 2], [f64; 2]) {
    let ([x0, x1], [y0, y1]) = layout_area(cell);
    let per_side = ((cell.layout.len() as f64).sqrt() - 1.0).max(1.0);
    // Undo the half-spacing margin: span = w / (1 + 1 / per_side).
    let (mx, my) = (
        (x1 - x0) / (per_side + 1.0) / 2.0,
        (y1 - y0) / (per_side + 1.0) / 2.0,
    );
    ([x0 + mx, x1 - mx], [y0 + my, y1 - my])
}

/// `count` fresh check landmarks drawn uniformly over `area` (CSS px, see
/// [`layout_area`] and [`layout_hull_box`]) where the capture view sees them, each touched at a yaw
/// drawn uniformly from [−90°, 90°], as prepared observations (same mm
/// conventions as [`Dataset::problem`]).
pub fn fresh_observations(
    cell: &Cell,
    area: ([f64; 2], [f64; 2]),
    noise: &Noise,
    count: usize,
    seed: u64,
) -> Vec<Observation> {
    let mut g = Gaussian::new(seed);
    let ([x0, x1], [y0, y1]) = area;
    let k = cell.screen.mm_per_css_px();
    let mut out = Vec::with_capacity(count);
    let mut id = 0u32;
    while out.len() < count && id < 100 * count as u32 + 100 {
        let x = x0 + (x1 - x0) * g.uniform();
        let y = y0 + (y1 - y0) * g.uniform();
        let phi = -90.0 + 180.0 * g.uniform();
        if let Some(l) = landmark(cell, id, (x, y), phi, noise, &mut g) {
            let t = cell.intrinsics.deproject(l.image.u, l.image.v, l.depth_mm);
            out.push(Observation {
                id: l.id,
                camera_point: [t.x, t.y, t.z],
                page_mm: [k * l.page.x, k * l.page.y],
                delta_mm: [k * l.touch.delta.dx, k * l.touch.delta.dy],
                hand_xy: [l.touch.hand.x, l.touch.hand.y],
                hand_rotation: rotation_block(&l.touch.hand),
            });
        }
        id += 1;
    }
    out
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

    #[test]
    fn exact_data_fit_the_true_cell_exactly() {
        let cell = Cell::paper();
        let ds = dataset(&cell, &Noise::NONE, 1);
        assert_eq!(ds.landmarks.len(), 9);
        ds.validate().expect("a synthetic dataset is valid");
        let p = crate::sim::cell::SixDof::PAPER_OPTIMUM;
        let truth = [
            p.xc, p.yc, p.ac, p.bc, p.gc, p.xp, p.yp, p.at, p.bt, p.gt, p.xt, p.yt,
        ];
        let s = ds.problem().score(&crate::calibration::Model::HTM, &truth);
        assert!(s.total < 1e-9, "{s:?}");
    }
}
