//! The calibrate step's quality report (issue 8): after a fit, the held-out
//! (leave-one-out or k-fold) touching error of stage 1 and stages 1 + 2, the
//! parameters' standard errors and correlations, identifiability warnings
//! and the predicted touching-error map, from
//! [`crate::calibration::quality::assess_fitted`] on the samples the fit was
//! made on (as `tabletcal quality` does for a dataset file).
//!
//! The report is kept beside its calibration (`quality-NNN.json` and the map
//! as `quality-NNN-map.svg`, written atomically) and summarised in the log
//! ([`QualityRecord`]). The computation is CPU work: it runs on the blocking
//! thread of the fit, never on the async runtime.

use std::sync::Mutex;

use serde::Serialize;

use super::{ApiError, Console, blocking, lock};
use crate::calibration::Calibration;
use crate::calibration::Problem;
use crate::calibration::quality::holdout::Scheme;
use crate::calibration::quality::{self, Options, QualityReport};
use crate::geometry::Intrinsics;
use crate::session::{Entry, QualityRecord, Session};

/// A quality report as the console shows it.
#[derive(Debug, Clone, Serialize)]
pub struct QualityView {
    /// The log's summary (files, held-out means).
    pub record: QualityRecord,
    /// The in-sample touching error of the calibration (what the fit claims
    /// on its own landmarks), mm and px: the figure to compare with.
    pub in_sample_mm: f64,
    /// The same in CSS px.
    pub in_sample_px: f64,
    /// Which figure to trust, in one sentence.
    pub advice: String,
    /// The whole report.
    pub report: QualityReport,
}

/// What [`assess_and_keep`] needs: the fit and the samples it was made on.
#[derive(Debug)]
pub(super) struct Assessment<'a> {
    /// The session's id (for the map's title).
    pub session_id: &'a str,
    /// The calibration's number in the session.
    pub calibration_n: u32,
    /// The samples.
    pub problem: &'a Problem,
    /// The camera's intrinsics.
    pub intrinsics: &'a Intrinsics,
    /// The fit.
    pub calibration: &'a Calibration,
    /// How long it took, s.
    pub fit_seconds: f64,
    /// Seeds per held-out refit.
    pub restarts: usize,
}

/// The name of calibration `n`'s quality report.
pub fn report_file(n: u32) -> String {
    format!("quality-{n:03}.json")
}

/// The name of calibration `n`'s predicted touching-error map.
pub fn map_file(n: u32) -> String {
    format!("quality-{n:03}-map.svg")
}

/// The in-sample touching error of the calibration's final stage, mm and px.
fn in_sample(c: &Calibration) -> (f64, f64) {
    let t = c.touch_error_stage2.unwrap_or(c.touch_error_stage1);
    (t.mm, t.px)
}

/// One sentence: which figure to trust and why.
pub fn advice(report: &QualityReport, calibration: &Calibration) -> String {
    let h = &report.hold_out;
    let held = h.stage2.unwrap_or(h.stage1);
    let (inside, _) = in_sample(calibration);
    let scheme = match h.scheme {
        Scheme::LeaveOneOut => "leave-one-out".to_owned(),
        Scheme::KFold { k, .. } => format!("{k}-fold"),
    };
    let mut s = format!(
        "Trust the held-out {:.3} mm ({:.2} px): it is what the {scheme} refits achieved on \
         landmarks they did not see, so it is what to expect on new points; the in-sample \
         {inside:.3} mm is measured on the landmarks the fit was made on and flatters it",
        held.mm, held.px
    );
    if held.mm > 2.0 * inside.max(1e-6) {
        s.push_str(
            " (the gap is large: the fit leans on individual landmarks; record more of them or redo the worst)",
        );
    }
    s.push('.');
    s
}

/// Assesses the fit and keeps the report beside the calibration (files
/// first, then the log line). Blocking: call it from a blocking thread.
///
/// # Errors
/// The held-out refits failed (409, in words) or a file could not be written.
pub(super) fn assess_and_keep(
    session: &Mutex<Session>,
    job: &Assessment<'_>,
) -> Result<QualityView, ApiError> {
    let options = Options {
        restarts: job.restarts,
        ..Options::default()
    };
    let report = quality::assess_fitted(
        job.problem,
        job.intrinsics,
        &job.calibration.settings,
        job.calibration,
        job.fit_seconds,
        &options,
    )
    .map_err(|e| ApiError::conflict(format!("no quality report: {e}")))?;
    let n = job.calibration_n;
    let json = serde_json::to_vec_pretty(&report).expect("a quality report serialises");
    let svg = report.map.as_ref().map(|m| {
        m.to_svg(&format!(
            "session {}, calibration {n}: predicted touching error (stage 1)",
            job.session_id
        ))
    });
    let mut session = lock(session);
    let file = session.save_file(&report_file(n), &json)?;
    let map_file = match &svg {
        Some(svg) => Some(session.save_file(&map_file(n), svg.as_bytes())?),
        None => None,
    };
    let record = QualityRecord {
        calibration_n: n,
        file,
        map_file,
        held_out_stage1_mm: report.hold_out.stage1.mm,
        held_out_stage2_mm: report.hold_out.stage2.map(|m| m.mm),
        problems: report.problems().count(),
    };
    let record = match session.append(Entry::Quality(record))? {
        Entry::Quality(q) => q.clone(),
        _ => unreachable!("append returns what was appended"),
    };
    let (in_sample_mm, in_sample_px) = in_sample(job.calibration);
    Ok(QualityView {
        record,
        in_sample_mm,
        in_sample_px,
        advice: advice(&report, job.calibration),
        report,
    })
}

impl Console {
    /// The quality report of calibration `n` (`None`: the latest calibration).
    ///
    /// # Errors
    /// No such session or calibration, or no report for it (none made, or
    /// the calibration was not fitted here).
    pub async fn quality(&self, session: &str, n: Option<u32>) -> Result<QualityView, ApiError> {
        let (rec, calibration) = self.calibration(session, n).await?;
        let s = self.session(session)?;
        blocking(move || {
            let session = lock(&s);
            let q = session
                .qualities()
                .filter(|q| q.calibration_n == rec.n)
                .last()
                .cloned()
                .ok_or_else(|| {
                    ApiError::not_found(format!(
                        "calibration {} has no quality report (only fits made in the calibrate step get one)",
                        rec.n
                    ))
                })?;
            let bytes = session.read_file(&q.file)?;
            let report: QualityReport = serde_json::from_slice(&bytes)
                .map_err(|e| ApiError::internal(format!("{}: {e}", q.file)))?;
            let (in_sample_mm, in_sample_px) = in_sample(&calibration);
            Ok(QualityView {
                advice: advice(&report, &calibration),
                record: q,
                in_sample_mm,
                in_sample_px,
                report,
            })
        })
        .await
    }

    /// Calibration `n`'s predicted touching-error map (SVG).
    ///
    /// # Errors
    /// As [`Console::quality`], or the report has no map.
    pub async fn quality_map(&self, session: &str, n: Option<u32>) -> Result<String, ApiError> {
        let view = self.quality(session, n).await?;
        let file = view
            .record
            .map_file
            .ok_or_else(|| ApiError::not_found("this quality report has no touching-error map"))?;
        let s = self.session(session)?;
        blocking(move || {
            let bytes = lock(&s).read_file(&file)?;
            String::from_utf8(bytes).map_err(|e| ApiError::internal(format!("{file}: {e}")))
        })
        .await
    }
}
