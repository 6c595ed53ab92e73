//! Version-2 datasets of a simulated cell, with known truth: several captures
//! from any hand poses (a capture set, tilted or not), each seeing what its
//! camera really sees of a dense landmark grid; touches anywhere on the page,
//! aimed at a landmark or not, at any hand orientation, each read at the hand
//! pose where the pen tip really met the screen (z included). Seeded Gaussian
//! noise of a documented size ([`RecordingNoise`]). Pure.
//!
//! [`Recorder::record`] is the forward model; [`dense_grid`] and
//! [`yaw_touches`] build the usual plans from a cell.

use protocol::layout::{GridOrder, Layout};
use protocol::tablet::Size;
use serde::{Deserialize, Serialize};

use super::cell::Cell;
use crate::dataset::v2::{CaptureRecord, DatasetV2, SeenLandmark, TouchRecord, VERSION_2};
use crate::dataset::{FORMAT, ImagePoint, PagePoint};
use crate::devices::default_phi_deg;
use crate::geometry::DensoPose;
use engine::numeric::Gaussian;

/// Standard deviations of the simulated measurement errors (per axis,
/// Gaussian, independent).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingNoise {
    /// Blob centre in the image, px (u and v).
    pub pixel: f64,
    /// Depth at the blob centre, mm.
    pub depth_mm: f64,
    /// Where a touch lands around the point it aimed at, CSS px (the tablet
    /// measures it: it moves the touch, it is not an error).
    pub jog_css_px: f64,
    /// Error of the contact point the tablet reports, CSS px.
    pub contact_css_px: f64,
    /// The hand position read from the controller (repeatability), mm per
    /// axis (x, y and z).
    pub robot_mm: f64,
    /// Height of the pen tip above the screen when the hand pose is read, mm
    /// (the digitiser's trigger height and the halt's overshoot; negative is
    /// pressed in).
    pub contact_height_mm: f64,
}

impl RecordingNoise {
    /// The default noise, sized like `calibration::quality::synth::Noise`'s:
    /// blob centres to ±0.25 px, depth to ±0.5 mm, touches within a few px of
    /// their aim, the digitiser to ±0.5 CSS px, the arm to ±0.02 mm, the tip
    /// within ±0.05 mm of the screen when the pose is read.
    pub const DEFAULT: RecordingNoise = RecordingNoise {
        pixel: 0.25,
        depth_mm: 0.5,
        jog_css_px: 3.0,
        contact_css_px: 0.5,
        robot_mm: 0.02,
        contact_height_mm: 0.05,
    };

    /// No noise at all (exact data).
    pub const NONE: RecordingNoise = RecordingNoise {
        pixel: 0.0,
        depth_mm: 0.0,
        jog_css_px: 0.0,
        contact_css_px: 0.0,
        robot_mm: 0.0,
        contact_height_mm: 0.0,
    };
}

impl Default for RecordingNoise {
    fn default() -> Self {
        RecordingNoise::DEFAULT
    }
}

/// One planned touch: the page point it aims at, the landmark that is (if
/// any) and the hand orientation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlannedTouch {
    /// Where the touch aims, CSS px.
    pub aim: PagePoint,
    /// The landmark at `aim`, if it is one.
    pub landmark: Option<u32>,
    /// The hand's DENSO orientation (RX, RY, RZ), degrees.
    pub orientation: [f64; 3],
}

/// What to record: the capture poses and what the page shows for them, the
/// touches, and the page's size.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorder {
    /// Hand poses of the captures, the operator's capture pose first.
    pub captures: Vec<DensoPose>,
    /// The landmarks the page shows while the camera captures.
    pub grid: Layout,
    /// The touches, in order.
    pub touches: Vec<PlannedTouch>,
    /// The page's size, CSS px.
    pub page: Size,
    /// Landmarks closer than this to the image border are not found, px.
    pub border_px: f64,
}

/// Why a plan cannot be recorded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RecordingError {
    /// A capture sees too few of the grid's landmarks.
    #[error("capture {capture} sees {seen} landmarks, fewer than {need}")]
    TooFewSeen {
        /// Capture index.
        capture: usize,
        /// Landmarks in view.
        seen: usize,
        /// Minimum.
        need: usize,
    },
    /// A touch's contact falls off the page.
    #[error("touch {0} lands off the page")]
    OffPage(usize),
}

