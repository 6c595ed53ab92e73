//! The calibrate step's quality report: after a fit, the held-out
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

use super::{Console, ConsoleError, blocking, lock};
use crate::calibration::Calibration;
use crate::calibration::Problem;
use crate::calibration::quality::holdout::Scheme;
use crate::calibration::quality::{self, Options, QualityReport, StopWhen};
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
    /// The figure to trust: the expected touching error over the area
    /// (held-out), mm, of the final stage (stages 1 + 2 when stage 2 ran),
    /// over the landmarks' hull (the area the target endpoint accepts).
    pub expected_mm: f64,
    /// The same in CSS px.
    pub expected_px: f64,
    /// Which figure to trust, in one sentence.
    pub advice: String,
    /// Why this fit should not be trusted as it is, one sentence each
    /// (empty: nothing against it); see [`fit_warnings`].
    pub fit_warnings: Vec<String>,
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
    /// Ends the refits early (the daemon shutting down).
    pub stop: StopWhen,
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

/// The figure to trust, mm and px: the expected touching error over the
/// landmarks' hull of the final stage.
fn expected(report: &QualityReport) -> (f64, f64) {
    let h = &report.expected.hull;
    let e = h.stage2.unwrap_or(h.stage1);
    (e.mm, e.px)
}

/// Above this expected touching error over the area (held-out), mm, a fit
/// is called poor: twice the paper's worst reported touching error (about
/// 1 mm), well above what a noise-free or paper-noise simulated cell gives.
pub const POOR_EXPECTED_MM: f64 = 2.0;

/// Gaps smaller than this, mm, are not worth a warning: a touch does not
/// feel them (a noise-free cell's in-sample error is near zero, so any
/// held-out error is "many times" it).
pub const NEGLIGIBLE_MM: f64 = 0.25;

/// Why a fit should not be trusted as it is, one sentence each: the
/// expected touching error over the area (held-out) `expected_mm` is large,
/// far above the in-sample one (by more than [`NEGLIGIBLE_MM`]), or stage 2
/// makes it worse by more than 10 % and 0.05 mm (`stage1_mm` → `stage2_mm`,
/// both expected over the area). Pure.
pub fn fit_warnings(
    expected_mm: f64,
    in_sample_mm: f64,
    stage1_mm: f64,
    stage2_mm: Option<f64>,
) -> Vec<String> {
    let mut out = Vec::new();
    if expected_mm > POOR_EXPECTED_MM {
        out.push(format!(
            "the expected touching error over the area (held-out) is {expected_mm:.2} mm, above \
             {POOR_EXPECTED_MM:.1} mm: redo the worst touches (see the held-out error per \
             landmark) and calibrate again"
        ));
    }
    if expected_mm > 2.0 * in_sample_mm && expected_mm - in_sample_mm > NEGLIGIBLE_MM {
        out.push(format!(
            "the expected touching error over the area (held-out), {expected_mm:.2} mm, is more \
             than twice the in-sample {in_sample_mm:.2} mm: the fit leans on individual \
             landmarks; record more of them or redo the worst"
        ));
    }
    if let Some(s2) = stage2_mm
        && s2 - stage1_mm > (0.1 * stage1_mm).max(0.05)
    {
        out.push(format!(
            "stage 2 makes the expected touching error over the area (held-out) worse \
             ({stage1_mm:.2} → {s2:.2} mm): calibrate without stage 2, or run the check with \
             the stage 1 targets"
        ));
    }
    out
}

/// [`fit_warnings`] of a report and its calibration.
pub fn warnings_of(report: &QualityReport, calibration: &Calibration) -> Vec<String> {
    let h = &report.expected.hull;
    fit_warnings(
        expected(report).0,
        in_sample(calibration).0,
        h.stage1.mm,
        h.stage2.map(|m| m.mm),
    )
}

/// One sentence: which figure to trust and why.
pub fn advice(report: &QualityReport, calibration: &Calibration) -> String {
    let h = &report.hold_out;
    let (mm, px) = expected(report);
    let (inside, _) = in_sample(calibration);
    let scheme = match h.scheme {
        Scheme::LeaveOneOut => "leave-one-out".to_owned(),
        Scheme::KFold { k, .. } => format!("{k}-fold"),
    };
    format!(
        "Trust the held-out figure, the expected touching error over the area: {mm:.3} mm \
         ({px:.2} px). It comes from what the {scheme} refits achieved on landmarks they did \
         not see (rescaled for where those landmarks lie), so it is what to expect on new \
         points; the in-sample {inside:.3} mm is measured on the landmarks the fit was made \
         on and flatters it."
    )
}

