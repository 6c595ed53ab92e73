//! The drift check: does an existing calibration still hold, and if not, which
//! part moved — the tablet, the camera on the hand, or the tool?
//!
//! Inputs: a fresh image of the landmarks from the capture pose (optional but
//! needed to see the camera), and two or three autonomous touches of landmarks
//! at the calibration's own hand targets ([`plan`]) at different yaws, with
//! the tablet's offsets. What each fault does:
//!
//! | moved | fresh image vs calibration | blind touches (stored targets) |
//! |---|---|---|
//! | tablet by d | every landmark shifts by d | every touch misses by d, whatever the yaw |
//! | camera (bumped) | landmarks shift (≈ depth·angle), not matched by the touches | hit |
//! | tool by δp | unchanged | miss by −B(φ)·δp: turns with the yaw |
//!
//! So the touch errors e_m = r_m − h_m (compensated minus predicted hand, mm)
//! are fitted as e_m = d − B_m·δp (linear least squares, 4 unknowns: two
//! touches at yaws 180° apart determine them, a third adds a check), and what
//! the image shift s_m = x^bi_new − x^bi_old does not explain by d is the
//! camera's: its mean over the landmarks, divided by the depth, is a tilt, its
//! rotation about the landmarks' centroid a roll about the optical axis. When
//! the camera has not moved, the image shift is the tablet's shift, measured
//! far more precisely than by the touches (whose misses also carry the
//! calibration's own touching error, ≈ 0.2–0.3 mm), and the tool change is
//! re-fitted with it.
//! Limitation: a *rotation* of the tablet in its plane reads as a camera roll
//! plus a shift (two or three touches cannot resolve it); the verdict says so.
//! Pure.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::map::{Stages, TargetMap};
use super::pen::{PenError, PenTouch, TouchTarget, prepare, yaw_spread};
use crate::calibration::HandOrientation;

/// Flag limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DriftThresholds {
    /// Tablet shift, mm.
    pub tablet_mm: f64,
    /// Tool offset change, mm.
    pub tool_mm: f64,
    /// Camera tilt or roll, degrees.
    pub camera_deg: f64,
}

impl Default for DriftThresholds {
    /// 0.5 mm, 0.5 mm, 0.25° (a 0.25° tilt moves the tip by about 0.75 mm at the
    /// paper's 170 mm depth). The camera's tilt is read against the touches,
    /// whose misses carry the calibration's own touching error, hence the
    /// wider margin; on the simulated paper cell the check's worst readings
    /// without drift are listed in the usage tests.
    fn default() -> Self {
        DriftThresholds {
            tablet_mm: 0.5,
            tool_mm: 0.5,
            camera_deg: 0.25,
        }
    }
}

/// A landmark in the fresh image from the capture pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sighting {
    /// Landmark id (as in the calibration).
    pub id: u32,
    /// Column, px.
    pub u: f64,
    /// Row, px.
    pub v: f64,
    /// Depth, mm.
    pub depth: f64,
}

/// A planned autonomous touch: the landmark, the yaw and the hand x, y the
/// calibration predicts for it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlannedTouch {
    /// Landmark id.
    pub id: u32,
    /// Hand yaw φ, degrees (DENSO (180, 0, 180 − φ)).
    pub yaw_deg: f64,
    /// Hand x, y, base mm.
    pub hand_xy: [f64; 2],
}

/// What the image says about the camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraDrift {
    /// Landmarks compared.
    pub landmarks: usize,
    /// Mean shift of the landmarks in the fresh image against the
    /// calibration's, base mm (a tablet shift, a camera tilt, or both).
    pub image_shift_mm: [f64; 2],
    /// Mean image shift of the landmarks (base mm) not explained by the
    /// tablet's shift.
    pub shift_mm: [f64; 2],
    /// That shift as a tilt of the camera at the mean depth, degrees.
    pub tilt_deg: f64,
    /// Rotation of the landmarks about their centroid, degrees (a roll of the
    /// camera about its optical axis, or a rotation of the tablet).
    pub roll_deg: f64,
    /// Over the threshold.
    pub moved: bool,
}

