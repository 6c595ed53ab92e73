//! The classical hand–eye protocol on a simulated cell: what to
//! record so that AX = XB and the four-point pen fit can run on the same
//! captures as the joint fit, poses no fit uses for the held-out targets, and
//! the touching error a calibration makes there against the cell's truth.
//! Pure.
//!
//! - [`recorder`]: the capture set (the capture pose and four more, tilted
//!   as the [`Protocol`] says, not at all on a four-axis arm), the dense grid with the cell's layout,
//!   one touch per layout landmark (the joint fit's planar start needs
//!   them) and then the four pivot touches near the layout's centre.
//! - [`pivot_orientations`]: the four hand orientations of the pivot touches:
//!   tilted 20° towards four directions and turned, or, on a four-axis arm,
//!   only turned (which leaves the pen's length free: the result is then
//!   "no answer").
//! - [`held_out`]: four hand poses no fit used, and what they see.
//! - [`touching_errors`]: for every landmark a held-out capture saw, the
//!   distance from the true page point of the true pen tip at the target the
//!   calibration aims.

use super::cell::Cell;
use super::recording::RecordingNoise;
use super::recording::{
    PlannedTouch, Recorder, SURFACE_PRO_7_PAGE, dense_grid, with_layout, yaw_touches,
};
use crate::calibration::capture_set::{CaptureSetPlan, turned};
use crate::calibration::classical::{
    ErrorStats, HandEyeAnswer, HandEyeJob, HandEyeMethod, Row, classical,
};
use crate::calibration::rigid::{self, Problem3d, RigidParams};
use crate::dataset::PagePoint;
use crate::dataset::v2::DatasetV2;
use crate::geometry::DensoPose;

/// The pivot touches' tilt away from straight down, degrees.
pub const PIVOT_TILT_DEG: f64 = 20.0;

/// How the study's cell moves: the arm's axes and the capture set's tilt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Protocol {
    /// The arm has four axes: no tilt anywhere (captures, pivot touches,
    /// held-out poses).
    pub four_axis: bool,
    /// The capture set's tilt away from the capture pose, degrees (AX = XB
    /// gains from more; the camera must still see the grid).
    pub tilt_deg: f64,
    /// How far the pivot touches land around their common aim, CSS px σ
    /// (the four-point method assumes 0: one physical point).
    pub pivot_jog_css_px: f64,
}

impl Protocol {
    /// A six-axis arm with the capture set's default tilt (10°).
    pub const SIX_AXIS: Protocol = Protocol {
        four_axis: false,
        tilt_deg: CaptureSetPlan::DEFAULT.tilt_deg,
        pivot_jog_css_px: RecordingNoise::DEFAULT.jog_css_px,
    };
    /// A four-axis arm.
    pub const FOUR_AXIS: Protocol = Protocol {
        four_axis: true,
        tilt_deg: 0.0,
        pivot_jog_css_px: RecordingNoise::DEFAULT.jog_css_px,
    };

    /// The capture set: the capture pose and four more (±50 mm, ±25° about
    /// the hand's axis, tilted unless four-axis).
    pub fn plan(&self) -> CaptureSetPlan {
        let plan = CaptureSetPlan {
            extra: 4,
            tilt_deg: self.tilt_deg,
            ..CaptureSetPlan::DEFAULT
        };
        if self.four_axis {
            plan.four_axis()
        } else {
            plan
        }
    }
}

/// The four hand orientations (DENSO RX, RY, RZ) of the pivot touches:
/// straight down turned 0°, 45°, −45° and 90°, each then tilted
/// [`PIVOT_TILT_DEG`] towards a different side (no tilt when `four_axis`).
pub fn pivot_orientations(four_axis: bool) -> [[f64; 3]; 4] {
    let tilt = if four_axis { 0.0 } else { PIVOT_TILT_DEG };
    [(0.0, 0.0), (45.0, 90.0), (-45.0, 180.0), (90.0, 270.0)].map(|(yaw, dir)| {
        let down = DensoPose::downward(0.0, 0.0, 0.0, yaw);
        // `turned` about the flange itself (pivot depth 0) with no height
        // change only re-orients.
        let p = turned(&down, 0.0, 0.0, 0.0, (tilt, dir));
        [p.rx, p.ry, p.rz]
    })
}

