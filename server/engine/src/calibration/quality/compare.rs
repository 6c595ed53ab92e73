//! Model selection: fit several stage-1 models (each with and without the
//! stage-2 corrections), rank the candidates by held-out touching error, not
//! by training fit, and recommend one.
//!
//! The rule: the candidate with the lowest held-out mean error wins unless a
//! simpler candidate (fewer parameters) is within one standard error of the
//! paired difference (per-landmark held-out errors of the two candidates,
//! differenced, spread / √M): then the simplest such candidate is recommended,
//! because nine landmarks cannot tell the two apart and the simpler one has
//! fewer ways to go wrong away from them (the "one-standard-error rule").
//! Pure.

use serde::{Deserialize, Serialize};

use super::holdout::MeanError;
use super::{Options, QualityError, QualityReport, assess};
use crate::calibration::fit::FitSettings;
use crate::calibration::model::{Model, ModelKind, Problem};
use crate::calibration::stage2::STAGE2_PARAMS;
use crate::geometry::Intrinsics;

/// One ranked candidate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// `htm`, `htm + stage 2`, …
    pub name: String,
    /// Stage-1 model's short name.
    pub model: String,
    /// With the stage-2 corrections.
    pub stage2: bool,
    /// Fitted parameters (stage 1 + stage 2's ten when used).
    pub parameters: usize,
    /// In-sample touching error on the fitting landmarks, mm.
    pub in_sample_mm: f64,
    /// The fitness on the fitting landmarks (F¹ or F²), mm.
    pub fitness: f64,
    /// Held-out touching error.
    pub held_out: MeanError,
    /// Per-landmark held-out errors, mm, dataset order.
    pub per_landmark_mm: Vec<f64>,
    /// Warnings of the model that are not known symmetries (short form).
    pub problems: Vec<String>,
}

/// The comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// Candidates, best held-out error first.
    pub ranking: Vec<Candidate>,
    /// Index into `ranking` of the recommended candidate.
    pub recommended: usize,
    /// Why, in words.
    pub reason: String,
    /// The full report of every model fitted.
    pub reports: Vec<QualityReport>,
    /// Total wall-clock time, seconds.
    pub seconds: f64,
}

/// The models `--compare` fits by default: six-DoF, DH (Eq. 20 as written) and
/// the six-DoF model with a depth scale.
pub fn default_models() -> Vec<Model> {
    vec![
        Model::HTM,
        Model {
            kind: ModelKind::Dh,
            dh_compat: false,
        },
        Model {
            kind: ModelKind::HtmDepth,
            dh_compat: false,
        },
    ]
}

/// Fits every model in `models` (each with stage 2, so stage 1 alone and
/// stage 1 + 2 are two candidates), starting from `base` with the model and
/// the bounds replaced (`bounds_for(kind)`; `None`: derived from the data).
pub fn compare(
    problem: &Problem,
    intrinsics: &Intrinsics,
    base: &FitSettings,
    models: &[Model],
    bounds_for: &dyn Fn(ModelKind) -> Option<Vec<[f64; 2]>>,
    options: &Options,
) -> Result<Comparison, QualityError> {
    let started = std::time::Instant::now();
    let mut reports = Vec::new();
    let mut candidates = Vec::new();
    for model in models {
        let mut s = base.clone();
        s.model = *model;
        s.bounds = bounds_for(model.kind);
        s.run_stage2 = true;
        let (_, report) = assess(problem, intrinsics, &s, options)?;
        let problems: Vec<String> = report.problems().map(short).collect();
        let p1 = model.dim();
        candidates.push(Candidate {
            name: model.kind.name().to_string(),
            model: model.kind.name().to_string(),
            stage2: false,
            parameters: p1,
            in_sample_mm: report.stage1.f2,
            fitness: report.stage1.total,
            held_out: report.hold_out.stage1,
            per_landmark_mm: report
                .hold_out
                .landmarks
                .iter()
                .map(|l| l.stage1_mm)
                .collect(),
            problems: problems.clone(),
        });
        if let (Some(s2), Some(h2)) = (report.stage2, report.hold_out.stage2) {
            candidates.push(Candidate {
                name: format!("{} + stage 2", model.kind.name()),
                model: model.kind.name().to_string(),
                stage2: true,
                parameters: p1 + STAGE2_PARAMS.len(),
                in_sample_mm: s2.f2,
                fitness: s2.total,
                held_out: h2,
                per_landmark_mm: report
                    .hold_out
                    .landmarks
                    .iter()
                    .map(|l| l.stage2_mm.unwrap_or(f64::NAN))
                    .collect(),
                problems,
            });
        }
        reports.push(report);
    }
    candidates.sort_by(|a, b| a.held_out.mm.total_cmp(&b.held_out.mm));
    let (recommended, reason) = recommend(&candidates);
    Ok(Comparison {
        ranking: candidates,
        recommended,
        reason,
        reports,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// A warning in a few words, for the ranking's notes.
fn short(w: &super::warnings::Warning) -> String {
    use super::warnings::WarningKind as K;
    let p = w.parameters.join(", ");
    match w.kind {
        K::AtBound => format!("{p} at its bound"),
        K::FlatDirection => format!("{p} not constrained"),
        K::PoorlyDetermined => format!("{p} poorly determined"),
        K::SignSymmetry => format!("{p} sign symmetry"),
        K::LittleHandRotation => "too little hand rotation".into(),
        K::LandmarksClose => "landmarks too close together".into(),
        K::SmallSpread => "landmarks cover too small an area".into(),
    }
}

/// Standard error of the mean paired difference a − b.
fn paired_se(a: &[f64], b: &[f64]) -> f64 {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let n = d.len() as f64;
    if d.len() < 2 {
        return 0.0;
    }
    let mean = d.iter().sum::<f64>() / n;
    (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt()
}

/// The one-standard-error rule over ranked candidates (see the module doc).
pub fn recommend(ranked: &[Candidate]) -> (usize, String) {
    let Some(best) = ranked.first() else {
        return (0, "no candidates".into());
    };
    let mut pick = 0;
    for (i, c) in ranked.iter().enumerate().skip(1) {
        let se = paired_se(&c.per_landmark_mm, &best.per_landmark_mm);
        let close = c.held_out.mm - best.held_out.mm <= se;
        if close && c.parameters < ranked[pick].parameters {
            pick = i;
        }
    }
    let chosen = &ranked[pick];
    let reason = if pick == 0 {
        let runner = ranked.get(1).map_or(String::new(), |r| {
            format!(
                "; the next, {}, misses by {:.3} mm (held out), {:.3} mm more",
                r.name,
                r.held_out.mm,
                r.held_out.mm - best.held_out.mm
            )
        });
        format!(
            "{} has the lowest held-out touching error, {:.3} mm ({:.2} px){runner}",
            best.name, best.held_out.mm, best.held_out.px
        )
    } else {
        format!(
            "{} has the lowest held-out error ({:.3} mm), but {} ({} parameters instead of {}) \
             is within one standard error of it ({:.3} mm): the data cannot tell them apart, \
             so the simpler model is recommended",
            best.name,
            best.held_out.mm,
            chosen.name,
            chosen.parameters,
            best.parameters,
            chosen.held_out.mm
        )
    };
    let reason = if chosen.problems.is_empty() {
        reason
    } else {
        format!("{reason} (note: {})", chosen.problems.join("; "))
    };
    (pick, reason)
}
