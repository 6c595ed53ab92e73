//! The calibrate step: the session's current samples fitted on a blocking
//! thread with progress streamed, the calibration kept, then (unless switched
//! off) its quality report ([`super::quality`]); and kept calibrations read
//! back.

use std::ops::ControlFlow;
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::quality::{self, QualityView};
use super::{Console, ConsoleError, Event, Job, blocking, lock};
use crate::calibration::quality::StopWhen;
use crate::calibration::{self, Calibration, FitSettings, Model, ModelKind};
use crate::session::{CalibrationRecord, Entry};

/// Request body of a fit.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrateRequest {
    /// `htm` (six-DoF, default) or `dh`.
    pub model: ModelKind,
    /// Run stage 2 (default on).
    pub stage2: bool,
    /// The DE seed.
    pub seed: u64,
    /// Compute the quality report after the fit (default on).
    pub quality: bool,
    /// Seeds per held-out refit (the best is kept; default
    /// [`crate::calibration::quality::DEFAULT_RESTARTS`]).
    pub quality_restarts: usize,
}

/// The most seeds a held-out refit may try from the console: a request is a
/// job the console runs one at a time, so its cost is bounded (1 000 000
/// restarts would hold both cores for hours).
pub const MAX_QUALITY_RESTARTS: usize = 20;

impl Default for CalibrateRequest {
    fn default() -> Self {
        Self {
            model: ModelKind::Htm,
            stage2: true,
            seed: 1,
            quality: true,
            quality_restarts: crate::calibration::quality::DEFAULT_RESTARTS,
        }
    }
}

/// What a fit answers: the calibration kept and, unless it was switched off
/// or could not be made, its quality report.
#[derive(Debug, Clone, Serialize)]
pub struct Calibrated {
    /// The log record.
    pub record: CalibrationRecord,
    /// The calibration.
    pub calibration: Calibration,
    /// The quality report.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quality: Option<QualityView>,
    /// Why there is no quality report, in words.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quality_error: Option<String>,
}

impl Console {
    /// Fits the session's current samples, streaming progress; keeps the
    /// calibration, then (unless switched off) computes and keeps its quality
    /// report, all on a blocking thread while the console shows the job.
    ///
    /// # Errors
    /// Busy, not enough samples, the fit failed, or the file cannot be
    /// written. A quality report that cannot be made does not fail the fit:
    /// the answer says why in `quality_error`.
    pub async fn calibrate(
        self: &Arc<Self>,
        session: &str,
        req: CalibrateRequest,
    ) -> Result<Calibrated, ConsoleError> {
        let s = self.session(session)?;
        if req.quality && !(1..=MAX_QUALITY_RESTARTS).contains(&req.quality_restarts) {
            return Err(ConsoleError::invalid(format!(
                "quality_restarts is {}: it must be from 1 to {MAX_QUALITY_RESTARTS} (the seeds \
                 each held-out refit tries; the report's time grows with it)",
                req.quality_restarts
            )));
        }
        let _job = self.begin(Job::Calibrating)?;
        let console = self.clone();
        let sid = session.to_owned();
        let result = blocking(move || {
            let dataset = {
                let session = lock(&s);
                match session.dataset() {
                    Err(_) if session.auto_touches().next().is_some() => {
                        return Err(ConsoleError::conflict(
                            "this session's touches are automatic and aim at no landmark: the \
                             console fits the planar model on landmark touches; export the \
                             dataset (step 8) and run `tabletcal calibrate dataset.json` for \
                             the 3-D model, which fits automatic touches",
                        ));
                    }
                    d => d?,
                }
            };
            dataset.validate().map_err(|e| {
                ConsoleError::conflict(format!("the samples cannot be fitted: {e}"))
            })?;
            let problem = dataset.problem();
            let mut settings = FitSettings::fast(
                Model {
                    kind: req.model,
                    dh_compat: false,
                },
                req.seed,
            );
            settings.run_stage2 = req.stage2;
            let started = Instant::now();
            let mut last = Instant::now() - Duration::from_secs(1);
            let calibration =
                calibration::calibrate(&problem, &dataset.intrinsics, &settings, &mut |p| {
                    if last.elapsed() >= Duration::from_millis(100) {
                        last = Instant::now();
                        console.emit(Event::Progress {
                            session: sid.clone(),
                            stage: p.stage,
                            generation: p.de.generation,
                            best: p.de.best,
                        });
                    }
                    if console.shutdown.is_cancelled() {
                        ControlFlow::Break(())
                    } else {
                        ControlFlow::Continue(())
                    }
                })
                .map_err(|e| ConsoleError::conflict(format!("the fit failed: {e}")))?;
            let fit_seconds = started.elapsed().as_secs_f64();
            let record = {
                let mut session = lock(&s);
                let n = session.next_calibration_no();
                let file = session.save_calibration(n, &calibration)?;
                let record = CalibrationRecord {
                    n,
                    file,
                    model: req.model,
                    stage2: calibration.stage2.is_some(),
                    final_total_mm: calibration.final_score().total,
                    landmarks: dataset.landmarks.iter().map(|l| l.id).collect(),
                    origin: None,
                };
                match session.append(Entry::Calibration(record))? {
                    Entry::Calibration(c) => c.clone(),
                    _ => unreachable!("append returns what was appended"),
                }
            };
            console.emit(Event::Calibrated {
                session: sid.clone(),
                calibration: record.clone(),
            });
            let (quality, quality_error) = if req.quality {
                console.emit(Event::Assessing {
                    session: sid.clone(),
                    calibration_n: record.n,
                });
                let job = quality::Assessment {
                    session_id: &sid,
                    calibration_n: record.n,
                    problem: &problem,
                    intrinsics: &dataset.intrinsics,
                    calibration: &calibration,
                    fit_seconds,
                    restarts: req.quality_restarts,
                    stop: {
                        let shutdown = console.shutdown.clone();
                        StopWhen::new(move || shutdown.is_cancelled())
                    },
                };
                match quality::assess_and_keep(&s, &job) {
                    Ok(view) => {
                        console.emit(Event::Assessed {
                            session: sid.clone(),
                            quality: view.record.clone(),
                        });
                        (Some(view), None)
                    }
                    Err(e) => (None, Some(e.message)),
                }
            } else {
                (None, None)
            };
            Ok(Calibrated {
                record,
                calibration,
                quality,
                quality_error,
            })
        })
        .await?;
        Ok(result)
    }

    /// Calibration `n` of a session (`None`: the latest).
    ///
    /// # Errors
    /// No such session or calibration.
    pub async fn calibration(
        &self,
        session: &str,
        n: Option<u32>,
    ) -> Result<(CalibrationRecord, Calibration), ConsoleError> {
        let s = self.session(session)?;
        blocking(move || {
            let session = lock(&s);
            let rec = session
                .calibrations()
                .filter(|c| n.is_none_or(|n| c.n == n))
                .last()
                .cloned()
                .ok_or_else(|| match n {
                    Some(n) => ConsoleError::not_found(format!("there is no calibration {n}")),
                    None => ConsoleError::not_found("no calibration yet: run the calibrate step"),
                })?;
            let c = session.load_calibration(&rec)?;
            Ok((rec, c))
        })
        .await
    }
}
