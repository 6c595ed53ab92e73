//! The two-stage fit: DE (+ polish) on the stage-1 model, then DE on the two
//! affine corrections, and the result type with the hand-target mapping (Eq. 25
//! form). Pure: inputs in, a [`Calibration`] out, progress through a callback.

use std::ops::ControlFlow;

use serde::{Deserialize, Serialize};

use super::batch::{Batch, Stage2Batch};
use super::de::{self, DeOutcome, DeProgress, DeSettings, StopReason};
use super::model::{Capture, Kinematics, Model, ModelKind, Problem, Residual, Score};
use super::stage2::{Affine, STAGE2_PARAMS, Stage2Problem, Stage2Residual};
use super::{bounds, dh_start, polish};
use crate::geometry::{DensoPose, Intrinsics};

/// Why a fit could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// Fewer landmarks than the model can be fitted with.
    #[error("{have} landmarks are too few for the {model} model (need at least {need})")]
    TooFewLandmarks {
        /// Landmarks in the dataset.
        have: usize,
        /// Minimum needed.
        need: usize,
        /// Model name.
        model: &'static str,
    },
    /// Bounds have the wrong length.
    #[error("{what} bounds have {have} entries, the model has {need} parameters")]
    BoundsLength {
        /// Which stage.
        what: &'static str,
        /// Entries given.
        have: usize,
        /// Parameters.
        need: usize,
    },
    /// No bounds were given and the data do not allow an estimate.
    #[error("cannot derive search bounds from these data: {0}; give bounds")]
    NoBounds(bounds::Degenerate),
    /// Asked to stop before the fit finished (a daemon shutting down).
    #[error("stopped before the fit finished")]
    Stopped,
    /// DE rejected its settings or bounds.
    #[error("{stage}: {source}")]
    De {
        /// "stage 1" or "stage 2".
        stage: &'static str,
        /// The cause.
        source: de::DeError,
    },
}

/// Minimum landmarks for a fit: the model has 12 parameters and every landmark
/// gives 4 equations (f1 and f2 in x and y), so 3 would be exactly determined;
/// 4 leaves some redundancy. Fewer is refused.
pub const MIN_LANDMARKS: usize = 4;

/// Stage 1's objective.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// The paper's F¹: mean distances, camera and touch terms weighted
    /// equally (reproduces the paper's tables).
    #[default]
    Paper,
    /// Weighted least squares from the paper's optimum: each residual group
    /// by its noise as estimated from the data ([`super::weighted`]).
    Weighted,
}

impl Objective {
    /// True for the paper's (the default, left out of saved settings).
    pub fn is_paper(&self) -> bool {
        *self == Objective::Paper
    }
}

/// How to fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitSettings {
    /// The stage-1 model.
    pub model: Model,
    /// Stage-1 DE settings (the seed lives here).
    pub stage1: DeSettings,
    /// Stage-2 DE settings (same seed by default).
    pub stage2: DeSettings,
    /// Stage-1 bounds; `None`: derived from the data ([`bounds::from_data`]).
    pub bounds: Option<Vec<[f64; 2]>>,
    /// Stage-2 bounds.
    pub stage2_bounds: Vec<[f64; 2]>,
    /// Run stage 2.
    pub run_stage2: bool,
    /// Put the coarse closed-form estimate of the cell (six-DoF) into DE's
    /// initial population. Off: DE alone, from a uniform random population.
    pub start_from_estimate: bool,
    /// Stage 1's objective (default: the paper's).
    #[serde(default, skip_serializing_if = "Objective::is_paper")]
    pub objective: Objective,
}

impl FitSettings {
    /// The fast default: a small population (N = 12) seeded with the coarse
    /// closed-form estimate of the cell (six-DoF), an IRLS–LM polish of the best
    /// before the first generation and every 16 generations, and a stop once
    /// every individual's F is within 10⁻⁴ mm of the best (at most 600 and 400
    /// generations). The final polish makes the result precise well beyond that
    /// tolerance.
    pub fn fast(model: Model, seed: u64) -> Self {
        FitSettings {
            model,
            stage1: DeSettings {
                population: 12,
                generations: 600,
                cr: 0.9,
                f: 0.5,
                seed,
                polish_every: 16,
                polish_evals: 400,
                final_polish: true,
                tol: Some(1e-4),
            },
            stage2: DeSettings {
                population: 12,
                generations: 400,
                cr: 0.9,
                f: 0.5,
                seed,
                polish_every: 16,
                polish_evals: 300,
                final_polish: true,
                tol: Some(1e-4),
            },
            bounds: None,
            stage2_bounds: bounds::STAGE2.to_vec(),
            run_stage2: true,
            start_from_estimate: true,
            objective: Objective::Paper,
        }
    }

