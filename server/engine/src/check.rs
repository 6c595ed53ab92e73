//! The touch-error check: the robot proves a calibration by touching each
//! landmark by itself (the paper's Tables 9 and 12).
//!
//! This is the pure part: the [`Plan`] (for each recorded landmark the
//! hand target from the calibration at the landmark's hand yaw, the contact
//! height from a plane through the pen tips at the recorded touches, the poses
//! above and at the depth limit, and the box they must stay in), the trial
//! records and the [`CheckReport`]. The server's `check::run` moves the arm
//! (async, over `dyn Robot` and the hub's touches, every target through the
//! motion guard). [`plan_3d`] plans the same check from a 3-D calibration
//! ([`crate::calibration::rigid`]): any landmark seen from any pose, the
//! screen from the fit rather than from the recorded touches.

use protocol::tablet::Delta;
use serde::{Deserialize, Serialize};

use crate::calibration::fit::rotation_block;
use crate::calibration::rigid::RigidParams;
use crate::calibration::{Calibration, HandOrientation};
use crate::geometry::{DensoPose, Intrinsics, Workspace};

/// Which calibration stages give the targets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CheckStage {
    /// Stage 1 only (the paper's Table 9).
    Stage1,
    /// Both stages when stage 2 ran (Table 12), else stage 1.
    #[default]
    Final,
}

/// How the check runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckSettings {
    /// Trials per landmark (the paper: 5).
    pub trials: u32,
    /// Height above the expected contact where each descent starts, mm.
    pub safe_height_mm: f64,
    /// How far below the expected contact the descent may go, mm.
    pub depth_limit_mm: f64,
    /// Speed between landmarks, % of the controller's maximum.
    pub travel_speed_percent: f64,
    /// Speed of the descent, %.
    pub descent_speed_percent: f64,
    /// Which stages give the targets.
    pub stage: CheckStage,
    /// How far beyond the recorded touches (x, y) the check may go, mm.
    pub margin_mm: f64,
}

impl Default for CheckSettings {
    fn default() -> Self {
        Self {
            trials: 5,
            safe_height_mm: 10.0,
            depth_limit_mm: 3.0,
            travel_speed_percent: 10.0,
            descent_speed_percent: 1.0,
            stage: CheckStage::Final,
            margin_mm: 15.0,
        }
    }
}

/// One landmark to touch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlannedTarget {
    /// The landmark.
    pub landmark_id: u32,
    /// Hand yaw, degrees (the paper's φ).
    pub phi_deg: f64,
    /// The calibration's hand target, base mm.
    pub xy: [f64; 2],
    /// The hand height at which the pen should meet the screen, mm.
    pub contact_z: f64,
    /// Where the descent starts.
    pub above: DensoPose,
    /// Where the descent ends if no touch comes (the depth limit).
    pub bottom: DensoPose,
}

/// The whole check, computed before the arm moves.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The targets, in layout order.
    pub targets: Vec<PlannedTarget>,
    /// The box every pose must lie in: the configured workspace intersected
    /// with the recorded touches' box (plus margin).
    pub workspace: Workspace,
    /// The contact plane z = a + b·x + c·y: the hand height at a touch as a
    /// function of the pen tip's base x, y, through the recorded touches.
    pub plane: [f64; 3],
}

/// A landmark the check can aim at: its observation and its recorded touch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckLandmark {
    /// The landmark.
    pub landmark_id: u32,
    /// Blob centre, px.
    pub u: f64,
    /// Blob centre, px.
    pub v: f64,
    /// Depth, mm.
    pub depth_mm: f64,
    /// The hand yaw recorded with its touch, degrees.
    pub phi_deg: f64,
    /// The recorded hand pose at the touch.
    pub touched_hand: DensoPose,
}

