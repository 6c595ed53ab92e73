//! The 3-D model's quality report: the touching error to expect on points
//! the fit has not seen, from hold-out refits; the parameters' standard
//! errors and strongest correlations; and warnings in words on too little
//! pose variety, the height gauge, and samples set aside. Pure.
//!
//! **The expected touching error.** A target aimed at a landmark the camera
//! sees lands off where the page drew it by e_cam − e_pen, both in the
//! fitted tablet's page frame: e_cam is where the camera chain puts the
//! landmark minus where it is, e_pen where the pen chain puts the tip minus
//! where the tablet measured the contact, at the hand pose of the touch
//! ([`Problem3d::plane_errors`]; the tablet's own error cancels in the
//! difference). The report holds out, in each refit, one camera fold and one
//! touch fold together, refits from the full fit ([`rigid::refit`]), and
//! averages |e_cam − e_pen| over every pair of a held-out camera point and a
//! held-out touch of the same refit: the error of aiming at a point seen from
//! a pose the fit never used and touching it from a hand pose the fit never
//! used. Nothing is assumed about the noise's shape; the held-out camera
//! points carry their own measurement noise, as a fresh point does.
//!
//! Camera folds are the captures when there are three or more (so the
//! figure is for points seen from a pose not in the fit, the any-pose claim
//! itself); with one or two captures, holding one out would leave a refit
//! that is not the fit being judged, so the folds are landmark ids instead
//! (every capture's view of them held out together). Touch folds are one
//! touch each up to [`LOO_TOUCHES`] touches, else [`TOUCH_FOLDS`]
//! interleaved folds in recording order. The refits pair camera fold r mod
//! Kc with touch fold r mod Kt, max(Kc, Kt) of them, so every sample is held
//! out once at least.

use nalgebra::Rotation3;
use serde::{Deserialize, Serialize};

use crate::calibration::rigid::{
    self, CAMERA_Z, N_PARAMS, PARAMETER_NAMES, Problem3d, RigidError, RigidFit,
};
use crate::dataset::v2::DatasetV2;

/// Up to this many touches, each is its own fold.
pub const LOO_TOUCHES: usize = 12;

/// Interleaved touch folds above [`LOO_TOUCHES`], and the most landmark
/// folds.
pub const TOUCH_FOLDS: usize = 8;

/// Correlations at least this strong are listed.
pub const LISTED_CORRELATION: f64 = 0.9;

/// A correlation this strong is warned about: the data hardly tell the two
/// parameters apart.
pub const WARNED_CORRELATION: f64 = 0.99;

/// Captures whose hand poses all lie within this angle of each other, and
/// within [`VARIETY_MM`] of each other, give too little pose variety.
pub const VARIETY_DEG: f64 = 10.0;

/// See [`VARIETY_DEG`], mm.
pub const VARIETY_MM: f64 = 20.0;

/// Touches whose hand orientations all lie within this angle of each other
/// leave the pen's offset on the hand trading with the tablet's position.
pub const TOUCH_TURN_DEG: f64 = 30.0;

/// A sample the robust weight kept less than this share of is warned about
/// (a whitened residual beyond twice the Huber threshold: with a hundred
/// camera points a few mildly down-weighted ones are only noise).
pub const WARNED_WEIGHT: f64 = 0.5;

/// Fewer touches than this make the held-out figure a rough one.
pub const FEW_TOUCHES: usize = 6;

/// How the camera points were held out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "by", rename_all = "snake_case")]
pub enum CameraFolds {
    /// One capture at a time (three or more captures).
    Captures {
        /// Folds (= captures).
        k: usize,
    },
    /// Landmark ids in `k` interleaved folds (one or two captures).
    Landmarks {
        /// Folds.
        k: usize,
    },
}

/// One capture's held-out camera points.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CaptureHeldOut {
    /// Index in the dataset's `captures`.
    pub capture: usize,
    /// Its landmarks.
    pub landmarks: usize,
    /// Mean in-plane distance of the held-out camera points from their page
    /// points (|e_cam|), mm.
    pub camera_mean_mm: f64,
}

/// The standard error of one parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StandardError {
    /// Which parameter ([`PARAMETER_NAMES`]).
    pub parameter: String,
    /// 1σ, in `unit`.
    pub stderr: f64,
    /// `mm` or `deg`.
    pub unit: String,
}

/// A strong correlation between two parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Correlation {
    /// The two parameters.
    pub between: [String; 2],
    /// The correlation coefficient.
    pub r: f64,
}