/// Where the pivot touches aim: 40 CSS px right of and 30 below the layout's
/// centre, between landmarks (so no landmark touch joins the group).
pub fn pivot_point(cell: &Cell) -> PagePoint {
    let (cx, cy) = cell.layout_centre();
    PagePoint {
        x: cx + 40.0,
        y: cy + 30.0,
    }
}

/// What the study records on `cell`: see the module doc.
pub fn recorder(cell: &Cell, protocol: Protocol) -> Recorder {
    let grid = dense_grid(cell, (7, 5), 0.7, 100, SURFACE_PRO_7_PAGE)
        .expect("the capture pose sees the page");
    let aim = pivot_point(cell);
    let mut touches = yaw_touches(&cell.layout);
    touches.extend(
        pivot_orientations(protocol.four_axis)
            .into_iter()
            .map(|orientation| PlannedTouch {
                aim,
                landmark: None,
                orientation,
            }),
    );
    Recorder {
        captures: protocol.plan().poses(&cell.capture_pose),
        grid: with_layout(cell, &grid),
        touches,
        page: SURFACE_PRO_7_PAGE,
        border_px: 8.0,
    }
}

/// Four hand poses no fit uses (higher or lower, turned −15° to 20°, tilted
/// 6° towards four sides, no tilt when `four_axis`) and the dense grid as
/// they see it, no touches.
pub fn held_out(cell: &Cell, protocol: Protocol) -> Recorder {
    let tilt = if protocol.four_axis { 0.0 } else { 6.0 };
    let mut r = recorder(cell, protocol);
    r.captures = [
        (30.0, -15.0, 45.0),
        (-30.0, 20.0, 225.0),
        (15.0, 10.0, 135.0),
        (-15.0, -20.0, 315.0),
    ]
    .iter()
    .map(|&(up, yaw, dir)| turned(&cell.capture_pose, 200.0, up, yaw, (tilt, dir)))
    .collect();
    r.touches.clear();
    r
}

/// The touching error of `params` on `cell` at every landmark `held` saw,
/// mm: the target aimed from that capture's image (pixel and depth, with the
/// hand looking straight down, turned −60°, 0° or 60° in turn), and the
/// distance from the true page point of where the true pen tip then is.
pub fn touching_errors(cell: &Cell, held: &DatasetV2, params: &RigidParams) -> Vec<f64> {
    let mut out = Vec::new();
    for c in &held.captures {
        for (j, l) in c.landmarks.iter().enumerate() {
            let o = DensoPose::downward(0.0, 0.0, 0.0, [-60.0, 0.0, 60.0][j % 3]);
            let hand = params.target(
                &held.intrinsics,
                &c.hand,
                [l.image.u, l.image.v],
                l.depth_mm,
                [o.rx, o.ry, o.rz],
            );
            let tip = cell.pen_tip_in_base(&hand);
            out.push((tip - cell.page_to_base(l.page.x, l.page.y)).norm());
        }
    }
    out
}

/// The cell's true parameters in the 3-D model's terms.
pub fn truth(cell: &Cell) -> RigidParams {
    RigidParams {
        hand_to_camera: cell.hand_to_camera,
        pen_tip: cell.pen_tip,
        base_to_tablet: cell.base_to_tablet,
    }
}

/// One calibration's held-out touching errors on one cell.
#[derive(Debug, Clone, PartialEq)]
pub struct Measured {
    /// What calibrated.
    pub method: String,
    /// Captures it used.
    pub captures: usize,
    /// Touches it used.
    pub touches: usize,
    /// The errors, mm, or why there is no calibration.
    pub errors: Result<Vec<f64>, String>,
}

/// The row label of the joint fit on the same captures and the four pivot
/// touches only.
pub const JOINT_SAME: &str = "joint fit (htm3d), pivot touches only";
/// The row label of the joint fit on the same captures and every touch.
pub const JOINT_ALL: &str = "joint fit (htm3d), all touches";
/// The row label of the cell's true parameters (the floor: only the
/// held-out image's own noise).
pub const TRUTH: &str = "true parameters (noise floor)";