/// The page of a Surface Pro 7 at 200 %, CSS px.
pub const SURFACE_PRO_7_PAGE: Size = Size {
    width: 1368.0,
    height: 912.0,
};

impl Recorder {
    /// The recording the 3-D model's tests and bench use: `plan`'s capture
    /// poses from the cell's capture pose, each seeing a 7×5 grid (with the
    /// cell's layout) over 70 % of the page, and one touch per layout
    /// landmark at the default yaws, on a Surface Pro 7 page.
    ///
    /// # Panics
    /// When the grid is not in the cell's view (a cell the simulator made
    /// always has it).
    pub fn dense_grid_set(
        cell: &Cell,
        plan: &crate::calibration::capture_set::CaptureSetPlan,
    ) -> Recorder {
        let grid =
            dense_grid(cell, (7, 5), 0.7, 100, SURFACE_PRO_7_PAGE).expect("the grid is in view");
        Recorder {
            captures: plan.poses(&cell.capture_pose),
            grid: with_layout(cell, &grid),
            touches: yaw_touches(&cell.layout),
            page: SURFACE_PRO_7_PAGE,
            border_px: 8.0,
        }
    }

    /// Records the plan on `cell` with noise from `seed`: each capture's view
    /// of the grid (landmarks out of view or near the border left out), each
    /// touch read where the pen met the screen.
    ///
    /// # Errors
    /// A capture that sees fewer than
    /// [`crate::dataset::v2::MIN_CAPTURE_LANDMARKS`] landmarks, or a touch
    /// off the page.
    pub fn record(
        &self,
        cell: &Cell,
        noise: &RecordingNoise,
        seed: u64,
    ) -> Result<DatasetV2, RecordingError> {
        let mut g = Gaussian::new(seed);
        let k = &cell.intrinsics;
        let inside = |u: f64, v: f64| {
            let b = self.border_px;
            u >= b && v >= b && u <= k.width as f64 - 1.0 - b && v <= k.height as f64 - 1.0 - b
        };
        let mut captures = Vec::with_capacity(self.captures.len());
        for (c, hand) in self.captures.iter().enumerate() {
            let mut landmarks = Vec::new();
            for l in &self.grid.landmarks {
                let Some((u, v, z)) = cell.image_of_page_point_from(hand, l.x, l.y) else {
                    continue;
                };
                // Draw the noise whether or not the landmark is kept, so a
                // landmark's numbers do not depend on its neighbours' view.
                let (nu, nv, nz) = (g.normal(), g.normal(), g.normal());
                if !inside(u, v) {
                    continue;
                }
                let (u, v, z) = (
                    u + noise.pixel * nu,
                    v + noise.pixel * nv,
                    z + noise.depth_mm * nz,
                );
                if !k.contains(u, v) || z <= 0.0 {
                    continue;
                }
                landmarks.push(SeenLandmark {
                    id: l.id,
                    page: PagePoint { x: l.x, y: l.y },
                    image: ImagePoint { u, v },
                    depth_mm: z,
                    blob: None,
                });
            }
            let need = crate::dataset::v2::MIN_CAPTURE_LANDMARKS;
            if landmarks.len() < need {
                return Err(RecordingError::TooFewSeen {
                    capture: c,
                    seen: landmarks.len(),
                    need,
                });
            }
            captures.push(CaptureRecord {
                hand: *hand,
                landmarks,
            });
        }
        let mut touches = Vec::with_capacity(self.touches.len());
        for (i, t) in self.touches.iter().enumerate() {
            // Where the pen really meets the screen, and how far it is from
            // it when the controller's pose is read.
            let x = t.aim.x + noise.jog_css_px * g.normal();
            let y = t.aim.y + noise.jog_css_px * g.normal();
            let height = noise.contact_height_mm * g.normal();
            let hand = cell.hand_pose_touching_oriented(x, y, t.orientation, height);
            let hand = DensoPose {
                x: hand.x + noise.robot_mm * g.normal(),
                y: hand.y + noise.robot_mm * g.normal(),
                z: hand.z + noise.robot_mm * g.normal(),
                ..hand
            };
            let contact = PagePoint {
                x: x + noise.contact_css_px * g.normal(),
                y: y + noise.contact_css_px * g.normal(),
            };
            if !(0.0..=self.page.width).contains(&contact.x)
                || !(0.0..=self.page.height).contains(&contact.y)
            {
                return Err(RecordingError::OffPage(i));
            }
            touches.push(TouchRecord {
                hand,
                contact,
                landmark: t.landmark,
            });
        }
        Ok(DatasetV2 {
            format: FORMAT.to_string(),
            version: VERSION_2,
            screen: cell.screen,
            page: Some(self.page),
            intrinsics: cell.intrinsics,
            captures,
            touches,
            bounds: None,
            meta: Some(serde_json::json!({
                "source": "tabletcal simulated cell (sim::recording)",
                "seed": seed,
                "noise": noise,
            })),
        })
    }
}