    /// The paper's setting: plain DE with N = G = 10 000 on both stages.
    pub fn paper(model: Model, seed: u64) -> Self {
        FitSettings {
            model,
            stage1: DeSettings::paper(seed),
            stage2: DeSettings::paper(seed),
            bounds: None,
            stage2_bounds: bounds::STAGE2.to_vec(),
            run_stage2: true,
            start_from_estimate: true,
            objective: Objective::Paper,
        }
    }
}

/// Progress of a fit, after each DE generation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// 1 or 2.
    pub stage: u8,
    /// The DE generation's figures.
    pub de: DeProgress,
}

/// A parameter with its name, unit and value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NamedValue {
    /// Name as in the paper's tables.
    pub name: String,
    /// `mm`, `deg` or `1`.
    pub unit: String,
    /// Value.
    pub value: f64,
}

/// How DE ended.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// Generations run.
    pub generations: usize,
    /// Objective evaluations.
    pub evaluations: u64,
    /// Why it stopped.
    pub stop: StopReason,
}

impl From<&DeOutcome> for RunInfo {
    fn from(o: &DeOutcome) -> Self {
        RunInfo {
            generations: o.generations,
            evaluations: o.evaluations,
            stop: o.stop,
        }
    }
}

/// Stage 1's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stage1 {
    /// Named parameters.
    pub parameters: Vec<NamedValue>,
    /// The raw parameter vector (model order).
    pub vector: Vec<f64>,
    /// The bounds used.
    pub bounds: Vec<[f64; 2]>,
    /// f1, f2, F¹ (mm).
    pub score: Score,
    /// Per-landmark residuals.
    pub residuals: Vec<Residual>,
    /// The kinematics of the fitted parameters.
    pub kinematics: Kinematics,
    /// DE's figures.
    pub run: RunInfo,
}

/// Stage 2's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stage2 {
    /// Named parameters (X1, Y1, th1, Sx1, Sy1, X2, …).
    pub parameters: Vec<NamedValue>,
    /// A1 (camera → tablet correction).
    pub a1: Affine,
    /// A2 (hand-target correction).
    pub a2: Affine,
    /// A1's centre, base mm.
    pub centre1: [f64; 2],
    /// A2's centre, base mm.
    pub centre2: [f64; 2],
    /// f1, f2, F² (mm).
    pub score: Score,
    /// Per-landmark residuals.
    pub residuals: Vec<Stage2Residual>,
    /// DE's figures.
    pub run: RunInfo,
}

/// The predicted touching error (mean f2 residual) in mm and tablet CSS px.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TouchError {
    /// mm.
    pub mm: f64,
    /// CSS px (mm / k).
    pub px: f64,
}

/// A fitted calibration: what the fit found and how to use it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The model and the settings used (seed included).
    pub settings: FitSettings,
    /// The seed.
    pub seed: u64,
    /// The capture pose the camera points refer to.
    pub capture: Capture,
    /// The camera intrinsics.
    pub intrinsics: Intrinsics,
    /// mm per CSS px.
    pub mm_per_css_px: f64,
    /// Stage 1.
    pub stage1: Stage1,
    /// Stage 2, when run.
    pub stage2: Option<Stage2>,
    /// Predicted touching error after stage 1 (in-sample: the fitting landmarks).
    pub touch_error_stage1: TouchError,
    /// Predicted touching error after stage 2, when run.
    pub touch_error_stage2: Option<TouchError>,
    /// The parameters' covariance, for propagating to targets. Calibrations
    /// saved before it existed read as `None` (targets then report only the
    /// in-sample touching error).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance: Option<FitCovariance>,
}