/// Why a check cannot run or stopped with an error.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckError {
    /// Nothing to aim at.
    #[error("no landmark has both a capture and a recorded touch: record some first")]
    NothingToCheck,
    /// A setting is unusable.
    #[error("check setting {name}: {message}")]
    Setting {
        /// The setting.
        name: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A target fails the motion guard; nothing was sent.
    #[error("landmark {landmark_id}: {reason}")]
    Guard {
        /// The landmark whose pose was refused (`u32::MAX`: the first lift).
        landmark_id: u32,
        /// The guard's words.
        reason: String,
    },
    /// The robot failed before the first trial.
    #[error("robot: {0}")]
    Robot(String),
    /// The tablet is not connected.
    #[error("no tablet is connected: the check needs the tablet to report the touches")]
    NoTablet,
}

/// Least-squares plane z = a + b·x + c·y through `points` (x, y, z); with
/// fewer than three points or collinear points, the mean height (a flat plane).
pub fn contact_plane(points: &[[f64; 3]]) -> [f64; 3] {
    let n = points.len() as f64;
    if points.is_empty() {
        return [0.0, 0.0, 0.0];
    }
    let mean_z = points.iter().map(|p| p[2]).sum::<f64>() / n;
    if points.len() < 3 {
        return [mean_z, 0.0, 0.0];
    }
    let mx = points.iter().map(|p| p[0]).sum::<f64>() / n;
    let my = points.iter().map(|p| p[1]).sum::<f64>() / n;
    let (mut sxx, mut sxy, mut syy, mut sxz, mut syz) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for p in points {
        let (x, y, z) = (p[0] - mx, p[1] - my, p[2] - mean_z);
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
        sxz += x * z;
        syz += y * z;
    }
    let det = sxx * syy - sxy * sxy;
    // Collinear (or coincident) touches do not fix a tilt.
    if det.abs() <= 1e-9 * (sxx * syy).max(1.0) {
        return [mean_z, 0.0, 0.0];
    }
    let b = (sxz * syy - syz * sxy) / det;
    let c = (syz * sxx - sxz * sxy) / det;
    [mean_z - b * mx - c * my, b, c]
}

/// Where the pen tip of `calibration` was at a recorded touch (base x, y) and
/// the hand's height there: the tablet's surface seen through the pen. The
/// plane must go through the tips, not the hand positions: with the pen off
/// the flange axis and the hand turning from touch to touch, a plane through
/// the hand positions is off by up to |pen offset| × tan(tablet tilt).
fn touched_tip(calibration: &Calibration, hand: &DensoPose) -> [f64; 3] {
    let pen = calibration
        .stage1
        .kinematics
        .pen_offset(&rotation_block(hand));
    [hand.x + pen[0], hand.y + pen[1], hand.z]
}

/// The hand height at which the pen of `calibration` meets the screen, with
/// the hand at base `xy` and yaw `phi_deg`: `plane` (see [`Plan::plane`]) at
/// the pen tip.
fn contact_height(plane: &[f64; 3], calibration: &Calibration, xy: [f64; 2], phi_deg: f64) -> f64 {
    let tip = calibration
        .stage1
        .kinematics
        .pen_offset(&HandOrientation::Yaw(phi_deg).block());
    plane[0] + plane[1] * (xy[0] + tip[0]) + plane[2] * (xy[1] + tip[1])
}

impl PlannedTarget {
    /// The target for `landmark_id` with the hand at base `xy` and yaw
    /// `phi_deg`: the contact height from `plane` at the pen tip of
    /// `calibration`, the poses `settings.safe_height_mm` above it and
    /// `settings.depth_limit_mm` below it.
    pub fn on_plane(
        plane: &[f64; 3],
        calibration: &Calibration,
        landmark_id: u32,
        xy: [f64; 2],
        phi_deg: f64,
        settings: &CheckSettings,
    ) -> PlannedTarget {
        let contact_z = contact_height(plane, calibration, xy, phi_deg);
        let at = |z: f64| DensoPose::downward(xy[0], xy[1], z, phi_deg);
        PlannedTarget {
            landmark_id,
            phi_deg,
            xy,
            contact_z,
            above: at(contact_z + settings.safe_height_mm),
            bottom: at(contact_z - settings.depth_limit_mm),
        }
    }
}