/// A warning: a stable code and a sentence for the operator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Warning3d {
    /// `one_capture`, `little_pose_variety`, `gauge`, `touches_one_orientation`,
    /// `few_touches`, `correlated` or `downweighted`.
    pub code: String,
    /// What it means and what to do, in words.
    pub message: String,
}

/// The 3-D model's quality report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Quality3d {
    /// Always `htm3d`.
    pub model: String,
    /// Captures, camera points and touches of the dataset.
    pub captures: usize,
    /// Camera points.
    pub camera_points: usize,
    /// Touches.
    pub touches: usize,
    /// How camera points were held out.
    pub camera_folds: CameraFolds,
    /// Touch folds.
    pub touch_folds: usize,
    /// Refits made.
    pub refits: usize,
    /// The touching error to expect on a point seen and touched from poses
    /// the fit did not use: mean |e_cam − e_pen| over held-out pairs, mm (see
    /// the module doc).
    pub expected_touch_error_mm: f64,
    /// The same pairs under the fit on everything (in-sample), mm: how much
    /// the fit flatters itself.
    pub in_sample_touch_error_mm: f64,
    /// The touches' in-plane noise per axis taken out of the expected error
    /// (their in-sample RMS over √(1 − h), h their mean leverage), mm.
    pub touch_noise_mm: f64,
    /// The touches' mean in-plane leverage h.
    pub touch_leverage: f64,
    /// RMS of the held-out camera points' |e_cam|, mm.
    pub held_out_camera_rms_mm: f64,
    /// RMS of the held-out touches' |e_pen|, mm.
    pub held_out_touch_rms_mm: f64,
    /// Per capture: its held-out camera points.
    pub per_capture: Vec<CaptureHeldOut>,
    /// Standard errors of the fitted parameters (empty when the data leave
    /// a direction unseen: see the warnings).
    pub uncertainty: Vec<StandardError>,
    /// Correlations at least [`LISTED_CORRELATION`] strong, strongest first.
    pub correlations: Vec<Correlation>,
    /// Warnings in words.
    pub warnings: Vec<Warning3d>,
}

/// Why the report cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Quality3dError {
    /// Too few samples to hold any out.
    #[error("{0}")]
    TooFew(String),
    /// A hold-out refit failed.
    #[error("the refit without {without}: {source}")]
    Refit {
        /// What was held out, in words.
        without: String,
        /// Why it failed.
        source: RigidError,
    },
}