/// A fit's parameter covariance (Jacobian sandwich at the optimum,
/// [`crate::calibration::quality::uncertainty`]) and noise floor: what the
/// run-time mapping needs to propagate the calibration's uncertainty to a
/// target (`usage::map`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitCovariance {
    /// Stage-1 covariance, model parameter order, row-major (mm, deg, 1).
    pub stage1: Vec<Vec<f64>>,
    /// Stage-2 covariance (X1, Y1, th1, Sx1, Sy1, X2, …) with stage 1 held
    /// fixed, when stage 2 ran.
    pub stage2: Option<Vec<Vec<f64>>>,
    /// Per-axis σ of the stage-1 hand residuals (f2), mm: the noise of a
    /// recorded touch (camera point, digitiser and arm together).
    pub touch_sigma_mm: f64,
    /// The same after stage 2.
    pub touch_sigma_stage2_mm: Option<f64>,
    /// Per-axis σ of the stage-1 camera–tablet residuals (f1), mm: the noise
    /// of a camera point mapped to the base frame (the page points are exact),
    /// the floor of a run-time target's error, which is aimed from one
    /// pixel + depth reading.
    #[serde(default)]
    pub camera_sigma_mm: f64,
    /// The same after stage 2.
    #[serde(default)]
    pub camera_sigma_stage2_mm: Option<f64>,
}

/// The hand's orientation at a touch, for the pen offset.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HandOrientation {
    /// Looking straight down with the paper's yaw φ (degrees): DENSO (180, 0, 180 − φ).
    Yaw(f64),
    /// A DENSO orientation (RX, RY, RZ) in degrees, R = Rz·Ry·Rx.
    Denso([f64; 3]),
}

impl HandOrientation {
    /// The top-left 2×2 block of the hand rotation.
    pub fn block(&self) -> [[f64; 2]; 2] {
        let pose = match *self {
            HandOrientation::Yaw(phi) => DensoPose::downward(0.0, 0.0, 0.0, phi),
            HandOrientation::Denso([rx, ry, rz]) => DensoPose::new(0.0, 0.0, 0.0, rx, ry, rz),
        };
        rotation_block(&pose)
    }
}

/// The top-left 2×2 block of a pose's rotation.
pub fn rotation_block(pose: &DensoPose) -> [[f64; 2]; 2] {
    let r = pose.rotation();
    let m = r.matrix();
    [[m[(0, 0)], m[(0, 1)]], [m[(1, 0)], m[(1, 1)]]]
}

impl Calibration {
    /// The hand x, y (base mm) that puts the pen on the point seen at pixel
    /// (u, v) with depth `depth` mm in an image taken at the capture pose, with
    /// the hand at `orientation`: stage 1 only, x^bi − x'.
    pub fn hand_target_stage1(
        &self,
        u: f64,
        v: f64,
        depth: f64,
        orientation: &HandOrientation,
    ) -> [f64; 2] {
        let t = self.intrinsics.deproject(u, v, depth);
        self.stage1
            .kinematics
            .hand_target([t.x, t.y, t.z], &orientation.block())
    }

    /// As [`Calibration::hand_target_stage1`], with both stages when stage 2 ran:
    /// A2(A1(x^bi) − x') (Eq. 25 form).
    pub fn hand_target(
        &self,
        u: f64,
        v: f64,
        depth: f64,
        orientation: &HandOrientation,
    ) -> [f64; 2] {
        let Some(s2) = &self.stage2 else {
            return self.hand_target_stage1(u, v, depth, orientation);
        };
        let t = self.intrinsics.deproject(u, v, depth);
        let k = &self.stage1.kinematics;
        let a = s2.a1.apply(s2.centre1, k.camera_to_base([t.x, t.y, t.z]));
        let pen = k.pen_offset(&orientation.block());
        s2.a2.apply(s2.centre2, [a[0] - pen[0], a[1] - pen[1]])
    }

    /// The final fitness (F² if stage 2 ran, else F¹).
    pub fn final_score(&self) -> Score {
        self.stage2.as_ref().map_or(self.stage1.score, |s| s.score)
    }
}