fn intersect(a: &Workspace, b: &Workspace) -> Workspace {
    Workspace {
        min: [0, 1, 2].map(|i| a.min[i].max(b.min[i])),
        max: [0, 1, 2].map(|i| a.max[i].min(b.max[i])),
    }
}

/// Plans the check: targets in the order of `aims`.
///
/// # Errors
/// [`CheckError::NothingToCheck`] or [`CheckError::Setting`].
pub fn plan(
    calibration: &Calibration,
    aims: &[CheckLandmark],
    settings: &CheckSettings,
    outer: &Workspace,
) -> Result<Plan, CheckError> {
    validate(settings)?;
    if aims.is_empty() {
        return Err(CheckError::NothingToCheck);
    }
    let hands: Vec<DensoPose> = aims.iter().map(|a| a.touched_hand).collect();
    let tips: Vec<[f64; 3]> = hands.iter().map(|h| touched_tip(calibration, h)).collect();
    let plane = contact_plane(&tips);
    let z_at = |x: f64, y: f64| plane[0] + plane[1] * x + plane[2] * y;
    let targets: Vec<PlannedTarget> = aims
        .iter()
        .map(|a| {
            let orientation = HandOrientation::Yaw(a.phi_deg);
            let xy = match settings.stage {
                CheckStage::Stage1 => {
                    calibration.hand_target_stage1(a.u, a.v, a.depth_mm, &orientation)
                }
                CheckStage::Final => calibration.hand_target(a.u, a.v, a.depth_mm, &orientation),
            };
            PlannedTarget::on_plane(&plane, calibration, a.landmark_id, xy, a.phi_deg, settings)
        })
        .collect();
    let m = settings.margin_mm;
    let fold = |f: fn(f64, f64) -> f64, init: f64, g: &dyn Fn(&DensoPose) -> f64| {
        hands.iter().map(g).fold(init, f)
    };
    let zs: Vec<f64> = tips.iter().map(|t| z_at(t[0], t[1])).collect();
    let zmin = zs.iter().copied().fold(f64::INFINITY, f64::min);
    let zmax = zs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let recorded = Workspace {
        min: [
            fold(f64::min, f64::INFINITY, &|h| h.x) - m,
            fold(f64::min, f64::INFINITY, &|h| h.y) - m,
            zmin - settings.depth_limit_mm - 1.0,
        ],
        max: [
            fold(f64::max, f64::NEG_INFINITY, &|h| h.x) + m,
            fold(f64::max, f64::NEG_INFINITY, &|h| h.y) + m,
            zmax + settings.safe_height_mm + 1.0,
        ],
    };
    Ok(Plan {
        targets,
        workspace: intersect(outer, &recorded),
        plane,
    })
}

/// A landmark the check of a 3-D calibration aims at: seen at (u, v) with
/// its depth in an image taken with the hand at `image_pose`, any pose (the
/// 3-D model holds from all of them), touched straight down at one of
/// `yaws_deg`.
#[derive(Debug, Clone, PartialEq)]
pub struct SeenAim {
    /// The landmark.
    pub landmark_id: u32,
    /// Blob centre, px.
    pub uv: [f64; 2],
    /// Depth, mm.
    pub depth_mm: f64,
    /// The hand pose of the image it was seen in.
    pub image_pose: DensoPose,
    /// The hand yaws it may be touched with, degrees, the one to prefer
    /// first (at least one).
    pub yaws_deg: Vec<f64>,
}