/// The report for `fit`, the 3-D fit of `ds`.
///
/// # Errors
/// [`Quality3dError::TooFew`] with fewer than two touches or two landmark
/// ids; [`Quality3dError::Refit`] naming the fold whose refit diverged.
pub fn assess(ds: &DatasetV2, fit: &RigidFit) -> Result<Quality3d, Quality3dError> {
    let n_touches = ds.touches.len();
    if n_touches < 2 {
        return Err(Quality3dError::TooFew(format!(
            "the quality report holds touches out and needs at least 2 (the dataset has \
             {n_touches})"
        )));
    }
    let mut ids: Vec<u32> = ds
        .captures
        .iter()
        .flat_map(|c| c.landmarks.iter().map(|l| l.id))
        .collect();
    ids.sort_unstable();
    ids.dedup();
    let camera_folds = if ds.captures.len() >= 3 {
        CameraFolds::Captures {
            k: ds.captures.len(),
        }
    } else if ids.len() >= 2 {
        CameraFolds::Landmarks {
            k: ids.len().min(TOUCH_FOLDS),
        }
    } else {
        return Err(Quality3dError::TooFew(
            "the quality report holds landmarks out and needs at least 2 landmark ids".into(),
        ));
    };
    let kc = match camera_folds {
        CameraFolds::Captures { k } | CameraFolds::Landmarks { k } => k,
    };
    let kt = if n_touches <= LOO_TOUCHES {
        n_touches
    } else {
        TOUCH_FOLDS
    };
    // Which camera fold a landmark of capture c with id `id` is in.
    let camera_fold = |c: usize, id: u32| match camera_folds {
        CameraFolds::Captures { .. } => c,
        CameraFolds::Landmarks { k } => ids.binary_search(&id).expect("every id was collected") % k,
    };
    let refits = kc.max(kt);
    let full = Problem3d::new(ds);
    let (mut pair_sum, mut pair_sq, mut pairs) = (0.0, 0.0, 0usize);
    let (mut cam_sq, mut n_cam, mut touch_sq, mut n_touch) = (0.0, 0usize, 0.0, 0usize);
    let mut per_capture: Vec<(usize, f64)> = vec![(0, 0.0); ds.captures.len()];
    for r in 0..refits {
        let (fc, ft) = (r % kc, r % kt);
        let Split {
            fitted,
            held,
            held_from,
        } = split(ds, |c, id| camera_fold(c, id) == fc, |t| t % kt == ft);
        let refit = rigid::refit(&Problem3d::new(&fitted), &fit.params).map_err(|source| {
            Quality3dError::Refit {
                without: describe(camera_folds, fc, ft, kt),
                source,
            }
        })?;
        let (cam, touch) = Problem3d::new(&held).plane_errors(&refit.params);
        for d in pair_distances(&cam, &touch) {
            pair_sum += d;
            pair_sq += d * d;
            pairs += 1;
        }
        // Only a sample's first hold-out counts towards the RMS figures.
        if r < kc {
            let mut i = 0;
            for (capture, &source) in held.captures.iter().zip(&held_from) {
                for _ in &capture.landmarks {
                    let e = cam[i][0].hypot(cam[i][1]);
                    cam_sq += e * e;
                    n_cam += 1;
                    per_capture[source].0 += 1;
                    per_capture[source].1 += e;
                    i += 1;
                }
            }
        }
        if r < kt {
            for t in &touch {
                touch_sq += t[0] * t[0] + t[1] * t[1];
                n_touch += 1;
            }
        }
    }
    let (cam_all, touch_all) = full.plane_errors(&fit.params);
    let held_out_touch_ms = touch_sq / n_touch.max(1) as f64;
    let normal = full.normal(fit);
    let leverage = normal.as_ref().and_then(|n| n.touch_plane_leverage);
    let (touch_variance, h) = touch_variance(leverage, fit, &touch_all, held_out_touch_ms);
    let in_sample = pair_distances(&cam_all, &touch_all).sum::<f64>()
        / (cam_all.len() * touch_all.len()).max(1) as f64;
    let (uncertainty, correlations) = match &normal {
        Some(n) => uncertainty(&n.covariance, fit.gauge.is_some()),
        None => (Vec::new(), Vec::new()),
    };
    let warnings = warnings(ds, fit, &correlations, uncertainty.is_empty());
    Ok(Quality3d {
        model: "htm3d".into(),
        captures: ds.captures.len(),
        camera_points: full.counts()[0],
        touches: n_touches,
        camera_folds,
        touch_folds: kt,
        refits,
        expected_touch_error_mm: without_touch_noise(
            pair_sum,
            pair_sq,
            touch_variance * pairs as f64,
            pairs,
        ),
        in_sample_touch_error_mm: in_sample,
        touch_noise_mm: (touch_variance / 2.0).sqrt(),
        touch_leverage: h,
        held_out_camera_rms_mm: (cam_sq / n_cam.max(1) as f64).sqrt(),
        held_out_touch_rms_mm: held_out_touch_ms.sqrt(),
        per_capture: per_capture
            .iter()
            .enumerate()
            .map(|(capture, &(n, sum))| CaptureHeldOut {
                capture,
                landmarks: n,
                camera_mean_mm: sum / n.max(1) as f64,
            })
            .collect(),
        uncertainty,
        correlations,
        warnings,
    })
}

/// |e_cam − e_pen| for every pair of a camera point's and a touch's
/// in-plane error: where a target at that landmark, touched from that hand
/// pose, lands off its point (see the module doc), mm.
fn pair_distances<'a>(
    cam: &'a [[f64; 2]],
    touch: &'a [[f64; 2]],
) -> impl Iterator<Item = f64> + 'a {
    cam.iter()
        .flat_map(move |c| touch.iter().map(move |t| (c[0] - t[0]).hypot(c[1] - t[1])))
}

/// What a refit uses, what it holds out, and the index in `ds` of each
/// held-out capture.
struct Split {
    fitted: DatasetV2,
    held: DatasetV2,
    held_from: Vec<usize>,
}

