//! The calibration report to keep: one self-contained HTML file (inline CSS,
//! inline SVG plots, no script, no link to anything) with the setup, the
//! parameters with their units and standard errors, the one figure to
//! trust (the expected touching error over the area, held-out: mean, 95th
//! percentile, largest, per landmark), the in-sample figures labelled as
//! such, the checks run on it and every warning. `tabletcal report` and the
//! console's report link both render it here. Pure: data in, a string out.

use std::fmt::Write;

use crate::calibration::Calibration;
use crate::calibration::quality::QualityReport;
use crate::calibration::quality::map::escape;
use crate::check::{CheckReport, TrialOutcome};
use crate::plots::residuals::{PlotKind, plot};

/// What a report is made of.
#[derive(Debug, Clone, Copy)]
pub struct ReportInput<'a> {
    /// What it is about, in words ("session 001, calibration 1").
    pub title: &'a str,
    /// The calibration.
    pub calibration: &'a Calibration,
    /// Its quality report, when one was made.
    pub quality: Option<&'a QualityReport>,
    /// Why the fit should not be trusted as it is (see
    /// [`crate::console::quality::fit_warnings`]).
    pub fit_warnings: &'a [String],
    /// The checks run on it (`None`: not known, as for a calibration file
    /// read on its own).
    pub checks: Option<&'a [CheckReport]>,
}

const CSS: &str = "body{font-family:system-ui,sans-serif;margin:2em auto;max-width:60em;color:#1d2630;padding:0 1em}\
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ccd}\
table{border-collapse:collapse;margin:0.5em 0}td,th{border-bottom:1px solid #ddd;padding:0.2em 0.6em;text-align:left;font-variant-numeric:tabular-nums}\
.figure{font-size:1.2em}.warn{border-left:4px solid #c0392b;background:#fdecea;color:#8e2418;padding:0.3em 0.8em}\
.ok{border-left:4px solid #27ae60;background:#eaf6ec;padding:0.3em 0.8em}.plots svg{max-width:100%;height:auto;margin:0.5em 0}\
.note{color:#555}";

/// The `p`-th percentile (0–100) of `v`, linear between order statistics.
pub fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let r = (p / 100.0) * (s.len() - 1) as f64;
    let (lo, hi) = (r.floor() as usize, r.ceil() as usize);
    s[lo] + (s[hi] - s[lo]) * (r - lo as f64)
}

/// The stage-1 standard errors by parameter name: the quality report's,
/// else the calibration's own covariance (its diagonal).
fn standard_errors(input: &ReportInput<'_>) -> Vec<Option<f64>> {
    let c = input.calibration;
    match input.quality {
        Some(q) => c
            .stage1
            .parameters
            .iter()
            .map(|p| {
                q.stage1_uncertainty
                    .parameters
                    .iter()
                    .find(|u| u.name == p.name)
                    .and_then(|u| u.se)
            })
            .collect(),
        None => (0..c.stage1.parameters.len())
            .map(|i| {
                let cov = c.covariance.as_ref()?;
                cov.stage1.get(i)?.get(i).map(|v| v.max(0.0).sqrt())
            })
            .collect(),
    }
}

fn se_text(se: Option<f64>) -> String {
    se.map_or_else(|| "–".to_owned(), |s| format!("± {s:.4}"))
}

fn setup(out: &mut String, c: &Calibration) {
    let k = &c.intrinsics;
    let _ = write!(
        out,
        "<h2>Setup</h2><table>\
         <tr><td>model</td><td>{}</td></tr>\
         <tr><td>stage 2 (affine corrections)</td><td>{}</td></tr>\
         <tr><td>DE seed</td><td>{}</td></tr>\
         <tr><td>landmarks fitted</td><td>{}</td></tr>\
         <tr><td>camera</td><td>{}×{} px, fx {:.2}, fy {:.2}, cx {:.2}, cy {:.2} px</td></tr>\
         <tr><td>capture hand position</td><td>x {:.3}, y {:.3} mm</td></tr>\
         <tr><td>tablet scale k</td><td>{:.5} mm per CSS px</td></tr></table>",
        escape(c.settings.model.kind.name()),
        if c.stage2.is_some() { "yes" } else { "no" },
        c.seed,
        c.stage1.residuals.len(),
        k.width,
        k.height,
        k.fx,
        k.fy,
        k.cx,
        k.cy,
        c.capture.xy[0],
        c.capture.xy[1],
        c.mm_per_css_px,
    );
}

