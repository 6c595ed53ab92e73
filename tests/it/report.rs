//! The calibration report to keep, from a simulated calibration: the
//! console's `report.html` and `tabletcal report` on the session's
//! calibration file are one self-contained HTML file each (inline CSS and
//! SVG, no script, no address outside the file) with the setup, every
//! parameter with its unit and standard error, the expected touching error
//! over the area (held-out: mean, 95th percentile, largest, per landmark),
//! the check run on it and the warnings.

use clap::Parser;
use serde_json::Value;

use crate::console::{Rig, ready_for_check};
use crate::console_flow::screenshot_dir;

/// What makes a file not self-contained: anything it would fetch.
fn assert_self_contained(html: &str) {
    let rest = html
        .replace("http://www.w3.org/2000/svg", "")
        .replace("http://www.w3.org/1999/xlink", "")
        // An SVG's marker, in the same file.
        .replace("url(#", "");
    for bad in [
        "http:", "https:", "<script", "<link", " src=", "url(", "@import", "<img",
    ] {
        assert!(!rest.contains(bad), "the report contains {bad:?}");
    }
    assert!(html.starts_with("<!doctype html>"));
    assert!(html.contains("<style>"));
    assert!(
        html.matches("<svg").count() >= 4,
        "three plots and the error map"
    );
}

/// Every parameter of `stage` (the calibration's JSON) in the report's
/// table: name, value, unit and a standard error.
fn assert_parameters(html: &str, stage: &Value) {
    let ps = stage["parameters"].as_array().unwrap();
    assert!(!ps.is_empty());
    for p in ps {
        let row = format!(
            "<tr><td>{}</td><td>{:.4}</td><td>{}</td><td>± ",
            p["name"].as_str().unwrap(),
            p["value"].as_f64().unwrap(),
            p["unit"].as_str().unwrap()
        );
        assert!(html.contains(&row), "no row {row} in the report");
    }
}

/// The rows of the table with id `id`.
fn rows(html: &str, id: &str) -> usize {
    let start = html
        .find(&format!("id=\"{id}\""))
        .unwrap_or_else(|| panic!("no table {id}"));
    let table = &html[start..start + html[start..].find("</table>").unwrap()];
    table.matches("<tr><td>").count()
}

#[tokio::test]
async fn the_report_of_a_simulated_calibration_holds_what_to_keep_and_nothing_external() {
    let rig = Rig::start(None).await;
    let (id, mut console) = ready_for_check(&rig).await;
    rig.check(&id, None, &mut console).await;
    let (s, cal) = rig
        .get(&format!("/api/sessions/{id}/calibrations/latest"))
        .await;
    assert_eq!(s, 200, "{cal}");
    let (s, q) = rig
        .get(&format!("/api/sessions/{id}/calibrations/latest/quality"))
        .await;
    assert_eq!(s, 200, "{q}");
    let (s, html) = rig
        .get_text(&format!(
            "/api/sessions/{id}/calibrations/latest/report.html"
        ))
        .await;
    assert_eq!(s, 200, "{html}");
    assert_self_contained(&html);
    let c = &cal["calibration"];
    assert_parameters(&html, &c["stage1"]);
    assert_parameters(&html, &c["stage2"]);
    // The figure to trust is the console's, with its spread.
    let figure = format!(
        "Expected touching error over the area (held-out), stages 1 + 2: <b>{:.3} mm</b> mean",
        q["expected_mm"].as_f64().unwrap()
    );
    assert!(html.contains(&figure), "no {figure}");
    assert!(html.contains("95th percentile") && html.contains("largest"));
    assert_eq!(rows(&html, "per-landmark"), rig.cell.layout.len());
    assert!(html.contains("In-sample touching error (on the fit's own landmarks"));
    assert!(html.contains("Check 1: measured touching error"));
    assert!(
        html.contains("id=\"no-warnings\""),
        "a noise-free fit is not poor"
    );
    assert!(html.contains("<td>model</td><td>htm</td>"));

    // The same from the session's calibration file, by the command line: its
    // quality report is found beside it.
    let file = rig.data_dir.join(&id).join("calibration-001.json");
    // Kept in the test output folder beside the screenshots, to look at.
    let out = screenshot_dir().join("report-simulated.html");
    let cli = tabletcal::cli::Cli::try_parse_from([
        "tabletcal".as_ref(),
        "report".as_ref(),
        file.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
    .unwrap();
    let mut said = Vec::new();
    assert_eq!(
        tabletcal::cli::run(cli, &mut said),
        std::process::ExitCode::SUCCESS
    );
    let said = String::from_utf8(said).unwrap();
    assert!(said.contains("quality-001.json"), "{said}");
    let from_file = std::fs::read_to_string(&out).unwrap();
    assert_self_contained(&from_file);
    assert_parameters(&from_file, &c["stage1"]);
    assert!(from_file.contains(&figure), "no {figure}");
    // A file alone does not say which checks ran on it: it says so.
    assert!(from_file.contains("id=\"no-checks\">Not known here"));
}