impl QualityView {
    /// The view of `report` (kept as `record`) for `calibration`.
    fn new(record: QualityRecord, report: QualityReport, calibration: &Calibration) -> Self {
        let (in_sample_mm, in_sample_px) = in_sample(calibration);
        let (expected_mm, expected_px) = expected(&report);
        QualityView {
            record,
            in_sample_mm,
            in_sample_px,
            expected_mm,
            expected_px,
            advice: advice(&report, calibration),
            fit_warnings: warnings_of(&report, calibration),
            report,
        }
    }
}

/// Assesses the fit and keeps the report beside the calibration (files
/// first, then the log line). Blocking: call it from a blocking thread.
///
/// # Errors
/// The held-out refits failed (409, in words) or a file could not be written.
pub(super) fn assess_and_keep(
    session: &Mutex<Session>,
    job: &Assessment<'_>,
) -> Result<QualityView, ConsoleError> {
    let options = Options {
        restarts: job.restarts,
        stop: job.stop.clone(),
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
    .map_err(|e| {
        if job.stop.now() {
            ConsoleError::conflict(
                "no quality report: the daemon is shutting down (the calibration is kept; \
                 `tabletcal quality` on the session's export makes the report)",
            )
        } else {
            ConsoleError::conflict(format!("no quality report: {e}"))
        }
    })?;
    let n = job.calibration_n;
    let json = serde_json::to_vec_pretty(&report).expect("a quality report serialises");
    let svg = report.map.as_ref().map(|m| {
        crate::plots::error_map::svg(
            m,
            &format!(
                "session {}, calibration {n}: predicted touching error (stage 1)",
                job.session_id
            ),
        )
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
    Ok(QualityView::new(record, report, job.calibration))
}

impl Console {
    /// The quality report of calibration `n` (`None`: the latest calibration).
    ///
    /// # Errors
    /// No such session or calibration, or no report for it (none made, or
    /// the calibration was not fitted here).
    pub async fn quality(
        &self,
        session: &str,
        n: Option<u32>,
    ) -> Result<QualityView, ConsoleError> {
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
                    ConsoleError::not_found(format!(
                        "calibration {} has no quality report (only fits made in the calibrate step get one)",
                        rec.n
                    ))
                })?;
            let bytes = session.read_file(&q.file)?;
            let report: QualityReport = serde_json::from_slice(&bytes)
                .map_err(|e| ConsoleError::internal(format!("{}: {e}", q.file)))?;
            Ok(QualityView::new(q, report, &calibration))
        })
        .await
    }

    /// Calibration `n`'s predicted touching-error map (SVG).
    ///
    /// # Errors
    /// As [`Console::quality`], or the report has no map.
    pub async fn quality_map(&self, session: &str, n: Option<u32>) -> Result<String, ConsoleError> {
        let view = self.quality(session, n).await?;
        let file = view.record.map_file.ok_or_else(|| {
            ConsoleError::not_found("this quality report has no touching-error map")
        })?;
        let s = self.session(session)?;
        blocking(move || {
            let bytes = lock(&s).read_file(&file)?;
            String::from_utf8(bytes).map_err(|e| ConsoleError::internal(format!("{file}: {e}")))
        })
        .await
    }
}

#[cfg(test)]
mod tests {
    use super::fit_warnings;

    #[test]
    fn a_good_fit_has_no_warnings() {
        assert!(fit_warnings(0.4, 0.3, 0.45, Some(0.4)).is_empty());
        assert!(fit_warnings(0.4, 0.3, 0.4, None).is_empty());
        // A noise-free cell: tiny errors, however their ratio.
        assert!(fit_warnings(0.05, 0.01, 0.04, Some(0.05)).is_empty());
    }

    #[test]
    fn a_large_expected_error_is_a_warning() {
        let w = fit_warnings(2.5, 2.0, 2.5, None);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("2.50 mm, above 2.0 mm"), "{w:?}");
    }

    #[test]
    fn a_large_gap_to_the_in_sample_error_is_a_warning() {
        let w = fit_warnings(0.9, 0.3, 0.9, None);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].contains("more than twice the in-sample 0.30 mm"),
            "{w:?}"
        );
    }

    #[test]
    fn a_stage_2_that_worsens_the_error_is_a_warning() {
        let w = fit_warnings(0.7, 0.5, 0.5, Some(0.7));
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].starts_with("stage 2 makes"), "{w:?}");
        assert!(w[0].contains("0.50 → 0.70 mm"), "{w:?}");
    }
}
