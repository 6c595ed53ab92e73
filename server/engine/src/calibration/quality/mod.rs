//! Calibration quality: how a fit will do on points it has not seen,
//! which parameters the data really pin down, and whether a richer model is
//! worth it. Pure: problems and settings in, reports out (timings are measured
//! with `Instant`, nothing else touches the outside world).
//!
//! - [`holdout`]: leave-one-out and k-fold touching error, stage 1 and 1 + 2:
//!   the raw held-out figures, errors on landmarks the refit has not seen.
//! - [`expected`]: the expected touching error over the calibrated area: the
//!   held-out errors corrected for leverage (a held-out hull landmark is an
//!   extrapolation for its refit, a touch inside the area is not).
//! - [`uncertainty`]: parameter standard errors and correlations (Jacobian
//!   sandwich at the optimum; why not a bootstrap is in its doc).
//! - [`map`]: the predicted touching-error map over the tablet, as data and SVG.
//! - [`warnings`]: identifiability warnings in words.
//! - [`compare`]: model selection by held-out error.
//! - [`rigid`]: the same questions for the 3-D model (captures and touches
//!   held out together, standard errors, pose-variety and gauge warnings).
//!
//! The synthetic datasets that check all of the above against a known cell
//! live with the simulators (the server's `sim::synth`).
//!
//! [`assess`] runs the lot for one model; [`compare::compare`] for several.

pub mod compare;
pub mod expected;
pub mod holdout;
pub mod map;
pub mod rigid;
pub mod uncertainty;
pub mod warnings;

use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::fit::{Calibration, FitCovariance, FitError, FitSettings};
use super::model::{Problem, Score};
use super::stage2::{STAGE2_PARAMS, Stage2Problem};
use crate::geometry::Intrinsics;
use expected::Expected;
use holdout::{HoldOut, HoldOutError, Scheme};
use map::ErrorMap;
use uncertainty::Uncertainty;
use warnings::{Thresholds, Warning};

/// Why a quality report could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QualityError {
    /// The fit on all landmarks failed.
    #[error("fit: {0}")]
    Fit(#[from] FitError),
    /// The held-out refits failed.
    #[error("held-out estimate: {0}")]
    HoldOut(#[from] HoldOutError),
}

/// Default number of seeds per cold fit (the fit on all landmarks, and a
/// refit that landed elsewhere): with the fast settings one seed in four or
/// so ends in a local minimum, so four seeds miss the optimum about once in a
/// few hundred fits.
pub const DEFAULT_RESTARTS: usize = 4;

/// What to compute.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Options {
    /// How to hold landmarks out; `None`: [`Scheme::auto`].
    pub scheme: Option<Scheme>,
    /// Grid of the error map (columns, rows); `None`: no map.
    pub map_grid: Option<(usize, usize)>,
    /// Warning thresholds.
    pub thresholds: Thresholds,
    /// The fit on all landmarks is the best of this many consecutive seeds
    /// ([`holdout::fit_best`]), and so is every cold refit.
    pub restarts: usize,
    /// Held-out refits start from the fit on all landmarks and restart DE
    /// only where they land elsewhere ([`holdout`]); the default. Off: every
    /// refit is cold, DE from `restarts` seeds (reports saved before warm
    /// refits read so). On six-DoF and depth-scale cells both reach the same
    /// optimum; DH folds have nearby minima that neither always finds, and
    /// the two stay within 0.05 mm of F¹
    /// (`quality::warm_refits_reach_the_cold_refits_optimum`).
    #[serde(default)]
    pub warm_start: bool,
    /// Asked between the refits' DE generations: true ends the report early
    /// with [`FitError::Stopped`] (a daemon shutting down). Not serialised.
    #[serde(skip)]
    pub stop: StopWhen,
}

/// A question the long loops ask between steps; `true` stops them. The
/// default never stops. Two are equal when they are the same question.
#[derive(Clone, Default)]
pub struct StopWhen(Option<Arc<dyn Fn() -> bool + Send + Sync>>);

impl StopWhen {
    /// Stops when `now()` answers true.
    pub fn new(now: impl Fn() -> bool + Send + Sync + 'static) -> Self {
        StopWhen(Some(Arc::new(now)))
    }

    /// Whether to stop now.
    pub fn now(&self) -> bool {
        self.0.as_ref().is_some_and(|f| f())
    }
}

impl std::fmt::Debug for StopWhen {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "StopWhen(set)"
        } else {
            "StopWhen(never)"
        })
    }
}

impl PartialEq for StopWhen {
    fn eq(&self, other: &Self) -> bool {
        match (&self.0, &other.0) {
            (None, None) => true,
            (Some(a), Some(b)) => Arc::ptr_eq(a, b),
            _ => false,
        }
    }
}

impl Default for Options {
    fn default() -> Self {
        Options {
            scheme: None,
            map_grid: Some((48, 30)),
            thresholds: Thresholds::default(),
            restarts: DEFAULT_RESTARTS,
            warm_start: true,
            stop: StopWhen::default(),
        }
    }
}

/// Wall-clock times of the parts, seconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// The fit on all landmarks.
    pub fit: f64,
    /// All held-out refits.
    pub hold_out: f64,
    /// Jacobians, covariances, the leverage correction and the map.
    pub uncertainty: f64,
}