/// The touches' in-plane noise variance (2σ², mm²) and their mean leverage
/// h (`leverage`, [`rigid::Normal::touch_plane_leverage`]; 0 when unknown): the in-sample mean square of the touches' in-plane errors over 1 − h
/// (the share of the noise the fit absorbed), the down-weighted touches left
/// out; at most the held-out touches' mean square, which is that noise plus
/// the pen chain's own error. (Not the fit's 1.4826·MAD: a tablet that
/// reports whole CSS px has a flat error, which MAD overstates.)
fn touch_variance(
    leverage: Option<f64>,
    fit: &RigidFit,
    touch_all: &[[f64; 2]],
    held_out_ms: f64,
) -> (f64, f64) {
    let h = leverage.unwrap_or(0.0).clamp(0.0, 0.9);
    let set_aside: Vec<String> = fit.downweighted.iter().map(|d| d.at.clone()).collect();
    let kept: Vec<&[f64; 2]> = touch_all
        .iter()
        .enumerate()
        .filter(|(i, _)| !set_aside.contains(&format!("touches[{i}]")))
        .map(|(_, e)| e)
        .collect();
    let ms = kept.iter().map(|e| e[0] * e[0] + e[1] * e[1]).sum::<f64>() / kept.len().max(1) as f64;
    ((ms / (1.0 - h)).min(held_out_ms), h)
}

/// The mean pair distance `sum / n` with the held-out touches' own
/// measurement noise taken out: its mean square `sq / n` less the touches'
/// in-plane noise variance `noise / n` (2σ² per pair, [`touch_variance`]),
/// the mean scaled by the same ratio as the root mean square.
/// A fresh target carries the camera's noise of its own sighting but not a
/// touch's measurement (the digitiser's and the arm's noise at that touch).
fn without_touch_noise(sum: f64, sq: f64, noise: f64, n: usize) -> f64 {
    if n == 0 || sq <= 0.0 {
        return 0.0;
    }
    let n = n as f64;
    let (mean, ms) = (sum / n, sq / n);
    mean * ((ms - noise / n).max(0.0) / ms).sqrt()
}

/// `ds` split: a capture's landmark is held out when `held_camera(capture,
/// id)`, a touch when `held_touch(index)`. Captures left with no landmark
/// are dropped from either side.
fn split(
    ds: &DatasetV2,
    held_camera: impl Fn(usize, u32) -> bool,
    held_touch: impl Fn(usize) -> bool,
) -> Split {
    let (mut fitted, mut held) = (ds.clone(), ds.clone());
    for (c, capture) in ds.captures.iter().enumerate() {
        let (out, kept): (Vec<_>, Vec<_>) =
            capture.landmarks.iter().partition(|l| held_camera(c, l.id));
        fitted.captures[c].landmarks = kept;
        held.captures[c].landmarks = out;
    }
    let held_from = (0..ds.captures.len())
        .filter(|&c| !held.captures[c].landmarks.is_empty())
        .collect();
    fitted.captures.retain(|c| !c.landmarks.is_empty());
    held.captures.retain(|c| !c.landmarks.is_empty());
    let (out, kept): (Vec<_>, Vec<_>) = ds
        .touches
        .iter()
        .enumerate()
        .partition(|(i, _)| held_touch(*i));
    fitted.touches = kept.into_iter().map(|(_, t)| *t).collect();
    held.touches = out.into_iter().map(|(_, t)| *t).collect();
    Split {
        fitted,
        held,
        held_from,
    }
}

/// The fold pair a refit held out, in words.
fn describe(folds: CameraFolds, fc: usize, ft: usize, kt: usize) -> String {
    let camera = match folds {
        CameraFolds::Captures { .. } => format!("captures[{fc}]"),
        CameraFolds::Landmarks { k } => format!("landmark fold {} of {k}", fc + 1),
    };
    format!("{camera} and touch fold {} of {kt}", ft + 1)
}

/// Standard errors (rotations in degrees) and the strong correlations of
/// the covariance `cov`; the gauge's parameter is left out when held.
fn uncertainty(
    cov: &nalgebra::DMatrix<f64>,
    gauge: bool,
) -> (Vec<StandardError>, Vec<Correlation>) {
    let held = |i: usize| gauge && i == CAMERA_Z;
    let is_rotation = |i: usize| PARAMETER_NAMES[i].contains("rotation");
    let se: Vec<StandardError> = (0..N_PARAMS)
        .filter(|&i| !held(i))
        .map(|i| {
            let s = cov[(i, i)].max(0.0).sqrt();
            StandardError {
                parameter: PARAMETER_NAMES[i].into(),
                stderr: if is_rotation(i) { s.to_degrees() } else { s },
                unit: if is_rotation(i) { "deg" } else { "mm" }.into(),
            }
        })
        .collect();
    let mut corr = Vec::new();
    for a in 0..N_PARAMS {
        for b in a + 1..N_PARAMS {
            if held(a) || held(b) {
                continue;
            }
            let d = (cov[(a, a)] * cov[(b, b)]).sqrt();
            let r = if d > 0.0 { cov[(a, b)] / d } else { 0.0 };
            if r.abs() >= LISTED_CORRELATION {
                corr.push(Correlation {
                    between: [PARAMETER_NAMES[a].into(), PARAMETER_NAMES[b].into()],
                    r,
                });
            }
        }
    }
    corr.sort_by(|x, y| y.r.abs().total_cmp(&x.r.abs()));
    (se, corr)
}

