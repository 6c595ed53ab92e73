//! `tabletcal camera-check`: one capture from the camera, the landmark
//! detection drawn over it, and a verdict in words (landmarks found n of N,
//! contrast, clipped highlights, where depth is missing) before the operator
//! starts. The capture and its overlay are saved, so the picture can be looked
//! at and the capture re-run with `tabletcal detect`.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::camera_args::CameraArgs;
use crate::camera::check;
use crate::camera::file::OVERLAY_FILE;
use crate::vision::{self, DetectorConfig};

/// Exit status when the capture worked but the set-up is not ready.
pub(super) const EXIT_NOT_READY: u8 = 1;

/// Arguments of `tabletcal camera-check`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The camera (`--camera` is required here) and its settings.
    #[command(flatten)]
    pub camera: CameraArgs,
    /// The layout the tablet page draws, as JSON (`{"landmarks": [{"id", "x",
    /// "y"}, …]}`, CSS px); default: the paper's 3×3 grid, which `tabletcal
    /// serve` shows on the tablet page with its default flags.
    #[arg(long, value_name = "FILE")]
    pub layout: Option<PathBuf>,
    /// How the page's x axis appears in the image, degrees towards +v (0, 90,
    /// 180 or 270), as for `tabletcal detect`.
    #[arg(long, default_value = "0", value_parser = ["0", "90", "180", "270"])]
    pub orientation: String,
    /// Where to save the capture (colour.png, depth.png, camera.json) and
    /// overlay.png.
    #[arg(long, value_name = "DIR", default_value = "camera-check")]
    pub out: PathBuf,
    /// Print the check as JSON instead of sentences.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let spec = match args.camera.spec() {
        Ok(Some(spec)) => spec,
        Ok(None) => {
            eprintln!(
                "tabletcal camera-check: give the camera, e.g. --camera realsense (see --help)"
            );
            return Ok(ExitCode::from(super::EXIT_BAD_INPUT));
        }
        Err(e) => {
            eprintln!("tabletcal camera-check: {e:#}");
            return Ok(ExitCode::from(super::EXIT_BAD_INPUT));
        }
    };
    let layout = match super::detect::load_layout(args.layout.as_deref())? {
        Ok(layout) => layout,
        Err(code) => return Ok(code),
    };
    let work = std::env::temp_dir().join(format!("tabletcal-camera-check-{}", std::process::id()));
    let opened = crate::camera::source::open(&spec, &work);
    let (mut source, problem) = match opened {
        Ok(opened) => opened,
        Err(e) => {
            eprintln!("tabletcal camera-check: {e}");
            return Ok(ExitCode::from(super::EXIT_BAD_INPUT));
        }
    };
    if let Some(problem) = problem {
        eprintln!("tabletcal camera-check: {problem}");
        return Ok(ExitCode::FAILURE);
    }
    if !args.json {
        writeln!(out, "camera: {}", source.describe())?;
    }
    let frame = match source.capture() {
        Ok(frame) => frame,
        Err(e) => {
            eprintln!("tabletcal camera-check: the capture failed: {e}");
            let _ = std::fs::remove_dir_all(&work);
            return Ok(ExitCode::FAILURE);
        }
    };
    let _ = std::fs::remove_dir_all(&work);
    let config = DetectorConfig {
        orientation: super::detect::orientation(&args.orientation),
        ..DetectorConfig::default()
    };
    let analysis = vision::analyse(&frame, &layout, &config);
    crate::camera::file::save(&frame, &args.out)
        .with_context(|| format!("saving the capture in {}", args.out.display()))?;
    let overlay_path = args.out.join(OVERLAY_FILE);
    vision::overlay::overlay(&frame.colour, &analysis)
        .save_with_format(&overlay_path, image::ImageFormat::Png)
        .with_context(|| format!("writing {}", overlay_path.display()))?;
    let result = check::check(&frame, &analysis, layout.len());
    if args.json {
        serde_json::to_writer_pretty(&mut *out, &result)?;
        writeln!(out)?;
    } else {
        let k = frame.intrinsics;
        writeln!(
            out,
            "frame: {}×{}, fx {:.1} fy {:.1} cx {:.1} cy {:.1} px, depth unit {:.4} mm",
            k.width, k.height, k.fx, k.fy, k.cx, k.cy, frame.depth_scale_mm
        )?;
        for line in result.lines() {
            writeln!(out, "{line}")?;
        }
        writeln!(
            out,
            "saved: {} (the detection drawn: {})",
            args.out.display(),
            overlay_path.display()
        )?;
    }
    Ok(if result.ready {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_NOT_READY)
    })
}