/// Everything about one model's fit on one dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QualityReport {
    /// The model's short name (`htm`, `dh`, `htm-depth`).
    pub model: String,
    /// The DH compatibility switch.
    pub dh_compat: bool,
    /// Landmarks.
    pub landmarks: usize,
    /// mm per tablet CSS px (k of Eq. 9), for converting the errors.
    pub mm_per_css_px: f64,
    /// Stage-1 fitness on all landmarks (in-sample).
    pub stage1: Score,
    /// Stage-2 fitness on all landmarks (in-sample), when run.
    pub stage2: Option<Score>,
    /// The raw held-out touching error: each landmark predicted by the refit
    /// without it (per landmark and mean, mm and px, stage 1 and 1 + 2).
    pub hold_out: HoldOut,
    /// The expected touching error over the calibrated area: the held-out
    /// errors rescaled for leverage ([`expected`]). The figure to quote for
    /// "how far off will a touch inside the area be".
    pub expected: Expected,
    /// Stage-1 parameter standard errors and correlations.
    pub stage1_uncertainty: Uncertainty,
    /// Stage-2 parameter standard errors (stage 1 held fixed), when run.
    pub stage2_uncertainty: Option<Uncertainty>,
    /// The predicted touching-error map (stage 1).
    pub map: Option<ErrorMap>,
    /// Identifiability warnings.
    pub warnings: Vec<Warning>,
    /// Times.
    pub timings: Timings,
}

impl QualityReport {
    /// Warnings that are not known model symmetries.
    pub fn problems(&self) -> impl Iterator<Item = &Warning> {
        self.warnings.iter().filter(|w| !w.known)
    }
}

/// Stage-1 and stage-2 uncertainty of a fitted calibration.
pub fn uncertainties(problem: &Problem, c: &Calibration) -> (Uncertainty, Option<Uncertainty>) {
    let model = c.settings.model;
    let res1 = |p: &[f64], out: &mut Vec<[f64; 2]>| problem.pair_residuals(&model, p, out);
    let names1: Vec<(&str, &str)> = model.params().iter().map(|p| (p.name, p.unit)).collect();
    let u1 = uncertainty::estimate(&res1, &c.stage1.vector, &c.stage1.bounds, &names1);
    let u2 = c.stage2.as_ref().map(|s2| {
        let sp = Stage2Problem::new(problem, &model, &c.stage1.vector);
        let q: Vec<f64> = s2.parameters.iter().map(|p| p.value).collect();
        let res2 = |q: &[f64], out: &mut Vec<[f64; 2]>| sp.pair_residuals(q, out);
        uncertainty::estimate(&res2, &q, &c.settings.stage2_bounds, &STAGE2_PARAMS)
    });
    (u1, u2)
}

impl FitCovariance {
    /// The covariance of fit `c` of `problem`.
    pub fn of(problem: &Problem, c: &Calibration) -> FitCovariance {
        let (u1, u2) = crate::calibration::quality::uncertainties(problem, c);
        FitCovariance {
            stage1: u1.covariance,
            touch_sigma_mm: u1.sigma_f2_mm,
            touch_sigma_stage2_mm: u2.as_ref().map(|u| u.sigma_f2_mm),
            camera_sigma_mm: u1.sigma_f1_mm,
            camera_sigma_stage2_mm: u2.as_ref().map(|u| u.sigma_f1_mm),
            stage2: u2.map(|u| u.covariance),
        }
    }
}

/// The quality report for an existing fit `full` of `problem` (made with
/// `settings`): held-out refits, uncertainty, map, warnings.
pub fn assess_fitted(
    problem: &Problem,
    intrinsics: &Intrinsics,
    settings: &FitSettings,
    full: &Calibration,
    fit_seconds: f64,
    options: &Options,
) -> Result<QualityReport, QualityError> {
    let scheme = options
        .scheme
        .unwrap_or_else(|| Scheme::auto(problem.len(), settings.stage1.seed));
    let hold_out = holdout::hold_out(problem, intrinsics, settings, full, scheme, options)?;
    let started = Instant::now();
    let expected = expected::expected(problem, full, &hold_out);
    let (u1, u2) = uncertainties(problem, full);
    let model = settings.model;
    let held: Vec<f64> = hold_out.landmarks.iter().map(|l| l.stage1_mm).collect();
    let map = options.map_grid.and_then(|grid| {
        map::error_map(problem, &model, &full.stage1.vector, &u1, Some(&held), grid)
    });
    let mut warnings = warnings::data_warnings(problem, &options.thresholds);
    warnings.extend(warnings::fit_warnings(model.kind, &u1, &options.thresholds));
    if let Some(u2) = &u2 {
        for w in warnings::fit_warnings(model.kind, u2, &options.thresholds) {
            // Stage 2 has no symmetries of its own; keep its bound and flat warnings.
            if !w.known {
                warnings.push(Warning {
                    message: format!("stage 2: {}", w.message),
                    ..w
                });
            }
        }
    }
    Ok(QualityReport {
        model: model.kind.name().to_string(),
        dh_compat: model.dh_compat,
        landmarks: problem.len(),
        mm_per_css_px: problem.mm_per_css_px,
        stage1: full.stage1.score,
        stage2: full.stage2.as_ref().map(|s| s.score),
        hold_out: hold_out.clone(),
        expected,
        stage1_uncertainty: u1,
        stage2_uncertainty: u2,
        map,
        warnings,
        timings: Timings {
            fit: fit_seconds,
            hold_out: hold_out.seconds,
            uncertainty: started.elapsed().as_secs_f64(),
        },
    })
}

/// Fits `problem` with `settings` (best of `options.restarts` seeds) and
/// assesses the fit.
pub fn assess(
    problem: &Problem,
    intrinsics: &Intrinsics,
    settings: &FitSettings,
    options: &Options,
) -> Result<(Calibration, QualityReport), QualityError> {
    let started = Instant::now();
    let full = holdout::fit_best_until(
        problem,
        intrinsics,
        settings,
        options.restarts,
        &options.stop,
    )?;
    let fit_seconds = started.elapsed().as_secs_f64();
    let report = assess_fitted(problem, intrinsics, settings, &full, fit_seconds, options)?;
    Ok((full, report))
}
