//! The calibrate step: the session's current samples fitted on a blocking
//! thread with progress streamed, the calibration kept, then (unless switched
//! off) its quality report ([`super::quality`]); and kept calibrations read
//! back. A session with automatic touches is fitted with the 3-D model
//! ([`crate::calibration::rigid`]), which needs no touch aimed at a landmark
//! and holds from any pose, its quality report
//! ([`crate::calibration::quality::rigid`]) kept in its record; the paper's
//! planar model otherwise.

use std::ops::ControlFlow;
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::quality::{self, QualityView};
use super::{Console, ConsoleError, Event, Job, blocking, lock};
use crate::calibration::quality::StopWhen;
use crate::calibration::quality::rigid::{self as quality3d, Quality3d, Quality3dError};
use crate::calibration::rigid::Calibration3d;
use crate::calibration::{self, Calibration, FitSettings, Model, ModelKind};
use crate::session::{Calibration3dRecord, CalibrationRecord, Entry, Session};

/// Which model a fit uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum FitKind {
    /// The paper's planar model (`model`, `stage2`) on the landmark touches.
    #[serde(rename = "planar")]
    Planar,
    /// The 3-D model on every capture and touch, automatic ones included.
    #[serde(rename = "3d")]
    ThreeD,
}

/// Request body of a fit.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrateRequest {
    /// `planar` or `3d`; unset: `3d` when the session has automatic touches,
    /// else `planar`.
    pub fit: Option<FitKind>,
    /// The planar model: `htm` (six-DoF, default) or `dh`.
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
    /// The console page that asks, by a number it chose (any): the job's
    /// status and events carry it, so the page tells its own fit from
    /// another console's even when the fit's events reach it after the
    /// answer.
    pub console: Option<u64>,
}

/// The most seeds a held-out refit may try from the console: a request is a
/// job the console runs one at a time, so its cost is bounded (1 000 000
/// restarts would hold both cores for hours).
pub const MAX_QUALITY_RESTARTS: usize = 20;

impl Default for CalibrateRequest {
    fn default() -> Self {
        Self {
            fit: None,
            model: ModelKind::Htm,
            stage2: true,
            seed: 1,
            quality: true,
            quality_restarts: crate::calibration::quality::DEFAULT_RESTARTS,
            console: None,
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

/// What a 3-D fit answers: the calibration kept.
#[derive(Debug, Clone, Serialize)]
pub struct Calibrated3d {
    /// The log record.
    pub record: Calibration3dRecord,
    /// The calibration.
    pub calibration: Calibration3d,
}

/// What a fit answers, by model (`"fit": "planar"` or `"3d"` in the JSON).
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "fit")]
pub enum Fitted {
    /// The paper's planar model.
    #[serde(rename = "planar")]
    Planar(Box<Calibrated>),
    /// The 3-D model.
    #[serde(rename = "3d")]
    ThreeD(Box<Calibrated3d>),
}

/// A kept calibration of either model.
#[derive(Debug, Clone)]
pub enum AnyCalibration {
    /// The paper's planar model.
    Planar(CalibrationRecord, Box<Calibration>),
    /// The 3-D model.
    ThreeD(Box<Calibration3dRecord>, Box<Calibration3d>),
}

impl AnyCalibration {
    /// Its number in the session.
    pub fn n(&self) -> u32 {
        match self {
            AnyCalibration::Planar(r, _) => r.n,
            AnyCalibration::ThreeD(r, _) => r.n,
        }
    }
}

impl Console {
    /// Fits the session's current samples with the model `req.fit` names
    /// (see [`CalibrateRequest::fit`]) and keeps the calibration.
    ///
    /// # Errors
    /// As [`Self::calibrate_planar`] or [`Self::calibrate_3d`].
    pub async fn calibrate(
        self: &Arc<Self>,
        session: &str,
        req: CalibrateRequest,
    ) -> Result<Fitted, ConsoleError> {
        let s = self.session(session)?;
        let fit = match req.fit {
            Some(fit) => fit,
            None if lock(&s).auto_touches().next().is_some() => FitKind::ThreeD,
            None => FitKind::Planar,
        };
        match fit {
            FitKind::Planar => Ok(Fitted::Planar(Box::new(
                self.calibrate_planar(session, req).await?,
            ))),
            FitKind::ThreeD => Ok(Fitted::ThreeD(Box::new(
                self.calibrate_3d(session, req.seed, req.console).await?,
            ))),
        }
    }

