//! Held-out touching error: leave-one-out and k-fold refits. For each fold the
//! model is refitted without the held-out landmarks, and the refit predicts
//! the hand target of each held-out landmark from its camera point and touch
//! orientation. The error is the distance to that landmark's
//! touch-compensated hand position (x^r' of Eq. 20, with the refit's tablet
//! rotation): f2's term, measured on a landmark the fit has not seen. Stage 1
//! (x^bi − x') and stage 1 + 2 (A2(A1(x^bi) − x'), Eq. 25 form) are reported
//! side by side. Pure; folds run in parallel (each fit is deterministic, so the
//! result does not depend on the thread count).
//!
//! **Warm refits.** Holding out one landmark of nine moves the optimum a
//! little, not to another basin, so a refit starts from the fit on all
//! landmarks ([`crate::calibration::fit::fit_from`]: its parameters join
//! DE's initial population and are polished before the first generation)
//! instead of being the best of several cold seeds. A refit that *lands
//! elsewhere* — moved farther from the full fit than [`ELSEWHERE_SIGMA`]
//! standard deviations of the fold's linearised fit
//! ([`Sandwich::distance_without`]) or ended at a bound the full fit was not
//! at — is refitted cold as before, DE from consecutive seeds
//! ([`fit_best`]), and the better of the two (lower stage-1 fitness) is
//! kept. [`HoldOut::refits`] says which folds restarted. With
//! `Options::warm_start` off every fold is refitted cold.

use std::ops::ControlFlow;
use std::time::Instant;

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::uncertainty::Sandwich;
use super::{Options, StopWhen};
use crate::calibration::fit::{
    Calibration, FitCovariance, FitError, FitSettings, MIN_LANDMARKS, fit_from, fit_only,
};
use crate::calibration::model::{Observation, Problem};
use crate::geometry::Intrinsics;

/// A warm refit that moved more than this many standard deviations of the
/// fold's linearised fit from the full fit has landed elsewhere (see the
/// module doc). Leaving one of nine landmarks out of the paper's data moves
/// the six-DoF optimum 0.1–1.5 of them; another basin is tens away.
pub const ELSEWHERE_SIGMA: f64 = 6.0;

/// How one fold was refitted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FoldRefit {
    /// Landmarks held out.
    pub held_out: usize,
    /// How far the warm refit moved from the full fit, in standard
    /// deviations of the fold's linearised fit (`None`: no warm refit).
    pub moved_sigma: Option<f64>,
    /// DE restarted from scratch (the warm refit landed elsewhere, or warm
    /// starts were off).
    pub restarted: bool,
    /// The stage-1 fitness (F¹) of the refit kept (reports saved before it
    /// was recorded: `None`).
    #[serde(default)]
    pub stage1_fitness: Option<f64>,
}

/// How to split the landmarks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scheme {
    /// One fold per landmark.
    LeaveOneOut,
    /// `k` folds of (nearly) equal size from a seeded shuffle.
    KFold {
        /// Number of folds.
        k: usize,
        /// Shuffle seed.
        seed: u64,
    },
}

/// Layouts up to this many landmarks get leave-one-out by default; larger ones
/// get [`AUTO_FOLDS`]-fold (LOO's cost grows with M, its benefit does not).
pub const AUTO_LOO_MAX: usize = 16;
/// Folds for larger layouts.
pub const AUTO_FOLDS: usize = 8;

impl Scheme {
    /// Leave-one-out up to [`AUTO_LOO_MAX`] landmarks, else [`AUTO_FOLDS`]-fold.
    pub fn auto(landmarks: usize, seed: u64) -> Scheme {
        if landmarks <= AUTO_LOO_MAX {
            Scheme::LeaveOneOut
        } else {
            Scheme::KFold {
                k: AUTO_FOLDS,
                seed,
            }
        }
    }

    /// The folds: for each, the indices held out (sorted).
    pub fn folds(&self, landmarks: usize) -> Vec<Vec<usize>> {
        match *self {
            Scheme::LeaveOneOut => (0..landmarks).map(|i| vec![i]).collect(),
            Scheme::KFold { k, seed } => {
                let k = k.clamp(1, landmarks.max(1));
                let mut order: Vec<usize> = (0..landmarks).collect();
                // Fisher–Yates with a seeded ChaCha8 stream.
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                for i in (1..order.len()).rev() {
                    let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                    order.swap(i, j);
                }
                let mut folds = vec![Vec::new(); k];
                for (n, i) in order.into_iter().enumerate() {
                    folds[n % k].push(i);
                }
                for f in &mut folds {
                    f.sort_unstable();
                }
                folds
            }
        }
    }
}