/// The drift check's findings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriftReport {
    /// Nothing moved beyond the thresholds.
    pub holds: bool,
    /// Estimated tablet shift since calibration, base mm.
    pub tablet_shift_mm: [f64; 2],
    /// Its length over the threshold.
    pub tablet_moved: bool,
    /// Estimated change of the tool offset (hand frame), mm.
    pub tool_change_mm: [f64; 2],
    /// Its length over the threshold.
    pub tool_changed: bool,
    /// The camera, when a fresh image was given.
    pub camera: Option<CameraDrift>,
    /// RMS of the touches' residuals after the fit, mm (0 with two touches).
    pub touch_residual_mm: f64,
    /// The thresholds used.
    pub thresholds: DriftThresholds,
    /// One line per finding, for the operator.
    pub verdict: Vec<String>,
}

/// Why the check cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DriftError {
    /// The touches are unusable.
    #[error(transparent)]
    Touch(#[from] PenError),
    /// The touches cannot tell tablet from tool.
    #[error(
        "the touches cannot separate a tablet shift from a tool change: give 2 or 3 touches at \
         yaws that differ (best 180° apart; span {spread_deg:.0}°)"
    )]
    Degenerate {
        /// Yaw range spanned, degrees.
        spread_deg: f64,
    },
    /// A sighting names an unknown landmark or has a bad number.
    #[error("sighting {index}: {message}")]
    Sighting {
        /// Index in the list.
        index: usize,
        /// What is wrong.
        message: String,
    },
}

/// The autonomous touches to make: `n` (2 or 3) landmarks spread over the
/// area, at yaws 90°, −90° (and 0°), with the calibration's hand targets.
pub fn plan(map: &TargetMap, n: usize) -> Vec<PlannedTouch> {
    let n = n.clamp(2, 3).min(map.landmarks.len());
    let pts: Vec<[f64; 2]> = map.landmarks.iter().map(|l| l.camera_xy).collect();
    let d2 = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    // The farthest pair, then the landmark nearest their midpoint (the centre).
    let mut best = (0, 0, -1.0);
    for i in 0..pts.len() {
        for j in i + 1..pts.len() {
            let d = d2(pts[i], pts[j]);
            if d > best.2 {
                best = (i, j, d);
            }
        }
    }
    let mut chosen = vec![best.0, best.1];
    if n == 3 {
        let mid = [
            (pts[best.0][0] + pts[best.1][0]) / 2.0,
            (pts[best.0][1] + pts[best.1][1]) / 2.0,
        ];
        if let Some(c) = (0..pts.len())
            .filter(|i| !chosen.contains(i))
            .min_by(|&a, &b| d2(pts[a], mid).total_cmp(&d2(pts[b], mid)))
        {
            chosen.push(c);
        }
    }
    let s2 = map.uses_stage2(Stages::Calibrated);
    chosen
        .into_iter()
        .zip([90.0, -90.0, 0.0])
        .map(|(i, yaw)| {
            // Aimed at the tablet model's landmark, as `check` assumes.
            let l = &map.landmarks[i];
            PlannedTouch {
                id: l.id,
                yaw_deg: yaw,
                hand_xy: map.hand_xy_for_tip(l.tablet_xy, &HandOrientation::Yaw(yaw).block(), s2),
            }
        })
        .collect()
}

