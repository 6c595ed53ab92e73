//! `tabletcal recalibrate-pen`: after a tool change, fit only the new pen's
//! offset from a few touches, keeping the camera, tablet and stage 2 of an
//! earlier calibration; writes the result as a transforms file.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::EXIT_BAD_INPUT;
use crate::usage::export::TransformsFile;
use crate::usage::load_observations;
use crate::usage::refit_pen;

/// Arguments of `tabletcal recalibrate-pen`.
///
/// TOUCHES is JSON: {"touches": [{"target": {"landmark": ID} or {"page":
/// {"x": X, "y": Y}}, "hand": {"x", "y", "z", "rx", "ry", "rz"} (the pose the
/// controller reported at contact), "delta_css": [DX, DY] (touch − target as
/// the tablet reported it)}, …]}. Give at least 2 touches whose yaws differ by
/// 30° or more; on the simulated paper cell 3 touches at 90°, 0°, −90° reach
/// 0.29 mm mean touching error against 0.27 mm for a full re-calibration, 4 or
/// more 0.24–0.25 mm, 2 touches 0.33 mm.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The earlier calibration (or its transforms export).
    pub calibration: PathBuf,
    /// The touches with the new tool.
    pub touches: PathBuf,
    /// Where to write the updated calibration (a transforms file).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Print the fit as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let map = match super::load_calibration("recalibrate-pen", &args.calibration) {
        Ok(m) => m,
        Err(code) => return Ok(code),
    };
    let obs = match load_observations(&args.touches) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("tabletcal recalibrate-pen: {}: {e}", args.touches.display());
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    let (fit, new_map) = match refit_pen(&map, &obs.touches) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("tabletcal recalibrate-pen: {e}");
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    let text = TransformsFile::from_map(&new_map, None, None).to_json() + "\n";
    std::fs::write(&args.out, text)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    if args.json {
        serde_json::to_writer_pretty(&mut *out, &fit)?;
        writeln!(out)?;
        return Ok(ExitCode::SUCCESS);
    }
    writeln!(
        out,
        "new pen tip in the hand frame: x {:.3} ± {:.3} mm, y {:.3} ± {:.3} mm (was {:.3}, {:.3})",
        fit.pen[0],
        fit.standard_error[0],
        fit.pen[1],
        fit.standard_error[1],
        fit.previous_pen[0],
        fit.previous_pen[1]
    )?;
    let per: Vec<String> = fit.residuals_mm.iter().map(|r| format!("{r:.2}")).collect();
    writeln!(
        out,
        "{} touches over {:.0}° of yaw; touching error with the new pen: mean {:.2} mm ({} mm)",
        fit.residuals_mm.len(),
        fit.yaw_spread_deg,
        fit.mean_mm,
        per.join(", ")
    )?;
    writeln!(out, "wrote {}", args.out.display())?;
    Ok(ExitCode::SUCCESS)
}