/// The largest `distance` between any two of `items` (0 for fewer than two).
fn widest<T>(items: &[T], distance: impl Fn(&T, &T) -> f64) -> f64 {
    let mut worst: f64 = 0.0;
    for (i, a) in items.iter().enumerate() {
        for b in &items[i + 1..] {
            worst = worst.max(distance(a, b));
        }
    }
    worst
}

/// The largest angle between any two of `rotations`, degrees.
fn spread_deg(rotations: &[Rotation3<f64>]) -> f64 {
    widest(rotations, |a, b| a.rotation_to(b).angle().to_degrees())
}

/// The warnings for `fit` of `ds`.
fn warnings(
    ds: &DatasetV2,
    fit: &RigidFit,
    correlations: &[Correlation],
    singular: bool,
) -> Vec<Warning3d> {
    let mut out = Vec::new();
    let mut warn = |code: &str, message: String| {
        out.push(Warning3d {
            code: code.into(),
            message,
        })
    };
    let hands: Vec<_> = ds.captures.iter().map(|c| c.hand.to_isometry()).collect();
    if hands.len() == 1 {
        warn(
            "one_capture",
            "the camera points come from one capture: the camera's tilt and its offset on the \
             hand trade almost freely, and no pose but that one is checked; capture from 2–4 \
             more poses (the console's capture set)"
                .into(),
        );
    } else {
        let turn = spread_deg(
            &hands
                .iter()
                .map(|h| h.rotation.to_rotation_matrix())
                .collect::<Vec<_>>(),
        );
        let apart = widest(&hands, |a, b| {
            (a.translation.vector - b.translation.vector).norm()
        });
        if turn < VARIETY_DEG && apart < VARIETY_MM {
            warn(
                "little_pose_variety",
                format!(
                    "the {} captures were taken from nearly one pose (turned at most {turn:.1}°, \
                     moved at most {apart:.1} mm apart): the camera's tilt and offset are poorly \
                     told apart; capture higher and lower by about 50 mm and turned ±25°",
                    hands.len()
                ),
            );
        }
    }
    if let Some(g) = &fit.gauge {
        warn("gauge", g.clone());
    }
    let touch_turns: Vec<Rotation3<f64>> = ds
        .touches
        .iter()
        .map(|t| t.hand.to_isometry().rotation.to_rotation_matrix())
        .collect();
    let turn = spread_deg(&touch_turns);
    if touch_turns.len() >= 2 && turn < TOUCH_TURN_DEG {
        warn(
            "touches_one_orientation",
            format!(
                "every touch was made with the hand turned within {turn:.1}° of the others: the \
                 pen's offset on the hand trades with the tablet's position; touch with hand \
                 yaws at least {TOUCH_TURN_DEG:.0}° apart"
            ),
        );
    }
    if ds.touches.len() < FEW_TOUCHES {
        warn(
            "few_touches",
            format!(
                "only {} touches: the expected touching error is held out over few samples and \
                 is a rough figure; {FEW_TOUCHES} or more give a steadier one",
                ds.touches.len()
            ),
        );
    }
    if singular {
        warn(
            "correlated",
            "the data leave a direction of the parameters unseen (singular normal matrix): add \
             captures from other poses and touches at other yaws"
                .into(),
        );
    }
    for c in correlations
        .iter()
        .filter(|c| c.r.abs() >= WARNED_CORRELATION)
    {
        warn(
            "correlated",
            format!(
                "{} and {} correlate at {:+.3}: the data hardly tell them apart",
                c.between[0], c.between[1], c.r
            ),
        );
    }
    for d in fit.downweighted.iter().filter(|d| d.weight < WARNED_WEIGHT) {
        warn(
            "downweighted",
            format!(
                "{} is {:.1}σ off the fit and was down-weighted to {:.2}: check it (a slipped \
                 contact, a wrong blob)",
                d.at, d.sigmas, d.weight
            ),
        );
    }
    out
}