/// Runs the check on the touches (2 or more, at the planned or any targets)
/// and an optional fresh image (empty: the camera is not checked).
///
/// # Errors
/// Unusable touches or sightings; touches whose yaws cannot separate the
/// tablet from the tool.
pub fn check(
    map: &TargetMap,
    touches: &[PenTouch],
    image: &[Sighting],
    thresholds: &DriftThresholds,
) -> Result<DriftReport, DriftError> {
    if touches.len() < 2 {
        return Err(PenError::TooFewTouches(touches.len()).into());
    }
    let s2 = map.uses_stage2(Stages::Calibrated);
    let prep = prepare(map, touches)?;
    let spread = yaw_spread(
        &prep
            .iter()
            .map(|p| p.block[1][0].atan2(p.block[0][0]).to_degrees())
            .collect::<Vec<_>>(),
    );
    // Unknowns (dx, dy, δpx, δpy); rows e_m = d − B_m·δp.
    let n = prep.len();
    let mut a = DMatrix::zeros(2 * n, 4);
    let mut e = DVector::zeros(2 * n);
    for (m, p) in prep.iter().enumerate() {
        let predicted = map.hand_xy_for_tip(p.aimed, &p.block, s2);
        for r in 0..2 {
            a[(2 * m + r, r)] = 1.0;
            a[(2 * m + r, 2)] = -p.block[r][0];
            a[(2 * m + r, 3)] = -p.block[r][1];
            e[2 * m + r] = p.hand[r] - predicted[r];
        }
    }
    let svd = crate::calibration::bounded::svd(a.clone())
        .ok_or(DriftError::Degenerate { spread_deg: spread })?;
    let smin = svd
        .singular_values
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    if smin < 0.2 {
        return Err(DriftError::Degenerate { spread_deg: spread });
    }
    let x = svd
        .solve(&e, 1e-12)
        .map_err(|_| DriftError::Degenerate { spread_deg: spread })?;
    let resid = &a * &x - &e;
    let dof = (2 * n).saturating_sub(4);
    let touch_residual_mm = if dof > 0 {
        (resid.norm_squared() / dof as f64).sqrt()
    } else {
        0.0
    };
    let mut d = [x[0], x[1]];
    let mut dp = [x[2], x[3]];
    let camera = if image.is_empty() {
        None
    } else {
        Some(camera_drift(map, image, d, thresholds)?)
    };
    let camera_moved = camera.is_some_and(|c| c.moved);
    if let Some(c) = camera.filter(|c| !c.moved) {
        // The camera agrees with the touches, so the image's shift is the
        // tablet's, measured far more precisely (every landmark, no touch
        // noise, none of the calibration's own touching error); the tool
        // change is then re-fitted with that shift fixed: B·δp = d − e.
        d = c.image_shift_mm;
        let (mut btb, mut btr) = (nalgebra::Matrix2::zeros(), nalgebra::Vector2::zeros());
        for (m, p) in prep.iter().enumerate() {
            let b =
                nalgebra::Matrix2::new(p.block[0][0], p.block[0][1], p.block[1][0], p.block[1][1]);
            let r = nalgebra::Vector2::new(d[0] - e[2 * m], d[1] - e[2 * m + 1]);
            btb += b.transpose() * b;
            btr += b.transpose() * r;
        }
        if let Some(inv) = btb.try_inverse() {
            let v = inv * btr;
            dp = [v.x, v.y];
        }
    }
    let norm = |v: [f64; 2]| v[0].hypot(v[1]);
    let tablet_moved = norm(d) > thresholds.tablet_mm;
    let tool_changed = norm(dp) > thresholds.tool_mm;
    let mut verdict = Vec::new();
    if tablet_moved {
        verdict.push(format!(
            "tablet moved by {:.2} mm (base x {:+.2}, y {:+.2}): the camera and pen calibration \
             are unaffected, but the stored landmark positions are stale",
            norm(d),
            d[0],
            d[1]
        ));
    }
    if let Some(c) = &camera {
        if c.moved {
            verdict.push(format!(
                "camera moved on the hand: tilt {:.2}°, roll {:.2}° (image shift {:.2} mm not \
                 explained by the tablet): re-calibrate (a tablet rotation in its plane also \
                 reads as roll)",
                c.tilt_deg,
                c.roll_deg,
                norm(c.shift_mm)
            ));
        }
    } else {
        verdict.push("camera not checked: no fresh image from the capture pose".into());
    }
    if tool_changed {
        verdict.push(format!(
            "tool offset changed by {:.2} mm (hand x {:+.2}, y {:+.2}): re-calibrate the pen \
             (`tabletcal recalibrate-pen`)",
            norm(dp),
            dp[0],
            dp[1]
        ));
    }
    let holds = !tablet_moved && !tool_changed && !camera_moved;
    if holds {
        verdict.insert(
            0,
            format!(
                "calibration holds: tablet {:.2} mm, tool {:.2} mm{} within limits",
                norm(d),
                norm(dp),
                camera.map_or(String::new(), |c| format!(
                    ", camera tilt {:.2}° roll {:.2}°",
                    c.tilt_deg, c.roll_deg
                ))
            ),
        );
    }
    Ok(DriftReport {
        holds,
        tablet_shift_mm: d,
        tablet_moved,
        tool_change_mm: dp,
        tool_changed,
        camera,
        touch_residual_mm,
        thresholds: *thresholds,
        verdict,
    })
}