/// Plans the check of a 3-D calibration, targets in the order of `aims`:
/// for each, the hand pose straight down that puts the pen tip on the point
/// seen (the contact: the seen point is on the screen), the descent along the
/// base's z from `safe_height_mm` above it to `depth_limit_mm` below. The
/// box: `outer` within the hands of the `recorded` touches (x, y, plus the
/// margin) and the targets' heights. Each aim takes the first of its yaws
/// whose hand lies in the box (x, y), else its first (which the guard then
/// refuses in words). [`CheckSettings::stage`] does not apply (the 3-D model
/// has one stage).
///
/// # Errors
/// [`CheckError::NothingToCheck`] (no aim, or no recorded touch to bound the
/// box) or [`CheckError::Setting`].
pub fn plan_3d(
    params: &RigidParams,
    intrinsics: &Intrinsics,
    aims: &[SeenAim],
    recorded: &[DensoPose],
    settings: &CheckSettings,
    outer: &Workspace,
) -> Result<Plan, CheckError> {
    validate(settings)?;
    if aims.is_empty() || recorded.is_empty() || aims.iter().any(|a| a.yaws_deg.is_empty()) {
        return Err(CheckError::NothingToCheck);
    }
    let m = settings.margin_mm;
    let lo = |f: fn(&DensoPose) -> f64| recorded.iter().map(f).fold(f64::INFINITY, f64::min);
    let hi = |f: fn(&DensoPose) -> f64| recorded.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
    let (min, max) = (
        [lo(|h| h.x) - m, lo(|h| h.y) - m],
        [hi(|h| h.x) + m, hi(|h| h.y) + m],
    );
    let inside = |h: &DensoPose| (0..2).all(|i| (min[i]..=max[i]).contains(&[h.x, h.y][i]));
    let mut tips = Vec::with_capacity(aims.len());
    let targets: Vec<PlannedTarget> = aims
        .iter()
        .map(|a| {
            let tip = params.seen_point(intrinsics, &a.image_pose, a.uv, a.depth_mm);
            let hand_at = |phi: f64| {
                let down = DensoPose::downward(0.0, 0.0, 0.0, phi);
                (
                    phi,
                    params.hand_pose_for_tip(&tip, [down.rx, down.ry, down.rz]),
                )
            };
            let (phi_deg, hand) = a
                .yaws_deg
                .iter()
                .map(|&phi| hand_at(phi))
                .find(|(_, h)| inside(h))
                .unwrap_or_else(|| hand_at(a.yaws_deg[0]));
            tips.push([tip.x, tip.y, hand.z]);
            let at = |z: f64| DensoPose { z, ..hand };
            PlannedTarget {
                landmark_id: a.landmark_id,
                phi_deg,
                xy: [hand.x, hand.y],
                contact_z: hand.z,
                above: at(hand.z + settings.safe_height_mm),
                bottom: at(hand.z - settings.depth_limit_mm),
            }
        })
        .collect();
    let zmin = targets
        .iter()
        .map(|t| t.bottom.z)
        .fold(f64::INFINITY, f64::min);
    let zmax = targets
        .iter()
        .map(|t| t.above.z)
        .fold(f64::NEG_INFINITY, f64::max);
    let recorded_box = Workspace {
        min: [min[0], min[1], zmin - 1.0],
        max: [max[0], max[1], zmax + 1.0],
    };
    Ok(Plan {
        targets,
        workspace: intersect(outer, &recorded_box),
        plane: contact_plane(&tips),
    })
}

fn validate(s: &CheckSettings) -> Result<(), CheckError> {
    let bad = |name, message: String| Err(CheckError::Setting { name, message });
    if s.trials == 0 || s.trials > 100 {
        return bad("trials", format!("must be 1 to 100, not {}", s.trials));
    }
    if !(s.safe_height_mm.is_finite() && s.safe_height_mm > 0.0 && s.safe_height_mm <= 100.0) {
        return bad(
            "safe_height_mm",
            format!("must be in (0, 100] mm, not {}", s.safe_height_mm),
        );
    }
    if !(s.depth_limit_mm.is_finite() && s.depth_limit_mm >= 0.0 && s.depth_limit_mm <= 10.0) {
        return bad(
            "depth_limit_mm",
            format!("must be in [0, 10] mm, not {}", s.depth_limit_mm),
        );
    }
    for (name, v) in [
        ("travel_speed_percent", s.travel_speed_percent),
        ("descent_speed_percent", s.descent_speed_percent),
    ] {
        if !(v.is_finite() && v > 0.0 && v <= 100.0) {
            return bad(name, format!("must be in (0, 100] %, not {v}"));
        }
    }
    if !(s.margin_mm.is_finite() && s.margin_mm >= 0.0) {
        return bad("margin_mm", format!("must be ≥ 0 mm, not {}", s.margin_mm));
    }
    Ok(())
}