/// Why a held-out estimate could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HoldOutError {
    /// A fold would leave fewer landmarks than a fit needs.
    #[error(
        "holding out {held_out} of {have} landmarks leaves too few to refit (need at least {MIN_LANDMARKS})"
    )]
    TooFewLandmarks {
        /// Landmarks in the dataset.
        have: usize,
        /// Landmarks held out in the largest fold.
        held_out: usize,
    },
    /// A refit failed.
    #[error("refit without landmark(s) {held_out:?}: {source}")]
    Fit {
        /// Ids of the held-out landmarks.
        held_out: Vec<u32>,
        /// The cause.
        source: FitError,
    },
}

/// One held-out landmark's errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeldOutLandmark {
    /// Landmark id.
    pub id: u32,
    /// Index of the fold it was held out in.
    pub fold: usize,
    /// Stage-1 prediction minus compensated touch, mm.
    pub stage1_xy: [f64; 2],
    /// Its length, mm.
    pub stage1_mm: f64,
    /// Stage 1 + 2 prediction minus compensated touch, mm (when stage 2 ran).
    pub stage2_xy: Option<[f64; 2]>,
    /// Its length, mm.
    pub stage2_mm: Option<f64>,
}

/// A mean error in mm and tablet CSS px.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanError {
    /// Mean over the held-out landmarks, mm.
    pub mm: f64,
    /// The same in CSS px (mm / k).
    pub px: f64,
    /// Standard error of that mean, mm (spread of the per-landmark errors / √M).
    pub se_mm: f64,
    /// Largest single error, mm.
    pub max_mm: f64,
}

impl MeanError {
    /// From per-landmark errors (mm) and k (mm per CSS px).
    pub fn of(errors: &[f64], mm_per_css_px: f64) -> MeanError {
        let n = errors.len().max(1) as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let var = if errors.len() > 1 {
            errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)
        } else {
            0.0
        };
        MeanError {
            mm: mean,
            px: mean / mm_per_css_px,
            se_mm: (var / n).sqrt(),
            max_mm: errors.iter().copied().fold(0.0, f64::max),
        }
    }
}

/// The held-out estimate for one model and setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HoldOut {
    /// How the landmarks were split.
    pub scheme: Scheme,
    /// Number of folds (refits).
    pub folds: usize,
    /// Per landmark, in dataset order.
    pub landmarks: Vec<HeldOutLandmark>,
    /// Stage 1 mean.
    pub stage1: MeanError,
    /// Stage 1 + 2 mean (when stage 2 ran).
    pub stage2: Option<MeanError>,
    /// The in-sample (training) touching error of the full fit, stage 1, mm, for
    /// comparison: how much the fit flatters itself.
    pub in_sample_stage1_mm: f64,
    /// The same after stage 2.
    pub in_sample_stage2_mm: Option<f64>,
    /// Wall-clock time of all refits, seconds.
    pub seconds: f64,
    /// Per fold, how it was refitted (reports saved before warm refits:
    /// empty).
    #[serde(default)]
    pub refits: Vec<FoldRefit>,
}

impl HoldOut {
    /// Folds whose refit restarted DE from scratch.
    pub fn restarted(&self) -> usize {
        self.refits.iter().filter(|r| r.restarted).count()
    }
}

/// Fits `problem` `restarts` times (at least once) with consecutive seeds from
/// `settings.stage1.seed` and keeps the fit with the lowest stage-1 fitness
/// (the first on ties), with its covariance (computed for the kept fit only).
/// DE with the fast settings lands in a local minimum on some seeds (the
/// six-DoF model's F¹ ≈ 1.698 basin, the depth-scale model's 0.961 one); a
/// held-out estimate built from such refits would measure the
/// optimiser, not the model, so every cold fit here takes the best of a few
/// seeds.
pub fn fit_best(
    problem: &Problem,
    intrinsics: &Intrinsics,
    settings: &FitSettings,
    restarts: usize,
) -> Result<Calibration, FitError> {
    fit_best_until(
        problem,
        intrinsics,
        settings,
        restarts,
        &StopWhen::default(),
    )
}

/// [`fit_best`], ended early with [`FitError::Stopped`] when `stop` says so.
pub fn fit_best_until(
    problem: &Problem,
    intrinsics: &Intrinsics,
    settings: &FitSettings,
    restarts: usize,
    stop: &StopWhen,
) -> Result<Calibration, FitError> {
    let mut best = best_of_seeds(problem, intrinsics, settings, restarts, stop)?;
    best.covariance = Some(FitCovariance::of(problem, &best));
    Ok(best)
}

