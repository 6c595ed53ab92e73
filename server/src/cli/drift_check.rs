//! `tabletcal drift-check`: plans the autonomous touches of a drift check, or
//! evaluates recorded ones (with a fresh image) and says whether the
//! calibration still holds and which part moved.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use super::EXIT_BAD_INPUT;
use crate::usage::drift::{self, DriftThresholds};
use crate::usage::load_observations;

/// Exit status when the check finds drift.
pub(super) const EXIT_DRIFT: u8 = 3;

/// Arguments of `tabletcal drift-check`.
///
/// Without --observations: prints the planned touches (landmark, yaw, hand
/// x, y). With it: evaluates the touches and the fresh image (same JSON as
/// `recalibrate-pen`, plus "image": [{"id", "u", "v", "depth"}, …] taken from
/// the capture pose). Exit status 0 when the calibration holds, 3 when
/// something moved, 2 for bad input.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The calibration (or its transforms export).
    pub calibration: PathBuf,
    /// Recorded touches and image to evaluate.
    #[arg(long)]
    pub observations: Option<PathBuf>,
    /// Number of touches to plan (2 or 3).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(2..=3))]
    pub touches: u8,
    /// Tablet shift limit, mm.
    #[arg(long, default_value_t = DriftThresholds::default().tablet_mm)]
    pub tablet_mm: f64,
    /// Tool change limit, mm.
    #[arg(long, default_value_t = DriftThresholds::default().tool_mm)]
    pub tool_mm: f64,
    /// Camera tilt or roll limit, degrees.
    #[arg(long, default_value_t = DriftThresholds::default().camera_deg)]
    pub camera_deg: f64,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let map = match super::load_calibration("drift-check", &args.calibration) {
        Ok(m) => m,
        Err(code) => return Ok(code),
    };
    let Some(path) = &args.observations else {
        let plan = drift::plan(&map, args.touches as usize);
        if args.json {
            serde_json::to_writer_pretty(&mut *out, &plan)?;
            writeln!(out)?;
        } else {
            writeln!(
                out,
                "touch these landmarks, record the hand pose and the tablet's Δ:"
            )?;
            for p in plan {
                writeln!(
                    out,
                    "  landmark {:3}  yaw {:6.1}°  hand X {:9.3}  Y {:9.3}",
                    p.id, p.yaw_deg, p.hand_xy[0], p.hand_xy[1]
                )?;
            }
        }
        return Ok(ExitCode::SUCCESS);
    };
    let obs = match load_observations(path) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("tabletcal drift-check: {}: {e}", path.display());
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    let th = DriftThresholds {
        tablet_mm: args.tablet_mm,
        tool_mm: args.tool_mm,
        camera_deg: args.camera_deg,
    };
    let report = match drift::check(&map, &obs.touches, &obs.image, &th) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("tabletcal drift-check: {e}");
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    if args.json {
        serde_json::to_writer_pretty(&mut *out, &report)?;
        writeln!(out)?;
    } else {
        for line in &report.verdict {
            writeln!(out, "{line}")?;
        }
    }
    Ok(if report.holds {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_DRIFT)
    })
}