fn named(names: impl Iterator<Item = (&'static str, &'static str)>, v: &[f64]) -> Vec<NamedValue> {
    names
        .zip(v)
        .map(|((name, unit), value)| NamedValue {
            name: name.to_string(),
            unit: unit.to_string(),
            value: *value,
        })
        .collect()
}

/// As [`super::calibrate`] without the covariance (`covariance: None`): for fits
/// that are compared or thrown away (restarts, held-out refits) before one
/// is kept.
pub fn fit_only(
    problem: &Problem,
    intrinsics: &Intrinsics,
    settings: &FitSettings,
    progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
) -> Result<Calibration, FitError> {
    fit_seeded(problem, intrinsics, settings, None, progress)
}

/// As [`fit_only`], warm-started from an earlier fit `start` of nearly the
/// same data (the fit on all landmarks, when `problem` lacks a few of them):
/// `start`'s stage-1 parameters (clamped into this fit's bounds) join DE's
/// initial population first, ahead of the closed-form estimate, and its
/// stage-2 corrections join stage 2's beside the identity. With polishing on
/// (the fast settings) the start is polished before the first generation, so
/// DE works from the optimum of `start`'s basin; it still searches the whole
/// box and converges as tightly as a cold fit. Whether it stayed in that
/// basin is the caller's question ([`crate::calibration::quality::holdout`]
/// checks how far the refit moved).
pub fn fit_from(
    problem: &Problem,
    intrinsics: &Intrinsics,
    settings: &FitSettings,
    start: &Calibration,
) -> Result<Calibration, FitError> {
    fit_seeded(problem, intrinsics, settings, Some(start), &mut |_| {
        ControlFlow::Continue(())
    })
}

/// The radial weight of DH's stage-1 polish ([`polish::irls_lm_radial`]).
/// With plain IRLS (1) every polish of a DH fit on the paper's data spent its
/// whole budget gaining 10⁻⁷–10⁻⁹ mm. Measured on seeds 1–100 (`cargo bench
/// -- dh`, the θ1 + γ sums polished as sums), mean evaluations of both
/// stages and seeds at the optimum, with DH's start / without it: 1: 8,112,
/// 100 / 8,079, 99; 0.5: 6,078, 100 / 6,218, 100; 0.3: 5,429, 100 / 5,862, 92
/// (six-DoF: 5,008). 0.5 is the fastest of them that every seed survives
/// without the start too (a cell whose coarse estimate fails has none); 0.1
/// stopped short of the optimum (F¹ 7.468). The six-DoF models keep plain
/// IRLS: 0.3 cost them 15 % more evaluations. So does DH with the paper-code
/// switch (which has no start: see `fit_seeded`): with both,
/// its seeds 1–5 ended 0.25 mm apart in a1c (90.88–91.13; Table 8's 91.02)
/// at the same F¹ 7.103.
const DH_POLISH_RADIAL: f64 = 0.5;

