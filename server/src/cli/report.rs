//! `tabletcal report`: the calibration report to keep, one self-contained
//! HTML file ([`crate::report`]) from a calibration file and, when there is
//! one, its quality report (`--quality`, else `quality-NNN.json` beside a
//! session's `calibration-NNN.json`).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use super::EXIT_BAD_INPUT;
use crate::calibration::Calibration;
use crate::calibration::quality::QualityReport;
use crate::console::quality::warnings_of;
use crate::report::{ReportInput, render};

/// Arguments of `tabletcal report`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The calibration file (`calibration.json` from the console, or a
    /// session's `calibration-NNN.json`).
    pub calibration: PathBuf,
    /// Its quality report (`quality-NNN.json`); default: the one beside a
    /// session's `calibration-NNN.json`, if any. Without one the report has
    /// no held-out figures.
    #[arg(long)]
    pub quality: Option<PathBuf>,
    /// Where to write the HTML (default: standard output).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `quality-NNN.json` beside `calibration-NNN.json`, when it exists.
fn quality_beside(calibration: &Path) -> Option<PathBuf> {
    let name = calibration.file_name()?.to_str()?;
    let n = name.strip_prefix("calibration-")?.strip_suffix(".json")?;
    let q = calibration.with_file_name(format!("quality-{n}.json"));
    q.is_file().then_some(q)
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, String> {
    let text = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_slice(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// Runs `tabletcal report`.
///
/// # Errors
/// The output cannot be written.
pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let bad = |e: String| {
        eprintln!("tabletcal report: {e}");
        Ok(ExitCode::from(EXIT_BAD_INPUT))
    };
    let calibration: Calibration = match read_json(&args.calibration) {
        Ok(c) => c,
        Err(e) => return bad(e),
    };
    let quality_file = args
        .quality
        .clone()
        .or_else(|| quality_beside(&args.calibration));
    let quality: Option<QualityReport> = match &quality_file {
        Some(f) => match read_json(f) {
            Ok(q) => Some(q),
            Err(e) => return bad(e),
        },
        None => None,
    };
    let warnings = quality
        .as_ref()
        .map(|q| warnings_of(q, &calibration))
        .unwrap_or_default();
    let title = args.calibration.display().to_string();
    let html = render(&ReportInput {
        title: &title,
        calibration: &calibration,
        quality: quality.as_ref(),
        fit_warnings: &warnings,
        checks: None,
    });
    match &args.out {
        Some(path) => {
            std::fs::write(path, html).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            writeln!(
                out,
                "wrote {}{}",
                path.display(),
                match &quality_file {
                    Some(q) => format!(" (quality report {})", q.display()),
                    None => " (no quality report: no held-out figures)".to_owned(),
                }
            )?;
        }
        None => out.write_all(html.as_bytes())?,
    }
    Ok(ExitCode::SUCCESS)
}