/// How one trial ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum TrialOutcome {
    /// The tablet reported the touch and the arm was halted there.
    Touched {
        /// Δ = contact − landmark as the tablet reported it.
        delta: Delta,
        /// |Δ|, CSS px.
        error_px: f64,
        /// |Δ|, mm.
        error_mm: f64,
    },
    /// The descent reached the depth limit without a touch.
    NoTouch,
    /// The trial was interrupted (stop, console or tablet lost, robot error).
    Incomplete {
        /// Why, in words.
        reason: String,
    },
}

/// One trial, kept whatever its outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Trial {
    /// The check it belongs to.
    pub check_no: u32,
    /// The landmark aimed at.
    pub landmark_id: u32,
    /// 0-based trial number for this landmark.
    pub trial: u32,
    /// The target.
    pub target: PlannedTarget,
    /// How it ended.
    pub outcome: TrialOutcome,
    /// The hand pose where the arm stopped (at the touch, the depth limit or
    /// the interruption), when it could be read.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stopped_at: Option<DensoPose>,
}

/// One landmark's row of the report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LandmarkError {
    /// The landmark.
    pub landmark_id: u32,
    /// Trials that touched.
    pub touched: u32,
    /// Trials run (all outcomes).
    pub trials: u32,
    /// Mean |Δ| over the touched trials, CSS px (`None`: no touch).
    pub mean_px: Option<f64>,
    /// Mean |Δ|, mm.
    pub mean_mm: Option<f64>,
    /// Mean Δx, CSS px.
    pub mean_dx: Option<f64>,
    /// Mean Δy, CSS px.
    pub mean_dy: Option<f64>,
}

/// The check's report: per-landmark and mean touching error (Tables 9, 12).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckReport {
    /// The check.
    pub check_no: u32,
    /// One row per landmark, in the order they were touched.
    pub landmarks: Vec<LandmarkError>,
    /// Mean of the per-landmark means, CSS px.
    pub mean_px: Option<f64>,
    /// Mean of the per-landmark means, mm.
    pub mean_mm: Option<f64>,
    /// True if every planned trial ran to a touch or the depth limit.
    pub complete: bool,
    /// Every trial.
    pub trials: Vec<Trial>,
}