/// The diagnostic row: OpenCV's Park camera with the true pen.
pub const DIAG_CAMERA: &str = "(diagnostic) OpenCV PARK camera, true pen";
/// The diagnostic row: the true camera with the four-point pen.
pub const DIAG_PEN: &str = "(diagnostic) true camera, four-point pen";

/// The row label of an OpenCV method with the four-point pen.
pub fn classical_label(m: HandEyeMethod) -> String {
    format!("OpenCV {} + four-point pen", m.opencv_name())
}

/// Records the study's dataset and held-out poses on `cell` (default
/// noise, `seed`), calibrates it every way (OpenCV through `opencv`, which
/// runs a [`HandEyeJob`]) and measures each calibration's touching errors at
/// the held-out poses.
///
/// # Errors
/// The recording, OpenCV or the joint fit failing outright (a method that
/// has no answer is a result, not an error).
pub fn compare_on_cell(
    cell: &Cell,
    protocol: Protocol,
    seed: u64,
    opencv: &mut dyn FnMut(&HandEyeJob) -> Result<HandEyeAnswer, String>,
) -> Result<Vec<Measured>, String> {
    let noise = RecordingNoise::DEFAULT;
    let all_touches = recorder(cell, protocol);
    let mut r = all_touches.clone();
    r.touches.truncate(r.touches.len() - 4);
    let mut ds = r.record(cell, &noise, seed).map_err(|e| e.to_string())?;
    // The pivot touches with their own jog, the rest of the noise as usual.
    let pivot = Recorder {
        captures: Vec::new(),
        touches: all_touches.touches[r.touches.len()..].to_vec(),
        ..all_touches
    }
    .record(
        cell,
        &RecordingNoise {
            jog_css_px: protocol.pivot_jog_css_px,
            ..noise
        },
        seed ^ 0x9e37_79b9,
    )
    .map_err(|e| e.to_string())?;
    ds.touches.extend(pivot.touches);
    let held = held_out(cell, protocol)
        .record(cell, &noise, seed ^ 0x5eed_0ff5)
        .map_err(|e| e.to_string())?;
    let answer = opencv(&HandEyeJob::of(&ds))?;
    let c = classical(&ds, &answer);
    let mut out: Vec<Measured> = c
        .methods
        .iter()
        .map(|(m, r)| Measured {
            method: classical_label(*m),
            captures: ds.captures.len(),
            touches: c.pivot_touches.len(),
            errors: r
                .as_ref()
                .map(|cal| touching_errors(cell, &held, &cal.params))
                .map_err(Clone::clone),
        })
        .collect();
    // Which half limits the classical calibrations: Park's camera with the
    // true pen, the true camera with the four-point pen.
    let park = c
        .methods
        .iter()
        .find(|(m, _)| *m == HandEyeMethod::Park)
        .and_then(|(_, r)| r.as_ref().ok());
    let t = truth(cell);
    out.push(Measured {
        method: DIAG_CAMERA.into(),
        captures: ds.captures.len(),
        touches: 0,
        errors: park
            .map(|p| {
                let mut q = t;
                q.hand_to_camera = p.params.hand_to_camera;
                touching_errors(cell, &held, &q)
            })
            .ok_or_else(|| "no Park answer".to_string()),
    });
    out.push(Measured {
        method: DIAG_PEN.into(),
        captures: 0,
        touches: c.pivot_touches.len(),
        errors: c
            .pivot
            .as_ref()
            .map(|p| {
                let mut q = t;
                q.pen_tip = p.pen_tip;
                touching_errors(cell, &held, &q)
            })
            .map_err(Clone::clone),
    });
    let (all, planar) = rigid::calibrate(&ds, seed).map_err(|e| e.to_string())?;
    let mut same = ds.clone();
    same.touches = c.pivot_touches.iter().map(|&i| ds.touches[i]).collect();
    let start = RigidParams::from_planar(&planar, &same);
    let same_fit = rigid::fit(&Problem3d::new(&same), &start);
    out.push(Measured {
        method: JOINT_SAME.into(),
        captures: same.captures.len(),
        touches: same.touches.len(),
        errors: same_fit
            .map(|f| touching_errors(cell, &held, &f.params))
            .map_err(|e| e.to_string()),
    });
    out.push(Measured {
        method: JOINT_ALL.into(),
        captures: ds.captures.len(),
        touches: ds.touches.len(),
        errors: Ok(touching_errors(cell, &held, &all.params)),
    });
    out.push(Measured {
        method: TRUTH.into(),
        captures: 0,
        touches: 0,
        errors: Ok(touching_errors(cell, &held, &truth(cell))),
    });
    Ok(out)
}

