//! `tabletcal sim-capture`: saves what the simulated camera sees at the
//! capture pose as a capture folder (the daemon's format), for trying
//! `tabletcal detect` and for making test fixtures: one frame, or a coded
//! capture's pages (`--coded`).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::camera::pages::{pages_frame, save_pages};
use crate::sim::camera::{Emitter, Scene, SimCameraConfig, coded_pages, render};
use crate::sim::cell::Cell;
use crate::vision::Plan;

/// Arguments of `tabletcal sim-capture`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The folder to write colour.png, depth.png and camera.json into.
    pub out_dir: PathBuf,
    /// Seed of the sensor and depth noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Render without sensor noise, depth noise and dropouts.
    #[arg(long)]
    pub noiseless: bool,
    /// Side of each landmark's square, CSS px (the page draws 1).
    #[arg(long, default_value_t = 1.0)]
    pub landmark_size: f64,
    /// The camera's blur, Gaussian sigma in px.
    #[arg(long, default_value_t = 0.6)]
    pub blur: f64,
    /// With the D4xx infrared emitter on (its dots speckle the screen).
    #[arg(long)]
    pub emitter: bool,
    /// Write a coded capture (the blank page, every landmark, the coded
    /// groups, this many frames each) instead of one frame.
    #[arg(long, value_name = "FRAMES_PER_PAGE")]
    pub coded: Option<u32>,
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let cell = Cell::paper();
    let base = if args.noiseless {
        SimCameraConfig::noiseless()
    } else {
        SimCameraConfig::default()
    };
    let config = SimCameraConfig {
        landmark_size_css: args.landmark_size,
        blur_sigma_px: args.blur,
        emitter: args.emitter.then(Emitter::default),
        ..base
    };
    match args.coded {
        None => {
            let frame = render(&cell, &config, args.seed);
            crate::camera::file::save(&frame, &args.out_dir)?;
            writeln!(
                out,
                "wrote the simulated capture frame to {}",
                args.out_dir.display()
            )?;
        }
        Some(frames) => {
            let frames = frames.clamp(1, crate::vision::pages::MAX_FRAMES_PER_PAGE);
            let plan = Plan::for_layout(&cell.layout);
            let scene = Scene::new(&cell, &config, &[]);
            let pages = coded_pages(&scene, &plan, frames, args.seed);
            crate::camera::file::save(
                &pages_frame(&pages, std::time::SystemTime::UNIX_EPOCH),
                &args.out_dir,
            )?;
            save_pages(&args.out_dir, &pages)?;
            writeln!(
                out,
                "wrote a simulated coded capture ({} pages of {frames} frames) to {}",
                plan.pages.len(),
                args.out_dir.display()
            )?;
        }
    }
    Ok(ExitCode::SUCCESS)
}