/// The page region the camera at `hand` sees, shrunk to the central `share`
/// of the image (0–1) in each direction: the page points of the shrunk
/// image's corners, as a box ([x0, x1], [y0, y1]) CSS px, clipped to `page`.
/// `None` when the camera does not look at the screen.
pub fn view_box(
    cell: &Cell,
    hand: &DensoPose,
    share: f64,
    page: Size,
) -> Option<([f64; 2], [f64; 2])> {
    let k = &cell.intrinsics;
    let (w, h) = (k.width as f64 - 1.0, k.height as f64 - 1.0);
    let (mu, mv) = (w * (1.0 - share) / 2.0, h * (1.0 - share) / 2.0);
    let camera = cell.base_to_camera(hand);
    let tablet = cell.base_to_tablet.to_isometry();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (u, v) in [(mu, mv), (w - mu, mv), (mu, h - mv), (w - mu, h - mv)] {
        // The ray through (u, v) met with the screen plane (tablet z = 0).
        let ray = nalgebra::Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
        let origin = tablet.inverse() * (camera * nalgebra::Point3::origin());
        let dir = tablet.inverse() * (camera * ray);
        if dir.z.abs() < 1e-9 {
            return None;
        }
        let t = -origin.z / dir.z;
        if t <= 0.0 {
            return None;
        }
        let p = origin + dir * t;
        let s = cell.screen.mm_per_css_px();
        let (x, y) = (p.x / s, p.y / s);
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let clip = |a: f64, hi: f64| a.clamp(0.0, hi);
    Some((
        [clip(x0, page.width), clip(x1, page.width)],
        [clip(y0, page.height), clip(y1, page.height)],
    ))
}

/// A `columns × rows` grid (row-major ids from `first_id`) over the page
/// region the capture pose's camera sees in the central `share` of its image
/// ([`view_box`]), the dense grid a capture set shows.
pub fn dense_grid(
    cell: &Cell,
    (columns, rows): (usize, usize),
    share: f64,
    first_id: u32,
    page: Size,
) -> Option<Layout> {
    let ([x0, x1], [y0, y1]) = view_box(cell, &cell.capture_pose, share, page)?;
    let mut grid = Layout::even_grid(columns, rows, (x0, x1), (y0, y1), GridOrder::RowMajor);
    for l in &mut grid.landmarks {
        l.id += first_id;
    }
    Some(grid)
}

/// The grid and the cell's layout together: what the page shows during a
/// capture set when the operator's landmarks stay visible too (the planar
/// models then still have their capture of the touched landmarks).
pub fn with_layout(cell: &Cell, grid: &Layout) -> Layout {
    let mut all = cell.layout.clone();
    all.landmarks.extend(grid.landmarks.iter().copied());
    all
}

/// One touch per layout landmark, aimed at it, looking straight down at the
/// default yaw schedule (90° down to −90°), as the operator records them.
pub fn yaw_touches(layout: &Layout) -> Vec<PlannedTouch> {
    let n = layout.len();
    layout
        .landmarks
        .iter()
        .enumerate()
        .map(|(m, l)| {
            let o = DensoPose::downward(0.0, 0.0, 0.0, default_phi_deg(m, n));
            PlannedTouch {
                aim: PagePoint { x: l.x, y: l.y },
                landmark: Some(l.id),
                orientation: [o.rx, o.ry, o.rz],
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::capture_set::CaptureSetPlan;

    fn recorder(cell: &Cell, plan: CaptureSetPlan) -> Recorder {
        Recorder::dense_grid_set(cell, &plan)
    }

    #[test]
    fn exact_recordings_are_the_cells_forward_model() {
        let cell = Cell::paper();
        let ds = recorder(&cell, CaptureSetPlan::DEFAULT)
            .record(&cell, &RecordingNoise::NONE, 1)
            .unwrap();
        ds.validate().expect("a recorded dataset is valid");
        assert_eq!(ds.captures.len(), 4);
        // The capture pose sees the whole grid and the layout.
        assert_eq!(ds.captures[0].landmarks.len(), 35 + 9);
        for c in &ds.captures {
            assert!(c.landmarks.len() >= 20, "{}", c.landmarks.len());
            let to_camera = cell.base_to_camera(&c.hand).inverse();
            for l in &c.landmarks {
                let t = cell.intrinsics.deproject(l.image.u, l.image.v, l.depth_mm);
                let truth = to_camera * cell.page_to_base(l.page.x, l.page.y);
                assert!((t - truth).norm() < 1e-9);
            }
        }
        // Every touch's pen tip is on the screen at its contact, whatever the
        // hand's height (the real z).
        for t in &ds.touches {
            let s = cell.base_to_page(&cell.pen_tip_in_base(&t.hand));
            assert!((s.x - t.contact.x).abs() < 1e-9 && (s.y - t.contact.y).abs() < 1e-9);
            assert!(s.height.abs() < 1e-9);
        }
        // The planar view of it is the version-1 dataset of the same cell.
        let p = ds.planar().unwrap();
        assert_eq!(p.landmarks.len(), 9);
        let truth = crate::sim::cell::SixDof::PAPER_OPTIMUM;
        let v = [
            truth.xc, truth.yc, truth.ac, truth.bc, truth.gc, truth.xp, truth.yp, truth.at,
            truth.bt, truth.gt, truth.xt, truth.yt,
        ];
        let s = p.problem().score(&crate::calibration::Model::HTM, &v);
        assert!(s.total < 1e-9, "{s:?}");
    }

    #[test]
    fn noisy_recordings_are_seeded_and_touches_can_aim_anywhere() {
        let cell = Cell::alternative();
        let mut r = recorder(&cell, CaptureSetPlan::DEFAULT.four_axis());
        r.touches.push(PlannedTouch {
            aim: PagePoint { x: 650.0, y: 420.0 },
            landmark: None,
            orientation: [175.0, 4.0, 120.0],
        });
        let a = r.record(&cell, &RecordingNoise::DEFAULT, 5).unwrap();
        let b = r.record(&cell, &RecordingNoise::DEFAULT, 5).unwrap();
        let c = r.record(&cell, &RecordingNoise::DEFAULT, 6).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        a.validate().unwrap();
        assert!(a.tilted_captures(0.01).is_empty(), "four axes: no tilt");
        let last = a.touches.last().unwrap();
        assert_eq!(last.landmark, None);
        // The tilted touch's hand is where the tip meets the screen to within
        // the noise.
        let s = cell.base_to_page(&cell.pen_tip_in_base(&last.hand));
        assert!(s.height.abs() < 0.5, "{s:?}");
        assert!((s.x - last.contact.x).abs() < 5.0, "{s:?} {last:?}");
    }

    #[test]
    fn a_capture_that_sees_too_little_is_refused() {
        let cell = Cell::paper();
        let mut r = recorder(&cell, CaptureSetPlan::DEFAULT);
        r.captures.push(DensoPose {
            x: cell.capture_pose.x + 400.0,
            ..cell.capture_pose
        });
        let e = r.record(&cell, &RecordingNoise::NONE, 1).unwrap_err();
        assert!(
            matches!(e, RecordingError::TooFewSeen { capture: 4, .. }),
            "{e}"
        );
    }
}