    /// Fits the 3-D model to the session's version-2 dataset (every
    /// landmark of the current capture, every touch) on a blocking thread
    /// and keeps it: from the planar start when four or more landmarks were
    /// touched, else from the touches alone. `seed`: the planar start's;
    /// `console`: the page that asks (see [`CalibrateRequest::console`]).
    ///
    /// # Errors
    /// Busy, no usable capture, too few touches, the fit failed, or the file
    /// cannot be written.
    pub async fn calibrate_3d(
        self: &Arc<Self>,
        session: &str,
        seed: u64,
        console: Option<u64>,
    ) -> Result<Calibrated3d, ConsoleError> {
        let s = self.session(session)?;
        let _job = self.begin_for(Job::Calibrating, console)?;
        let console = self.clone();
        let sid = session.to_owned();
        blocking(move || {
            let dataset = lock(&s).dataset_v2()?;
            let calibration = Calibration3d::of(&dataset, seed)
                .map_err(|e| ConsoleError::conflict(format!("the 3-D fit failed: {e}")))?;
            let quality = quality3d::assess(&dataset, &calibration.fit);
            let record = keep_3d(&mut lock(&s), &calibration, quality)?;
            console.emit(Event::Calibrated3d {
                session: sid,
                calibration: record.clone(),
            });
            Ok(Calibrated3d {
                record,
                calibration,
            })
        })
        .await
    }

    /// Fits the paper's planar model to the session's landmark touches,
    /// streaming progress; keeps the calibration, then (unless switched off)
    /// computes and keeps its quality report, all on a blocking thread while
    /// the console shows the job.
    ///
    /// # Errors
    /// Busy, not enough samples, the fit failed, or the file cannot be
    /// written. A quality report that cannot be made does not fail the fit:
    /// the answer says why in `quality_error`.
    pub async fn calibrate_planar(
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
        let _job = self.begin_for(Job::Calibrating, req.console)?;
        let console = self.clone();
        let sid = session.to_owned();
        let result = blocking(move || {
            let dataset = {
                let session = lock(&s);
                match session.dataset() {
                    Err(_) if session.auto_touches().next().is_some() => {
                        return Err(ConsoleError::conflict(
                            "this session's touches are automatic and aim at no landmark: the \
                             planar model needs touches aimed at landmarks; fit the 3-D model \
                             (\"fit\": \"3d\", the default for such a session)",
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

    /// Calibration `n` of a session of either model (`None`: the latest,
    /// planar or 3-D).
    ///
    /// # Errors
    /// No such session or calibration.
    pub async fn any_calibration(
        &self,
        session: &str,
        n: Option<u32>,
    ) -> Result<AnyCalibration, ConsoleError> {
        let s = self.session(session)?;
        blocking(move || {
            let session = lock(&s);
            let wanted = |m: u32| n.is_none_or(|n| m == n);
            let planar = session.calibrations().filter(|c| wanted(c.n)).last();
            let three_d = session.calibrations_3d().filter(|c| wanted(c.n)).last();
            match (planar, three_d) {
                (_, Some(r)) if planar.is_none_or(|p| p.n < r.n) => Ok(AnyCalibration::ThreeD(
                    Box::new(r.clone()),
                    Box::new(session.load_calibration_3d(r)?),
                )),
                (Some(r), _) => Ok(AnyCalibration::Planar(
                    r.clone(),
                    Box::new(session.load_calibration(r)?),
                )),
                _ => Err(no_calibration(n)),
            }
        })
        .await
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
                .ok_or_else(|| match session.calibrations_3d().last() {
                    Some(r) if n.is_none_or(|n| n == r.n) => ConsoleError::conflict(format!(
                        "calibration {} is of the 3-D model and this needs the paper's planar \
                         model: record landmark touches by hand (step 3) and calibrate with \
                         \"fit\": \"planar\"",
                        r.n
                    )),
                    _ => no_calibration(n),
                })?;
            let c = session.load_calibration(&rec)?;
            Ok((rec, c))
        })
        .await
    }
}

fn no_calibration(n: Option<u32>) -> ConsoleError {
    match n {
        Some(n) => ConsoleError::not_found(format!("there is no calibration {n}")),
        None => ConsoleError::not_found("no calibration yet: run the calibrate step"),
    }
}

/// Saves `calibration` as the session's next calibration and logs its record.
fn keep_3d(
    session: &mut Session,
    calibration: &Calibration3d,
    quality: Result<Quality3d, Quality3dError>,
) -> Result<Calibration3dRecord, ConsoleError> {
    let n = session.next_calibration_no();
    let file = session.save_calibration_3d(n, calibration)?;
    let fit = &calibration.fit;
    let record = Calibration3dRecord {
        n,
        file,
        start: if calibration.planar_start.is_empty() {
            "touches"
        } else {
            "planar"
        }
        .to_owned(),
        counts: fit.counts,
        params: fit.params,
        residuals: fit.residuals,
        noise: fit.noise,
        gauge: fit.gauge.clone(),
        quality_error: quality.as_ref().err().map(|e| e.to_string()),
        quality: quality.ok().map(Box::new),
    };
    session.append(Entry::Calibration3d(record.clone()))?;
    Ok(record)
}
