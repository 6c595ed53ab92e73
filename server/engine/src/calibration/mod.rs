//! The calibration engine (Sato 2023, `docs/model.md`): the six-DoF and DH models,
//! the stage-1 and stage-2 fitness, differential evolution with a local polish,
//! search bounds and the two-stage fit with its result type. Pure: no tokio, no
//! logging, no I/O; a seed in, bit-identical results out whatever the thread count.
//!
//! - [`model`]: prepared observations ([`Problem`]), the models' parameters and
//!   kinematics, F¹ and per-landmark residuals.
//! - [`batch`]: F¹ of several six-DoF candidates at once (SIMD over
//!   individuals), the optimiser's fast path.
//! - [`stage2`]: the affine corrections and F².
//! - [`de`]: DE/rand/1/bin, deterministic and parallel.
//! - [`polish`]: bounded Nelder–Mead.
//! - [`bounds`]: the paper's ranges and data-derived defaults.
//! - [`dh_start`]: the DH model's start from the coarse estimate (two small
//!   fits of its camera and tablet blocks).
//! - [`capture_set`]: the hand poses of a capture set (several views).
//! - [`rigid`]: the 3-D model (camera and tablet six-DoF, pen x, y, z) and
//!   its maximum-likelihood fit over every capture and touch.
//! - [`robust`]: the noise estimate and the Huber threshold the weighted fits
//!   share.
//! - [`classical`]: the classical baseline beside the joint fit (OpenCV's
//!   PnP and AX = XB, the four-point pen fit).
//! - [`touch_start`]: the 3-D fit's start from touches that aim at no
//!   landmark (the pen and the screen from the contacts, the camera from the
//!   captures).
//! - [`bounded`]: SVD and eigen-decompositions with a finite check and an
//!   iteration cap (no input can spin them).
//! - [`fit`]: [`calibrate`], [`Calibration`] and the hand-target mapping.
//! - [`quality`]: held-out error, uncertainty, identifiability warnings and
//!   model selection.
//! - [`weighted`]: the planar models by weighted least squares (maximum
//!   likelihood, noise estimated from the data), an option beside the
//!   paper's objective.

use std::ops::ControlFlow;

use crate::geometry::Intrinsics;

pub mod batch;
pub mod bounded;
pub mod bounds;
pub mod capture_set;
pub mod classical;
pub mod de;
pub mod dh_start;
pub mod fit;
pub mod model;
pub mod polish;
pub mod quality;
pub mod rigid;
pub mod robust;
pub mod simd;
pub mod stage2;
pub mod touch_start;
mod trig;
pub mod weighted;

pub use fit::{Calibration, FitError, FitSettings, HandOrientation, Objective, Progress};
pub use model::{Kinematics, Model, ModelKind, Problem, Score};
pub use trig::sincos_deg;

/// Fits a problem and computes the fit's parameter covariance (what the
/// run-time mapping propagates to a target). `progress` is called after every
/// DE generation and can stop the fit (the result then holds the best found
/// so far).
pub fn calibrate(
    problem: &Problem,
    intrinsics: &Intrinsics,
    settings: &FitSettings,
    progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
) -> Result<Calibration, FitError> {
    let mut c = fit::fit_only(problem, intrinsics, settings, progress)?;
    c.covariance = Some(fit::FitCovariance::of(problem, &c));
    Ok(c)
}
