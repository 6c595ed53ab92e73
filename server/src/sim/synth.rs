//! Synthetic datasets from a known cell ([`crate::sim::cell::Cell`]), for
//! checking the quality estimates against the truth: landmarks projected with
//! `image_of_page_point`, exact touch poses from `hand_pose_touching`, and
//! seeded Gaussian noise of a documented size ([`Noise`]). Also draws fresh
//! check landmarks anywhere on the layout's area to measure the true touching
//! error of a fit, and the noise-free dataset of a cell ([`noise_free`]).
//! Pure; seeded ChaCha8 streams, so a seed fixes every number. Test data, so
//! it lives with the simulators, not in the engine.

use serde::{Deserialize, Serialize};

use crate::calibration::fit::rotation_block;
use crate::calibration::model::Observation;
use crate::dataset::{
    Dataset, FORMAT, ImagePoint, LandmarkRecord, LandmarkTouch, PagePoint, TouchDelta, VERSION,
};
use crate::devices::default_phi_deg;
use crate::geometry::DensoPose;
use crate::numeric::Gaussian;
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
        touch: LandmarkTouch {
            hand,
            delta: TouchDelta {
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
            "source": "tabletcal synthetic dataset (sim::synth)",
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
    crate::calibration::quality::expected::cells_box(&pts)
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

/// One simulated touch: the hand yaw φ (degrees, the paper's Eq. 7) and where the
/// pen lands relative to the landmark (CSS px).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimTouch {
    /// Hand yaw φ, degrees (pose (180, 0, 180 − φ)).
    pub phi: f64,
    /// Touch offset x, CSS px.
    pub dx: f64,
    /// Touch offset y, CSS px.
    pub dy: f64,
}

/// The noise-free dataset a simulated cell produces: every layout landmark as
/// the camera sees it from the capture pose (exact pixel and depth), touched
/// as `touches[i]` says (exact hand pose from [`Cell::hand_pose_touching`]).
/// `None` when a landmark is out of view or `touches` is shorter than the
/// layout. The simulators add noise on top of this.
pub fn noise_free(cell: &Cell, touches: &[SimTouch]) -> Option<Dataset> {
    if touches.len() < cell.layout.len() {
        return None;
    }
    let mut landmarks = Vec::new();
    for (l, t) in cell.layout.landmarks.iter().zip(touches) {
        let (u, v, depth) = cell.image_of_page_point(l.x, l.y)?;
        if !cell.intrinsics.contains(u, v) {
            return None;
        }
        let hand = cell.hand_pose_touching(l.x + t.dx, l.y + t.dy, t.phi, 0.0);
        landmarks.push(LandmarkRecord {
            id: l.id,
            page: PagePoint { x: l.x, y: l.y },
            image: ImagePoint { u, v },
            depth_mm: depth,
            blob: None,
            touch: LandmarkTouch {
                hand,
                delta: TouchDelta { dx: t.dx, dy: t.dy },
            },
        });
    }
    Some(Dataset {
        format: FORMAT.to_string(),
        version: VERSION,
        screen: cell.screen,
        intrinsics: cell.intrinsics,
        capture_pose: cell.capture_pose,
        landmarks,
        bounds: None,
        meta: Some(serde_json::json!({ "source": "simulated cell (noise-free)" })),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn a_simulated_dataset_is_valid() {
        let cell = Cell::paper();
        let touches: Vec<SimTouch> = (0..9)
            .map(|m| SimTouch {
                phi: 90.0 - 22.5 * m as f64,
                dx: 1.0,
                dy: -2.0,
            })
            .collect();
        let ds = noise_free(&cell, &touches).unwrap();
        crate::dataset::Dataset::from_json(&ds.to_json()).unwrap();
        assert!(noise_free(&cell, &touches[..3]).is_none());
    }

    /// The predicted touching-error map of a synthetic cell's fit
    /// ([`crate::calibration::quality::map`]).
    #[test]
    fn the_map_grows_away_from_the_landmarks_and_never_drops_below_the_floor() {
        use crate::calibration::Model;
        use crate::calibration::quality::map::error_map;
        use crate::calibration::quality::uncertainty;
        use crate::sim::cell::SixDof;

        let cell = Cell::paper();
        let ds = dataset(&cell, &Noise::DEFAULT, 4);
        let problem = ds.problem();
        let p = SixDof::PAPER_OPTIMUM;
        let theta = [
            p.xc, p.yc, p.ac, p.bc, p.gc, p.xp, p.yp, p.at, p.bt, p.gt, p.xt, p.yt,
        ];
        let names: Vec<(&str, &str)> = Model::HTM
            .params()
            .iter()
            .map(|q| (q.name, q.unit))
            .collect();
        let res = |x: &[f64], out: &mut Vec<[f64; 2]>| problem.pair_residuals(&Model::HTM, x, out);
        let b = crate::calibration::bounds::PAPER_HTM;
        let u = uncertainty::estimate(&res, &theta, &b, &names);
        let m = error_map(&problem, &Model::HTM, &theta, &u, None, (21, 15)).unwrap();
        assert_eq!((m.xs.len(), m.ys.len()), (21, 15));
        let min = m.mm.iter().flatten().copied().fold(f64::MAX, f64::min);
        assert!(min >= m.floor_mm - 1e-12);
        // Corners of the map (outside the landmarks) are worse than its centre.
        let centre = m.mm[7][10];
        assert!(m.mm[0][0] > centre && m.mm[14][20] > centre, "{m:?}");
        let svg = crate::plots::error_map::svg(&m, "test <map>").replace('\n', "");
        assert!(svg.contains("test &lt;map&gt;"));
        for l in &m.landmarks {
            assert!(svg.contains(&format!(">{}: ", l.id)), "landmark {}", l.id);
        }
    }
}
