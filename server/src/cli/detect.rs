//! `tabletcal detect`: runs landmark detection on a saved capture folder, so
//! any capture can be re-checked offline; writes the overlay beside it. A
//! folder with a coded capture's pages is detected on its difference images
//! (as the daemon did), any other from its single frame.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use protocol::layout::Layout;

use crate::camera;
use crate::camera::file::OVERLAY_FILE;
use crate::camera::pages::load_pages;
use crate::vision::{self, DetectorConfig, Orientation};

/// Arguments of `tabletcal detect`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The capture folder (colour.png, depth.png, camera.json, and a coded
    /// capture's pages.json with its page images).
    pub capture: PathBuf,
    /// The layout the page drew, as JSON (`{"landmarks": [{"id", "x", "y"}, …]}`,
    /// CSS px); default: the paper's 3×3 snake grid.
    #[arg(long)]
    pub layout: Option<PathBuf>,
    /// How the page's x axis appears in the image, degrees towards +v: 0 when
    /// page x runs along +u (the paper's camera), 90, 180 or 270 for a camera
    /// mounted a quarter turn round.
    #[arg(long, default_value = "0", value_parser = ["0", "90", "180", "270"])]
    pub orientation: String,
    /// Write the detection drawn on the colour image to this file
    /// (default: overlay.png in the capture folder).
    #[arg(long)]
    pub overlay: Option<PathBuf>,
    /// Do not write an overlay.
    #[arg(long, conflicts_with = "overlay")]
    pub no_overlay: bool,
    /// Print the observations as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The layout in `path` (default: the paper's 3×3 grid); a file that is not a
/// layout is reported and gives the bad-input exit status.
pub(super) fn load_layout(
    path: Option<&std::path::Path>,
) -> anyhow::Result<Result<Layout, ExitCode>> {
    let Some(path) = path else {
        return Ok(Ok(Layout::paper()));
    };
    let text = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(match serde_json::from_slice(&text) {
        Ok(layout) => Ok(layout),
        Err(e) => {
            eprintln!("tabletcal: {}: {e}", path.display());
            Err(ExitCode::from(super::EXIT_BAD_INPUT))
        }
    })
}

/// The `--orientation` value (0, 90, 180, 270; clap checks it).
pub(super) fn orientation(degrees: &str) -> Orientation {
    match degrees {
        "90" => Orientation::Deg90,
        "180" => Orientation::Deg180,
        "270" => Orientation::Deg270,
        _ => Orientation::Deg0,
    }
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let frame = match camera::file::load(&args.capture) {
        Ok(frame) => frame,
        Err(e) => {
            eprintln!("tabletcal: {e}");
            return Ok(ExitCode::from(super::EXIT_BAD_INPUT));
        }
    };
    let pages = match load_pages(&args.capture) {
        Ok(pages) => pages,
        Err(e) => {
            eprintln!("tabletcal: {e}");
            return Ok(ExitCode::from(super::EXIT_BAD_INPUT));
        }
    };
    let layout = match load_layout(args.layout.as_deref())? {
        Ok(layout) => layout,
        Err(code) => return Ok(code),
    };
    let orientation = orientation(&args.orientation);
    let config = DetectorConfig {
        orientation,
        ..DetectorConfig::default()
    };
    let analysis = match &pages {
        Some(pages) => vision::analyse_pages(pages, &layout, &config),
        None => vision::analyse(&frame, &layout, &config),
    };
    if !args.no_overlay {
        let path = args
            .overlay
            .clone()
            .unwrap_or_else(|| args.capture.join(OVERLAY_FILE));
        vision::overlay::overlay(&frame.colour, &analysis)
            .save_with_format(&path, image::ImageFormat::Png)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    match analysis.detection() {
        Ok(detection) => {
            if args.json {
                serde_json::to_writer_pretty(&mut *out, &detection.landmarks)?;
                writeln!(out)?;
            } else {
                writeln!(
                    out,
                    "{:>8} {:>9} {:>9} {:>9} {:>7} {:>8} {:>9}",
                    "landmark", "u px", "v px", "depth mm", "area", "contrast", "spread mm"
                )?;
                for l in &detection.landmarks {
                    writeln!(
                        out,
                        "{:>8} {:>9.3} {:>9.3} {:>9.2} {:>7} {:>8.3} {:>9.2}",
                        l.id,
                        l.u,
                        l.v,
                        l.depth_mm,
                        l.quality.area_px,
                        l.quality.contrast,
                        l.quality.depth_spread_mm
                    )?;
                }
                let how = match detection.method {
                    vision::Method::Coded => "coded capture, on its difference images",
                    vision::Method::SingleFrame => "single frame",
                };
                writeln!(
                    out,
                    "grid fit residual {:.3} px; {} other dark blob(s); {how}",
                    detection.fit_residual_px,
                    detection.unassigned.len()
                )?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            eprintln!("tabletcal: detection failed: {e}");
            Ok(ExitCode::from(super::EXIT_BAD_INPUT))
        }
    }
}