fn warnings(out: &mut String, input: &ReportInput<'_>) {
    let mut all: Vec<String> = input.fit_warnings.to_vec();
    if let Some(q) = input.quality {
        all.extend(q.problems().map(|w| w.message.clone()));
    }
    out.push_str("<h2>Warnings</h2>");
    if all.is_empty() {
        out.push_str("<p class=\"ok\" id=\"no-warnings\">No warnings: the fit is not poor and the data pin every parameter down.</p>");
    } else {
        out.push_str("<ul class=\"warn\" id=\"warnings\">");
        for w in all {
            let _ = write!(out, "<li>{}</li>", escape(&w));
        }
        out.push_str("</ul>");
    }
}

fn touching_error(out: &mut String, input: &ReportInput<'_>) {
    let c = input.calibration;
    out.push_str("<h2>Touching error</h2>");
    match input.quality {
        Some(q) => {
            let x = &q.expected.hull;
            let stage2 = x.stage2.is_some();
            let per: Vec<(u32, f64)> = x
                .landmarks
                .iter()
                .map(|l| (l.id, l.stage2_mm.unwrap_or(l.stage1_mm)))
                .collect();
            let values: Vec<f64> = per.iter().map(|p| p.1).collect();
            let mean = x.stage2.unwrap_or(x.stage1);
            let _ = write!(
                out,
                "<p class=\"figure\" id=\"expected\">Expected touching error over the area (held-out), {}: \
                 <b>{:.3} mm</b> mean ({:.2} px), 95th percentile {:.3} mm, largest {:.3} mm.</p>\
                 <p class=\"note\">The {} refits' errors on the landmarks they did not see, rescaled for where \
                 those landmarks lie, over the landmarks' hull (the area the target endpoint accepts): what to \
                 expect on new points.</p>\
                 <table id=\"per-landmark\"><tr><th>landmark</th><th>expected touching error (held-out), mm</th></tr>",
                if stage2 { "stages 1 + 2" } else { "stage 1" },
                mean.mm,
                mean.px,
                percentile(&values, 95.0),
                values.iter().copied().fold(0.0, f64::max),
                q.hold_out.folds,
            );
            for (id, e) in per {
                let _ = write!(out, "<tr><td>{id}</td><td>{e:.3}</td></tr>");
            }
            out.push_str("</table>");
        }
        None => out.push_str(
            "<p class=\"warn\">No quality report: the expected touching error over the area (held-out) is \
             not known. Run <code>tabletcal quality</code> on the dataset, or calibrate in the console.</p>",
        ),
    }
    let t = c.touch_error_stage2.unwrap_or(c.touch_error_stage1);
    let _ = write!(
        out,
        "<p id=\"in-sample\">In-sample touching error (on the fit's own landmarks, which flatters it): \
         {:.3} mm ({:.2} px).</p>",
        t.mm, t.px
    );
}

fn parameters(out: &mut String, input: &ReportInput<'_>) {
    let c = input.calibration;
    let se = standard_errors(input);
    out.push_str(
        "<h2>Parameters</h2><table id=\"parameters\"><tr><th>stage 1</th><th>value</th><th>unit</th><th>1σ standard error</th></tr>",
    );
    for (p, s) in c.stage1.parameters.iter().zip(se) {
        parameter_row(out, &p.name, p.value, &p.unit, s);
    }
    out.push_str("</table>");
    if let Some(s2) = &c.stage2 {
        let u2 = input.quality.and_then(|q| q.stage2_uncertainty.as_ref());
        out.push_str(
            "<table id=\"parameters-stage2\"><tr><th>stage 2</th><th>value</th><th>unit</th><th>1σ standard error</th></tr>",
        );
        for p in &s2.parameters {
            let se = u2
                .and_then(|u| u.parameters.iter().find(|q| q.name == p.name))
                .and_then(|q| q.se);
            parameter_row(out, &p.name, p.value, &p.unit, se);
        }
        out.push_str("</table>");
    }
}