/// [`fit_best`] without the covariance (a refit only predicts).
fn best_of_seeds(
    problem: &Problem,
    intrinsics: &Intrinsics,
    settings: &FitSettings,
    restarts: usize,
    stop: &StopWhen,
) -> Result<Calibration, FitError> {
    let mut best: Option<Calibration> = None;
    for r in 0..restarts.max(1) as u64 {
        let mut s = settings.clone();
        s.stage1.seed = settings.stage1.seed.wrapping_add(r);
        s.stage2.seed = settings.stage2.seed.wrapping_add(r);
        let c = fit_only(problem, intrinsics, &s, &mut |_| {
            if stop.now() {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        })?;
        if stop.now() {
            return Err(FitError::Stopped);
        }
        if best
            .as_ref()
            .is_none_or(|b| c.stage1.score.total < b.stage1.score.total)
        {
            best = Some(c);
        }
    }
    Ok(best.expect("at least one fit ran"))
}

/// The refit of one fold (see the module doc): warm from `full` where that
/// stays in `full`'s basin, else (or with `sandwich` `None`: warm starts off)
/// cold from `restarts` seeds.
fn refit_fold(
    sub: &Problem,
    intrinsics: &Intrinsics,
    settings: &FitSettings,
    full: &Calibration,
    sandwich: Option<&Sandwich>,
    held: &[usize],
    options: &Options,
) -> Result<(Calibration, FoldRefit), FitError> {
    let (restarts, stop) = (options.restarts, &options.stop);
    let Some(sw) = sandwich else {
        let cold = best_of_seeds(sub, intrinsics, settings, restarts, stop)?;
        let how = FoldRefit {
            held_out: held.len(),
            moved_sigma: None,
            restarted: true,
            stage1_fitness: Some(cold.stage1.score.total),
        };
        return Ok((cold, how));
    };
    let warm = fit_from(sub, intrinsics, settings, full)?;
    if stop.now() {
        return Err(FitError::Stopped);
    }
    let moved = sw.distance_without(held, &full.stage1.vector, &warm.stage1.vector);
    let mut how = FoldRefit {
        held_out: held.len(),
        moved_sigma: Some(moved),
        restarted: moved.is_nan() || moved > ELSEWHERE_SIGMA || new_bound(&warm, full),
        stage1_fitness: Some(warm.stage1.score.total),
    };
    if !how.restarted {
        return Ok((warm, how));
    }
    let cold = best_of_seeds(sub, intrinsics, settings, restarts, stop)?;
    let keep = if cold.stage1.score.total < warm.stage1.score.total {
        cold
    } else {
        warm
    };
    how.stage1_fitness = Some(keep.stage1.score.total);
    Ok((keep, how))
}

/// True when a parameter of `refit` sits at a bound (within 10⁻⁶ of its
/// range) that `full`'s does not: the polish was stopped there, the refit's
/// own optimum may lie elsewhere.
fn new_bound(refit: &Calibration, full: &Calibration) -> bool {
    let at = |v: f64, b: [f64; 2]| {
        let tol = 1e-6 * (b[1] - b[0]).abs();
        v <= b[0] + tol || v >= b[1] - tol
    };
    refit
        .stage1
        .vector
        .iter()
        .zip(&full.stage1.vector)
        .zip(&refit.stage1.bounds)
        .any(|((&r, &f), &b)| at(r, b) && !at(f, b))
}

/// `problem` restricted to the landmarks not in `held_out` (sorted indices),
/// with stage 2's centre recomputed for the remaining layout (the landmark
/// nearest the remaining landmarks' centroid, as [`crate::dataset::Dataset::problem`] does).
pub fn without(problem: &Problem, held_out: &[usize]) -> Problem {
    let observations: Vec<Observation> = problem
        .observations
        .iter()
        .enumerate()
        .filter(|(i, _)| held_out.binary_search(i).is_err())
        .map(|(_, o)| *o)
        .collect();
    let centre = centre_of(&observations);
    Problem {
        capture: problem.capture,
        observations,
        mm_per_css_px: problem.mm_per_css_px,
        centre,
    }
}

/// Index of the landmark nearest the centroid of the page points.
pub fn centre_of(observations: &[Observation]) -> usize {
    let n = observations.len().max(1) as f64;
    let cx = observations.iter().map(|o| o.page_mm[0]).sum::<f64>() / n;
    let cy = observations.iter().map(|o| o.page_mm[1]).sum::<f64>() / n;
    (0..observations.len())
        .min_by(|&a, &b| {
            let d = |i: usize| {
                let p = observations[i].page_mm;
                (p[0] - cx).powi(2) + (p[1] - cy).powi(2)
            };
            d(a).total_cmp(&d(b))
        })
        .unwrap_or(0)
}

/// The prediction errors of calibration `c` on observation `o`: (stage 1,
/// stage 1 + 2) hand target minus the compensated touch, mm.
pub fn prediction_error(c: &Calibration, o: &Observation) -> ([f64; 2], Option<[f64; 2]>) {
    let k = &c.stage1.kinematics;
    let r = k.compensated_hand(o.hand_xy, o.delta_mm);
    let h1 = k.hand_target(o.camera_point, &o.hand_rotation);
    let e1 = [h1[0] - r[0], h1[1] - r[1]];
    let e2 = c.stage2.as_ref().map(|s2| {
        let a = s2.a1.apply(s2.centre1, k.camera_to_base(o.camera_point));
        let pen = k.pen_offset(&o.hand_rotation);
        let h2 = s2.a2.apply(s2.centre2, [a[0] - pen[0], a[1] - pen[1]]);
        [h2[0] - r[0], h2[1] - r[1]]
    });
    (e1, e2)
}

/// Refits `problem` once per fold of `scheme` and measures the touching error
/// on the held-out landmarks. `full` is the fit on all landmarks (for the
/// in-sample figures, and the start of the warm refits); the refits use
/// `settings` unchanged. With `options.warm_start` each refit starts from `full` and
/// restarts from `options.restarts` seeds only where it lands elsewhere; without, each
/// is the best of `options.restarts` cold seeds ([`fit_best`]).
pub fn hold_out(
    problem: &Problem,
    intrinsics: &Intrinsics,
    settings: &FitSettings,
    full: &Calibration,
    scheme: Scheme,
    options: &Options,
) -> Result<HoldOut, HoldOutError> {
    let started = Instant::now();
    let m = problem.len();
    let folds = scheme.folds(m);
    let largest = folds.iter().map(Vec::len).max().unwrap_or(0);
    if m < largest + MIN_LANDMARKS {
        return Err(HoldOutError::TooFewLandmarks {
            have: m,
            held_out: largest,
        });
    }
    let model = full.settings.model;
    let res1 = |p: &[f64], out: &mut Vec<[f64; 2]>| problem.pair_residuals(&model, p, out);
    let sandwich = options
        .warm_start
        .then(|| Sandwich::new(&res1, &full.stage1.vector, &full.stage1.bounds));
    let refits: Vec<Result<(Calibration, FoldRefit), HoldOutError>> = folds
        .par_iter()
        .map(|held| {
            let sub = without(problem, held);
            refit_fold(
                &sub,
                intrinsics,
                settings,
                full,
                sandwich.as_ref(),
                held,
                options,
            )
            .map_err(|source| HoldOutError::Fit {
                held_out: held.iter().map(|&i| problem.observations[i].id).collect(),
                source,
            })
        })
        .collect();
    let mut landmarks: Vec<Option<HeldOutLandmark>> = vec![None; m];
    let mut how = Vec::with_capacity(folds.len());
    for (f, (held, refit)) in folds.iter().zip(refits).enumerate() {
        let (c, h) = refit?;
        how.push(h);
        for &i in held {
            let o = &problem.observations[i];
            let (e1, e2) = prediction_error(&c, o);
            landmarks[i] = Some(HeldOutLandmark {
                id: o.id,
                fold: f,
                stage1_xy: e1,
                stage1_mm: e1[0].hypot(e1[1]),
                stage2_xy: e2,
                stage2_mm: e2.map(|e| e[0].hypot(e[1])),
            });
        }
    }
    let landmarks: Vec<HeldOutLandmark> = landmarks
        .into_iter()
        .map(|l| l.expect("every landmark is in exactly one fold"))
        .collect();
    let k = problem.mm_per_css_px;
    let e1: Vec<f64> = landmarks.iter().map(|l| l.stage1_mm).collect();
    let e2: Option<Vec<f64>> = landmarks.iter().map(|l| l.stage2_mm).collect();
    Ok(HoldOut {
        scheme,
        folds: folds.len(),
        stage1: MeanError::of(&e1, k),
        stage2: e2.map(|e| MeanError::of(&e, k)),
        landmarks,
        in_sample_stage1_mm: full.stage1.score.f2,
        in_sample_stage2_mm: full.stage2.as_ref().map(|s| s.score.f2),
        seconds: started.elapsed().as_secs_f64(),
        refits: how,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn k_fold_partitions_every_landmark_once() {
        let folds = Scheme::KFold { k: 4, seed: 7 }.folds(18);
        assert_eq!(folds.len(), 4);
        let mut all: Vec<usize> = folds.concat();
        all.sort_unstable();
        assert_eq!(all, (0..18).collect::<Vec<_>>());
        assert!(folds.iter().all(|f| f.len() == 4 || f.len() == 5));
        // Seeded: the same split every time, another seed another split.
        assert_eq!(folds, Scheme::KFold { k: 4, seed: 7 }.folds(18));
        assert_ne!(folds, Scheme::KFold { k: 4, seed: 8 }.folds(18));
    }

    #[test]
    fn auto_picks_loo_for_small_layouts() {
        assert_eq!(Scheme::auto(9, 1), Scheme::LeaveOneOut);
        assert!(matches!(Scheme::auto(25, 1), Scheme::KFold { k: 8, .. }));
    }
}