fn fit_seeded(
    problem: &Problem,
    intrinsics: &Intrinsics,
    settings: &FitSettings,
    start: Option<&Calibration>,
    progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
) -> Result<Calibration, FitError> {
    let model = settings.model;
    check_landmarks(problem, &model)?;
    let b1 = match &settings.bounds {
        Some(b) => b.clone(),
        None => bounds::data_bounds(problem, model.kind).map_err(FitError::NoBounds)?,
    };
    check_bounds("stage-1", &b1, model.dim())?;
    let f = |p: &[f64]| problem.score(&model, p).total;
    let mut cancelled = false;
    let n = problem.len() as f64;
    let res1 = |p: &[f64], out: &mut Vec<[f64; 2]>| problem.pair_residuals(&model, p, out);
    // DH's polish moves θ1c + γc and θ1t + γt as sums (only they matter)
    // and curves less along each residual; with the paper-code switch it stays
    // plain IRLS over all twelve, as before (its fits bit for bit).
    let dh_tuned = model.kind == ModelKind::Dh && !model.dh_compat;
    let summed = if dh_tuned { model.summed_with() } else { &[] };
    let radial = if dh_tuned { DH_POLISH_RADIAL } else { 1.0 };
    let polish1 = |x0: &[f64], _f0: f64, _step: &[f64], budget: usize| {
        polish::irls_lm_summed(&res1, 1.0 / n, x0, &b1, summed, radial, budget)
    };
    let mut guesses: Vec<Vec<f64>> = start
        .filter(|c| c.stage1.vector.len() == model.dim())
        .map(|c| c.stage1.vector.clone())
        .into_iter()
        .collect();
    if settings.start_from_estimate {
        guesses.extend(bounds::initial_guesses(problem, model.kind));
        // The paper-code switch's touch compensation moves with a1t, which
        // DH's block fits do not model: its fits stay DE alone, as before.
        if dh_tuned {
            guesses.extend(dh_start::dh_starts(problem, &b1));
        }
    }
    let mut report1 = |d: &DeProgress| {
        let r = progress(&Progress { stage: 1, de: *d });
        cancelled |= r.is_break();
        r
    };
    // The SIMD batch objective (it covers every model; the scalar one is the
    // fallback for a problem it refuses).
    let out1 = match Batch::new(problem, &model) {
        Some(batch) => {
            let fb = |xs: &[f64], out: &mut [f64]| batch.eval(xs, out);
            de::minimize_batch(&fb, &b1, &settings.stage1, &guesses, &polish1, &mut report1)
        }
        None => {
            de::minimize_with_polish(&f, &b1, &settings.stage1, &guesses, &polish1, &mut report1)
        }
    }
    .map_err(|source| FitError::De {
        stage: "stage 1",
        source,
    })?;
    let mut out1 = out1;
    if settings.objective == Objective::Weighted {
        out1.best = super::weighted::refine(problem, &model, &out1.best, &b1).params;
        out1.value = problem.score(&model, &out1.best).total;
    }
    let stage1 = stage1_of(problem, &model, b1, &out1);
    let stage2 = if settings.run_stage2 && !cancelled {
        check_bounds("stage-2", &settings.stage2_bounds, STAGE2_PARAMS.len())?;
        let s2 = Stage2Problem::new(problem, &model, &out1.best);
        let batch2 = Stage2Batch::new(&s2).expect("a fit has landmarks");
        let g = |xs: &[f64], out: &mut [f64]| batch2.eval(xs, out);
        let b2 = &settings.stage2_bounds;
        let res2 = |q: &[f64], out: &mut Vec<[f64; 2]>| s2.pair_residuals(q, out);
        let polish2 = |x0: &[f64], _f0: f64, _step: &[f64], budget: usize| {
            polish::irls_lm(&res2, 1.0 / n, x0, b2, budget)
        };
        // The identity correction is the natural start (after a warm
        // start's own corrections).
        let mut starts2: Vec<Vec<f64>> = start
            .and_then(|c| c.stage2.as_ref())
            .map(|s2| s2.parameters.iter().map(|p| p.value).collect())
            .into_iter()
            .collect();
        starts2.push(vec![0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0]);
        let out2 = de::minimize_batch(&g, b2, &settings.stage2, &starts2, &polish2, &mut |d| {
            progress(&Progress { stage: 2, de: *d })
        })
        .map_err(|source| FitError::De {
            stage: "stage 2",
            source,
        })?;
        Some(stage2_of(&s2, &out2))
    } else {
        None
    };
    Ok(calibration_of(
        problem, intrinsics, settings, stage1, stage2,
    ))
}

fn check_landmarks(problem: &Problem, model: &Model) -> Result<(), FitError> {
    if problem.len() < MIN_LANDMARKS {
        return Err(FitError::TooFewLandmarks {
            have: problem.len(),
            need: MIN_LANDMARKS,
            model: model.kind.name(),
        });
    }
    Ok(())
}

fn check_bounds<T>(what: &'static str, b: &[T], need: usize) -> Result<(), FitError> {
    if b.len() != need {
        return Err(FitError::BoundsLength {
            what,
            have: b.len(),
            need,
        });
    }
    Ok(())
}

/// Stage 1's result from its optimiser's outcome.
fn stage1_of(problem: &Problem, model: &Model, bounds: Vec<[f64; 2]>, out: &DeOutcome) -> Stage1 {
    Stage1 {
        parameters: named(model.params().iter().map(|p| (p.name, p.unit)), &out.best),
        vector: out.best.clone(),
        bounds,
        score: problem.score(model, &out.best),
        residuals: problem.residuals(model, &out.best),
        kinematics: model.kinematics(&problem.capture, &out.best),
        run: RunInfo::from(out),
    }
}