/// One row of a parameter table: name, value, unit and its standard error.
fn parameter_row(out: &mut String, name: &str, value: f64, unit: &str, se: Option<f64>) {
    let _ = write!(
        out,
        "<tr><td>{}</td><td>{value:.4}</td><td>{}</td><td>{}</td></tr>",
        escape(name),
        escape(unit),
        se_text(se)
    );
}

fn checks(out: &mut String, checks: Option<&[CheckReport]>) {
    out.push_str("<h2>Checks</h2>");
    let Some(checks) = checks else {
        out.push_str(
            "<p id=\"no-checks\">Not known here: a calibration file does not say which checks were run \
             on it (the console's report of a session's calibration lists them).</p>",
        );
        return;
    };
    if checks.is_empty() {
        out.push_str("<p id=\"no-checks\">No check was run on this calibration.</p>");
        return;
    }
    for r in checks {
        let mean = r
            .mean_mm
            .map_or_else(|| "–".to_owned(), |m| format!("{m:.3}"));
        let _ = write!(
            out,
            "<p class=\"check\">Check {}{}: measured touching error {mean} mm (mean over the landmarks).</p>\
             <table><tr><th>landmark</th><th>touched / trials</th><th>mean mm</th></tr>",
            r.check_no,
            if r.complete { "" } else { " (incomplete)" },
        );
        for l in &r.landmarks {
            let mm = l
                .mean_mm
                .map_or_else(|| "–".to_owned(), |m| format!("{m:.3}"));
            let _ = write!(
                out,
                "<tr><td>{}</td><td>{} / {}</td><td>{mm}</td></tr>",
                l.landmark_id, l.touched, l.trials
            );
        }
        out.push_str("</table>");
        let missed = r
            .trials
            .iter()
            .filter(|t| !matches!(t.outcome, TrialOutcome::Touched { .. }))
            .count();
        if missed > 0 {
            let _ = write!(
                out,
                "<p class=\"warn\">{missed} trial(s) did not touch.</p>"
            );
        }
    }
}

/// Drops an XML declaration, so that the SVG can sit inside the HTML.
fn inline_svg(svg: &str) -> &str {
    match svg.find("<svg") {
        Some(i) => &svg[i..],
        None => svg,
    }
}

fn plots(out: &mut String, input: &ReportInput<'_>) {
    out.push_str("<h2>Plots</h2><div class=\"plots\">");
    for kind in [
        PlotKind::CameraTablet,
        PlotKind::HandStage1,
        PlotKind::HandStage2,
    ] {
        out.push_str(inline_svg(&plot(input.calibration, kind)));
    }
    if let Some(map) = input.quality.and_then(|q| q.map.as_ref()) {
        out.push_str(inline_svg(&crate::plots::error_map::svg(
            map,
            "predicted touching error over the page (stage 1)",
        )));
    }
    out.push_str("</div>");
}

/// The report as one HTML document.
pub fn render(input: &ReportInput<'_>) -> String {
    let mut out = String::new();
    let title = escape(input.title);
    let _ = write!(
        out,
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>tabletcal report: {title}</title><style>{CSS}</style></head><body>\
         <h1>tabletcal calibration report</h1><p>{title}</p>"
    );
    touching_error(&mut out, input);
    warnings(&mut out, input);
    setup(&mut out, input.calibration);
    parameters(&mut out, input);
    checks(&mut out, input.checks);
    plots(&mut out, input);
    out.push_str("</body></html>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::percentile;

    #[test]
    fn percentiles_interpolate_between_order_statistics() {
        let v = [4.0, 1.0, 3.0, 2.0, 5.0];
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert_eq!(percentile(&v, 50.0), 3.0);
        assert_eq!(percentile(&v, 100.0), 5.0);
        assert!((percentile(&v, 95.0) - 4.8).abs() < 1e-12);
    }
}
