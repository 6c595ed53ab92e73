//! `tabletcal sim-cell`: shows the simulated cell's ground truth, so a newcomer
//! can see what the simulation will ask the calibration to recover.

use std::io::Write;
use std::process::ExitCode;

use crate::sim::cell::Cell;

/// Arguments of `tabletcal sim-cell`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let cell = Cell::paper();
    if args.json {
        serde_json::to_writer_pretty(&mut *out, &cell)?;
        writeln!(out)?;
        return Ok(ExitCode::SUCCESS);
    }
    let p = |d: &crate::geometry::DensoPose| {
        format!(
            "X {:9.3}  Y {:9.3}  Z {:9.3}  RX {:8.3}  RY {:8.3}  RZ {:8.3}",
            d.x, d.y, d.z, d.rx, d.ry, d.rz
        )
    };
    writeln!(out, "simulated cell (the paper's fitted six-DoF cell)")?;
    writeln!(out, "  capture pose     {}", p(&cell.capture_pose))?;
    writeln!(out, "  hand → camera    {}", p(&cell.hand_to_camera))?;
    writeln!(out, "  base → tablet    {}", p(&cell.base_to_tablet))?;
    let [px, py, pz] = cell.pen_tip;
    writeln!(out, "  pen tip in hand  x {px:.3}  y {py:.3}  z {pz:.3} mm")?;
    let k = cell.intrinsics;
    writeln!(
        out,
        "  camera           {}×{} px, fx {} fy {} cx {} cy {}",
        k.width, k.height, k.fx, k.fy, k.cx, k.cy
    )?;
    writeln!(
        out,
        "  screen           {} ppi, devicePixelRatio {} ({:.6} mm per CSS px)",
        cell.screen.ppi,
        cell.screen.device_pixel_ratio,
        cell.screen.mm_per_css_px()
    )?;
    writeln!(
        out,
        "  landmark   page x   page y        u        v   depth mm"
    )?;
    for l in &cell.layout.landmarks {
        match cell.image_of_page_point(l.x, l.y) {
            Some((u, v, z)) => writeln!(
                out,
                "  {:8} {:8.1} {:8.1} {:8.2} {:8.2} {:10.2}",
                l.id, l.x, l.y, u, v, z
            )?,
            None => writeln!(
                out,
                "  {:8} {:8.1} {:8.1}   behind the camera",
                l.id, l.x, l.y
            )?,
        }
    }
    Ok(ExitCode::SUCCESS)
}