/// The report of check `check_no` from its trials (`planned`: trials per
/// landmark × landmarks, to tell a finished check from an interrupted one).
pub fn report(check_no: u32, trials: &[Trial], planned: usize) -> CheckReport {
    let mine: Vec<&Trial> = trials.iter().filter(|t| t.check_no == check_no).collect();
    let mut order: Vec<u32> = Vec::new();
    for t in &mine {
        if !order.contains(&t.landmark_id) {
            order.push(t.landmark_id);
        }
    }
    let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let landmarks: Vec<LandmarkError> = order
        .iter()
        .map(|&id| {
            let of: Vec<&&Trial> = mine.iter().filter(|t| t.landmark_id == id).collect();
            let mut px = Vec::new();
            let mut mm = Vec::new();
            let mut dx = Vec::new();
            let mut dy = Vec::new();
            for t in &of {
                if let TrialOutcome::Touched {
                    delta,
                    error_px,
                    error_mm,
                } = &t.outcome
                {
                    px.push(*error_px);
                    mm.push(*error_mm);
                    dx.push(delta.dx);
                    dy.push(delta.dy);
                }
            }
            LandmarkError {
                landmark_id: id,
                touched: px.len() as u32,
                trials: of.len() as u32,
                mean_px: mean(&px),
                mean_mm: mean(&mm),
                mean_dx: mean(&dx),
                mean_dy: mean(&dy),
            }
        })
        .collect();
    let per_px: Vec<f64> = landmarks.iter().filter_map(|l| l.mean_px).collect();
    let per_mm: Vec<f64> = landmarks.iter().filter_map(|l| l.mean_mm).collect();
    let complete = mine.len() == planned
        && mine
            .iter()
            .all(|t| !matches!(t.outcome, TrialOutcome::Incomplete { .. }));
    CheckReport {
        check_no,
        landmarks,
        mean_px: mean(&per_px),
        mean_mm: mean(&per_mm),
        complete,
        trials: mine.into_iter().cloned().collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_contact_plane_recovers_a_tilted_screen() {
        let points: Vec<[f64; 3]> = [(290.0, 0.0), (350.0, 10.0), (400.0, 60.0), (300.0, 80.0)]
            .iter()
            .map(|&(x, y)| [x, y, 200.0 + 0.2 * x - 0.1 * y])
            .collect();
        let p = contact_plane(&points);
        assert!(
            (p[0] - 200.0).abs() < 1e-9 && (p[1] - 0.2).abs() < 1e-12,
            "{p:?}"
        );
        assert!((p[2] + 0.1).abs() < 1e-12, "{p:?}");
        let flat = contact_plane(&points[..2]);
        assert_eq!(flat[1..], [0.0, 0.0]);
    }

    /// The screen under the paper's touches in these tests: tilted 0.2 / −0.1
    /// mm per mm.
    fn tilted_screen(x: f64, y: f64) -> f64 {
        170.0 + 0.2 * x - 0.1 * y
    }

    /// The paper's calibration (default fit) and its nine landmarks as check
    /// aims at yaw 45°, each recorded touch at the height of
    /// [`tilted_screen`] under its pen tip.
    fn paper_aims() -> (Calibration, Vec<CheckLandmark>) {
        use crate::calibration::{FitSettings, Model, calibrate};
        use crate::dataset::Dataset;
        let ds = Dataset::from_json(include_str!("../../../fixtures/sato2023.json")).unwrap();
        let problem = ds.problem();
        let c = calibrate(
            &problem,
            &ds.intrinsics,
            &FitSettings::fast(Model::HTM, 1),
            &mut |_| std::ops::ControlFlow::Continue(()),
        )
        .unwrap();
        let k = &c.stage1.kinematics;
        let aims: Vec<CheckLandmark> = ds
            .landmarks
            .iter()
            .map(|l| {
                let mut hand = l.touch.hand;
                let pen = k.pen_offset(&rotation_block(&hand));
                hand.z = tilted_screen(hand.x + pen[0], hand.y + pen[1]);
                CheckLandmark {
                    landmark_id: l.id,
                    u: l.image.u,
                    v: l.image.v,
                    depth_mm: l.depth_mm,
                    phi_deg: 45.0,
                    touched_hand: hand,
                }
            })
            .collect();
        (c, aims)
    }

    #[test]
    fn the_contact_height_follows_the_pen_tip_not_the_hand() {
        // The paper's calibration (pen ≈ 32 mm off the flange axis) over a
        // screen tilted 0.2 / −0.1 mm per mm: each recorded hand height is
        // the screen's height under the pen tip, and the check aims at yaws
        // other than the recorded ones.
        let (c, aims) = paper_aims();
        let screen = tilted_screen;
        let k = &c.stage1.kinematics;
        let everywhere = Workspace {
            min: [-1e4; 3],
            max: [1e4; 3],
        };
        let plan = plan(&c, &aims, &CheckSettings::default(), &everywhere).unwrap();
        let mut worst: f64 = 0.0;
        for t in &plan.targets {
            let pen = k.pen_offset(&HandOrientation::Yaw(t.phi_deg).block());
            let want = screen(t.xy[0] + pen[0], t.xy[1] + pen[1]);
            worst = worst.max((t.contact_z - want).abs());
        }
        // A plane through the hand positions would be off by up to
        // |pen| · |∇z| ≈ 32 · 0.22 ≈ 7 mm here.
        assert!(worst < 1e-9, "contact height off by {worst} mm");
    }

    /// The box the check's poses must lie in is the configured workspace
    /// intersected with the recorded touches' box: x and y the touched hands'
    /// range widened by the margin, z from the depth limit below the lowest
    /// contact to the safe height above the highest (1 mm more each way).
    /// Worked out here from the touched hands, with a workspace that cuts
    /// the recorded box on two sides and leaves it on the others.
    #[test]
    fn the_guard_box_is_the_workspace_within_the_recorded_touches() {
        let (c, aims) = paper_aims();
        let s = CheckSettings::default();
        let hands: Vec<DensoPose> = aims.iter().map(|a| a.touched_hand).collect();
        let lo = |f: fn(&DensoPose) -> f64| hands.iter().map(f).fold(f64::INFINITY, f64::min);
        let hi = |f: fn(&DensoPose) -> f64| hands.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
        let (x0, x1) = (lo(|h| h.x), hi(|h| h.x));
        let (y0, y1) = (lo(|h| h.y), hi(|h| h.y));
        // Cut x from above and y from below, 5 mm inside the touches.
        let outer = Workspace {
            min: [-1e4, y0 + 5.0, -1e4],
            max: [x1 - 5.0, 1e4, 1e4],
        };
        let plan = plan(&c, &aims, &s, &outer).unwrap();
        let w = plan.workspace;
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert!(close(w.min[0], x0 - s.margin_mm), "{w:?}");
        assert!(close(w.max[0], x1 - 5.0), "{w:?}");
        assert!(close(w.min[1], y0 + 5.0), "{w:?}");
        assert!(close(w.max[1], y1 + s.margin_mm), "{w:?}");
        // z: the contact plane at the touched tips spans the touches'
        // heights (the plane is exact through them here).
        let (z0, z1) = (lo(|h| h.z), hi(|h| h.z));
        assert!(
            (w.min[2] - (z0 - s.depth_limit_mm - 1.0)).abs() < 1e-6,
            "{w:?}"
        );
        assert!(
            (w.max[2] - (z1 + s.safe_height_mm + 1.0)).abs() < 1e-6,
            "{w:?}"
        );
    }

    #[test]
    fn a_3d_plan_puts_the_pen_tip_on_the_point_seen_from_any_pose() {
        // A tablet tilted 8° about x, a camera off the flange axis and
        // turned, a pen 150 mm long and 20 mm off the axis; landmarks seen
        // from a pose turned and leaning 10°, touched at other yaws.
        let params = RigidParams {
            hand_to_camera: DensoPose::new(40.0, -60.0, 30.0, 2.0, -3.0, 91.0),
            pen_tip: [20.0, -5.0, 150.0],
            base_to_tablet: DensoPose::new(300.0, -80.0, 20.0, 188.0, 0.0, 90.0),
        };
        let intrinsics = Intrinsics {
            fx: 615.0,
            fy: 615.0,
            cx: 320.0,
            cy: 240.0,
            width: 640,
            height: 480,
        };
        let image_pose = DensoPose::new(330.0, 10.0, 420.0, 190.0, -4.0, 150.0);
        let tablet = params.base_to_tablet.to_isometry();
        let camera = params.base_to_camera(&image_pose);
        let page = [(10.0, 20.0), (60.0, 20.0), (35.0, 90.0), (80.0, 120.0)];
        let aims: Vec<SeenAim> = page
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| {
                let on_screen = tablet * nalgebra::Point3::new(x, y, 0.0);
                let (u, v, depth) = intrinsics
                    .project(&camera.inverse_transform_point(&on_screen))
                    .unwrap();
                SeenAim {
                    landmark_id: i as u32,
                    uv: [u, v],
                    depth_mm: depth,
                    image_pose,
                    yaws_deg: vec![[0.0, 45.0, 90.0, -30.0][i]],
                }
            })
            .collect();
        let recorded: Vec<DensoPose> = aims
            .iter()
            .map(|a| DensoPose::downward(300.0 + 5.0 * a.landmark_id as f64, -40.0, 175.0, 0.0))
            .collect();
        let everywhere = Workspace {
            min: [-1e4; 3],
            max: [1e4; 3],
        };
        let settings = CheckSettings::default();
        let plan = plan_3d(
            &params,
            &intrinsics,
            &aims,
            &recorded,
            &settings,
            &everywhere,
        )
        .unwrap();
        for (t, &(x, y)) in plan.targets.iter().zip(&page) {
            let want = tablet * nalgebra::Point3::new(x, y, 0.0);
            let tip =
                |hand: &DensoPose| hand.to_isometry() * nalgebra::Point3::from(params.pen_tip);
            let contact = DensoPose {
                z: t.contact_z,
                ..t.above
            };
            assert!(
                (tip(&contact) - want).norm() < 1e-9,
                "landmark {}",
                t.landmark_id
            );
            assert!((t.above.z - t.contact_z - settings.safe_height_mm).abs() < 1e-12);
            assert!((t.contact_z - t.bottom.z - settings.depth_limit_mm).abs() < 1e-12);
            let down = DensoPose::downward(0.0, 0.0, 0.0, t.phi_deg);
            assert_eq!(
                [t.above.rx, t.above.ry, t.above.rz],
                [down.rx, down.ry, down.rz]
            );
        }
        // The box: the recorded hands' x, y plus the margin, the targets' heights.
        let w = plan.workspace;
        assert_eq!([w.min[0], w.max[0]], [300.0 - 15.0, 315.0 + 15.0]);
        assert_eq!([w.min[1], w.max[1]], [-40.0 - 15.0, -40.0 + 15.0]);
        assert!(
            plan.targets
                .iter()
                .all(|t| w.min[2] < t.bottom.z && t.above.z < w.max[2])
        );
        assert_eq!(
            plan_3d(&params, &intrinsics, &aims, &[], &settings, &everywhere),
            Err(CheckError::NothingToCheck)
        );
        // A yaw whose hand would leave the recorded touches' box is passed
        // over for the next one; with none inside, the first is kept.
        let first = &plan.targets[0];
        let mut tight = aims[..1].to_vec();
        let hands = [DensoPose {
            x: first.xy[0],
            y: first.xy[1],
            ..first.above
        }];
        let tight_settings = CheckSettings {
            margin_mm: 1.0,
            ..settings
        };
        let mut chosen = |yaws: Vec<f64>| {
            tight[0].yaws_deg = yaws;
            plan_3d(
                &params,
                &intrinsics,
                &tight,
                &hands,
                &tight_settings,
                &everywhere,
            )
            .unwrap()
            .targets[0]
                .phi_deg
        };
        assert_eq!(chosen(vec![180.0, 0.0]), 0.0);
        assert_eq!(chosen(vec![180.0, 90.0]), 180.0);
    }

    fn trial(id: u32, n: u32, outcome: TrialOutcome) -> Trial {
        let pose = DensoPose::downward(0.0, 0.0, 0.0, 90.0);
        Trial {
            check_no: 1,
            landmark_id: id,
            trial: n,
            target: PlannedTarget {
                landmark_id: id,
                phi_deg: 90.0,
                xy: [0.0, 0.0],
                contact_z: 0.0,
                above: pose,
                bottom: pose,
            },
            outcome,
            stopped_at: None,
        }
    }

    fn touched(dx: f64, dy: f64) -> TrialOutcome {
        let k = 0.19;
        TrialOutcome::Touched {
            delta: Delta {
                landmark_id: 0,
                dx,
                dy,
                dx_mm: k * dx,
                dy_mm: k * dy,
            },
            error_px: dx.hypot(dy),
            error_mm: k * dx.hypot(dy),
        }
    }

    #[test]
    fn the_report_averages_per_landmark_then_over_landmarks() {
        let trials = vec![
            trial(0, 0, touched(3.0, 4.0)),
            trial(0, 1, touched(0.0, 1.0)),
            trial(1, 0, touched(0.0, 2.0)),
            trial(1, 1, TrialOutcome::NoTouch),
        ];
        let r = report(1, &trials, 4);
        assert!(r.complete);
        assert_eq!(r.landmarks[0].mean_px, Some(3.0));
        assert_eq!(r.landmarks[1].mean_px, Some(2.0));
        assert_eq!(r.landmarks[1].touched, 1);
        assert_eq!(r.mean_px, Some(2.5));
        let mut cut = trials.clone();
        cut[3].outcome = TrialOutcome::Incomplete {
            reason: "stopped".into(),
        };
        assert!(!report(1, &cut, 4).complete);
        assert!(!report(1, &trials[..3], 4).complete);
    }
}
