//! `tabletcal sim-capture`: saves what the simulated camera sees at the
//! capture pose as a capture folder (the daemon's format), for trying
//! `tabletcal detect` and for making test fixtures.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::sim::camera::{SimCameraConfig, render};
use crate::sim::cell::Cell;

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
        ..base
    };
    let frame = render(&cell, &config, args.seed);
    frame.save(&args.out_dir)?;
    writeln!(
        out,
        "wrote the simulated capture frame to {}",
        args.out_dir.display()
    )?;
    Ok(ExitCode::SUCCESS)
}