fn camera_drift(
    map: &TargetMap,
    image: &[Sighting],
    tablet_shift: [f64; 2],
    thresholds: &DriftThresholds,
) -> Result<CameraDrift, DriftError> {
    let mut old = Vec::new();
    let mut new = Vec::new();
    let mut depth = 0.0;
    for (index, s) in image.iter().enumerate() {
        let bad = |message: String| DriftError::Sighting { index, message };
        if ![s.u, s.v, s.depth].iter().all(|v| v.is_finite()) || s.depth <= 0.0 {
            return Err(bad("u, v must be finite and depth positive".into()));
        }
        let l = map
            .landmark(s.id)
            .ok_or_else(|| bad(format!("the calibration has no landmark {}", s.id)))?;
        let t = map.intrinsics.deproject(s.u, s.v, s.depth);
        old.push(l.camera_xy);
        new.push(map.kinematics().camera_to_base([t.x, t.y, t.z]));
        depth += s.depth;
    }
    let n = old.len() as f64;
    depth /= n;
    // Shift not explained by the tablet.
    let r: Vec<[f64; 2]> = old
        .iter()
        .zip(&new)
        .map(|(o, w)| [w[0] - o[0] - tablet_shift[0], w[1] - o[1] - tablet_shift[1]])
        .collect();
    let mean = [
        r.iter().map(|v| v[0]).sum::<f64>() / n,
        r.iter().map(|v| v[1]).sum::<f64>() / n,
    ];
    let c = [
        old.iter().map(|v| v[0]).sum::<f64>() / n,
        old.iter().map(|v| v[1]).sum::<f64>() / n,
    ];
    let (mut cross, mut dot) = (0.0, 0.0);
    for (o, rv) in old.iter().zip(&r) {
        let a = [o[0] - c[0], o[1] - c[1]];
        let b = [a[0] + rv[0] - mean[0], a[1] + rv[1] - mean[1]];
        cross += a[0] * b[1] - a[1] * b[0];
        dot += a[0] * b[0] + a[1] * b[1];
    }
    let roll_deg = if old.len() >= 2 {
        cross.atan2(dot).to_degrees()
    } else {
        0.0
    };
    let tilt_deg = (mean[0].hypot(mean[1]) / depth).atan().to_degrees();
    let raw = [mean[0] + tablet_shift[0], mean[1] + tablet_shift[1]];
    Ok(CameraDrift {
        landmarks: old.len(),
        image_shift_mm: raw,
        shift_mm: mean,
        tilt_deg,
        roll_deg,
        moved: tilt_deg > thresholds.camera_deg || roll_deg.abs() > thresholds.camera_deg,
    })
}

/// A touch of a planned landmark as [`check`] takes it.
pub fn planned_touch(
    p: &PlannedTouch,
    hand: crate::geometry::DensoPose,
    delta_css: [f64; 2],
) -> PenTouch {
    PenTouch {
        target: TouchTarget::Landmark(p.id),
        hand,
        delta_css,
    }
}