/// The cells' measurements pooled into one row per method (errors of every
/// cell together; touches and captures are per cell, the most any cell used;
/// a method with no answer on some cell says on how many and why).
pub fn pool(cells: &[Vec<Measured>]) -> Vec<Row> {
    let mut rows: Vec<(Row, Vec<f64>, Vec<String>)> = Vec::new();
    for m in cells.iter().flatten() {
        let i = match rows.iter().position(|r| r.0.method == m.method) {
            Some(i) => i,
            None => {
                rows.push((
                    Row {
                        method: m.method.clone(),
                        captures: 0,
                        touches: 0,
                        error: None,
                        note: String::new(),
                    },
                    Vec::new(),
                    Vec::new(),
                ));
                rows.len() - 1
            }
        };
        let r = &mut rows[i];
        r.0.captures = r.0.captures.max(m.captures);
        r.0.touches = r.0.touches.max(m.touches);
        match &m.errors {
            Ok(e) => r.1.extend(e),
            Err(e) => r.2.push(e.clone()),
        }
    }
    rows.into_iter()
        .map(|(mut row, errors, failed)| {
            row.error = ErrorStats::of(&errors);
            if let Some(why) = failed.first() {
                row.note = format!(
                    "no answer on {} of {} cells: {why}",
                    failed.len(),
                    cells.len()
                );
            }
            row
        })
        .collect()
}

/// On how many cells the row `a` has a lower mean error than every row in
/// `others` that has an answer there, of the cells where `a` and at least
/// one of `others` have one.
pub fn wins(cells: &[Vec<Measured>], a: &str, others: &[String]) -> (usize, usize) {
    let mean = |m: &Measured| {
        m.errors
            .as_ref()
            .ok()
            .and_then(|e| ErrorStats::of(e))
            .map(|s| s.mean)
    };
    let (mut won, mut of) = (0, 0);
    for cell in cells {
        let Some(ma) = cell.iter().find(|m| m.method == a).and_then(mean) else {
            continue;
        };
        let best_other = cell
            .iter()
            .filter(|m| others.contains(&m.method))
            .filter_map(mean)
            .fold(f64::INFINITY, f64::min);
        if best_other.is_infinite() {
            continue;
        }
        of += 1;
        if ma < best_other {
            won += 1;
        }
    }
    (won, of)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pivot_touches_meet_at_one_point_and_tilt_unless_four_axis() {
        let cell = Cell::alternative();
        let ds = recorder(&cell, Protocol::SIX_AXIS)
            .record(&cell, &RecordingNoise::NONE, 1)
            .unwrap();
        let pivots = &ds.touches[ds.touches.len() - 4..];
        let first = cell.pen_tip_in_base(&pivots[0].hand);
        for t in pivots {
            assert!((cell.pen_tip_in_base(&t.hand) - first).norm() < 1e-9);
            let tilt = crate::dataset::v2::tilt_deg(&t.hand);
            assert!((tilt - PIVOT_TILT_DEG).abs() < 1e-6, "{tilt}");
        }
        for o in pivot_orientations(true) {
            assert!((o[0] - 180.0).abs() < 1e-9 && o[1].abs() < 1e-9, "{o:?}");
        }
        // The truth aims with no error on exact data.
        let held = held_out(&cell, Protocol::SIX_AXIS)
            .record(&cell, &RecordingNoise::NONE, 2)
            .unwrap();
        let e = touching_errors(&cell, &held, &truth(&cell));
        assert!(e.len() > 100 && e.iter().all(|e| *e < 1e-9), "{}", e.len());
    }
}