/// Stage 2's result from its optimiser's outcome.
fn stage2_of(s2: &Stage2Problem, out: &DeOutcome) -> Stage2 {
    let a1 = Affine::from_slice(&out.best[0..5]);
    let a2 = Affine::from_slice(&out.best[5..10]);
    Stage2 {
        parameters: named(STAGE2_PARAMS.iter().copied(), &out.best),
        a1,
        a2,
        centre1: s2.centre1(),
        centre2: s2.centre2(&a1),
        score: s2.score(&out.best),
        residuals: s2.residuals(&out.best),
        run: RunInfo::from(out),
    }
}

/// The calibration of two stage results (without covariance).
fn calibration_of(
    problem: &Problem,
    intrinsics: &Intrinsics,
    settings: &FitSettings,
    stage1: Stage1,
    stage2: Option<Stage2>,
) -> Calibration {
    let k_mm = problem.mm_per_css_px;
    let touch1 = TouchError {
        mm: stage1.score.f2,
        px: stage1.score.f2 / k_mm,
    };
    let touch2 = stage2.as_ref().map(|s| TouchError {
        mm: s.score.f2,
        px: s.score.f2 / k_mm,
    });
    Calibration {
        settings: settings.clone(),
        seed: settings.stage1.seed,
        capture: problem.capture,
        intrinsics: *intrinsics,
        mm_per_css_px: k_mm,
        stage1,
        stage2,
        touch_error_stage1: touch1,
        touch_error_stage2: touch2,
        covariance: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::calibrate;
    use crate::dataset::Dataset;

    fn paper() -> Dataset {
        Dataset::from_json(include_str!("../../../../fixtures/sato2023.json"))
            .expect("fixture parses")
    }

    fn fit(model: Model, seed: u64) -> Calibration {
        let ds = paper();
        let mut s = FitSettings::fast(model, seed);
        s.bounds = ds.stage1_bounds(model.kind, false);
        s.stage2_bounds = ds.stage2_bounds();
        calibrate(&ds.problem(), &ds.intrinsics, &s, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap()
    }

    #[test]
    fn hand_target_reproduces_the_residual_predictions() {
        let ds = paper();
        let c = fit(Model::HTM, 1);
        let s2 = c.stage2.as_ref().expect("stage 2 ran");
        for (i, l) in ds.landmarks.iter().enumerate() {
            let o = HandOrientation::Denso([l.touch.hand.rx, l.touch.hand.ry, l.touch.hand.rz]);
            let h1 = c.hand_target_stage1(l.image.u, l.image.v, l.depth_mm, &o);
            let p1 = c.stage1.residuals[i].predicted_hand_xy;
            assert!((h1[0] - p1[0]).abs() < 1e-9 && (h1[1] - p1[1]).abs() < 1e-9);
            let h2 = c.hand_target(l.image.u, l.image.v, l.depth_mm, &o);
            let p2 = s2.residuals[i].predicted_hand_xy;
            assert!((h2[0] - p2[0]).abs() < 1e-9 && (h2[1] - p2[1]).abs() < 1e-9);
            // The paper's yaw form gives the same as the DENSO orientation.
            let phi = 90.0 - 22.5 * i as f64;
            let y = c.hand_target(l.image.u, l.image.v, l.depth_mm, &HandOrientation::Yaw(phi));
            assert!((y[0] - h2[0]).abs() < 1e-9 && (y[1] - h2[1]).abs() < 1e-9);
        }
    }

    #[test]
    fn too_few_landmarks_is_an_error() {
        let ds = paper();
        let mut p = ds.problem();
        p.observations.truncate(3);
        let s = FitSettings::fast(Model::HTM, 1);
        let e = calibrate(&p, &ds.intrinsics, &s, &mut |_| ControlFlow::Continue(()));
        assert!(
            matches!(e, Err(FitError::TooFewLandmarks { have: 3, .. })),
            "{e:?}"
        );
    }
}
