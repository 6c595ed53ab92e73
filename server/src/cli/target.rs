//! `tabletcal target`: the hand pose that puts the tool tip on an image point
//! (u, v) with depth, or on a camera-frame point, using a saved calibration.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use super::EXIT_BAD_INPUT;
use crate::calibration::HandOrientation;
use crate::usage::{Aim, Stages, TargetRequest};

/// Parses "A,B" or "A,B,C" into `N` finite numbers.
pub(super) fn numbers<const N: usize>(s: &str) -> Result<[f64; N], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(format!("expected {N} comma-separated numbers, got {s:?}"));
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = p
            .parse::<f64>()
            .map_err(|_| format!("{p:?} is not a number"))?;
        if !o.is_finite() {
            return Err(format!("{p:?} is not a finite number"));
        }
    }
    Ok(out)
}

/// Arguments of `tabletcal target`.
///
/// The image must have been taken at the calibration's capture pose; the
/// result is the hand (flange) pose in the base frame, mm and degrees. Points
/// outside the calibrated tablet area (the landmarks' hull, 1 mm tolerance)
/// are refused unless --allow-extrapolation is given.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The calibration: the file `tabletcal calibrate` wrote, or a
    /// `tabletcal export` transforms file.
    pub calibration: PathBuf,
    /// Image point "U,V" in px, in an image taken at the calibration's capture
    /// pose (with --depth). Points outside the calibrated tablet area are refused.
    #[arg(long, value_parser = numbers::<2>, requires = "depth", conflicts_with = "camera_point", allow_hyphen_values = true)]
    pub uv: Option<[f64; 2]>,
    /// Depth at (u, v) along the optical axis, mm.
    #[arg(long, requires = "uv", allow_hyphen_values = true)]
    pub depth: Option<f64>,
    /// A camera-frame point "X,Y,Z" in mm instead of --uv/--depth (optical
    /// frame at the capture pose: x right, y down, z forward).
    #[arg(long, value_parser = numbers::<3>, allow_hyphen_values = true)]
    pub camera_point: Option<[f64; 3]>,
    /// Hand yaw φ in degrees (the paper's; the hand looks straight down with
    /// DENSO RX, RY, RZ = 180, 0, 180 − φ).
    #[arg(
        long,
        default_value_t = 0.0,
        conflicts_with = "rotation",
        allow_hyphen_values = true
    )]
    pub yaw: f64,
    /// A full hand orientation "RX,RY,RZ" (DENSO degrees) instead of --yaw.
    #[arg(long, value_parser = numbers::<3>, allow_hyphen_values = true)]
    pub rotation: Option<[f64; 3]>,
    /// Hand Z (mm) to complete the pose: the planar calibration does not know
    /// the height at which the tip touches.
    #[arg(long, allow_hyphen_values = true)]
    pub hand_z: Option<f64>,
    /// Apply stage 1 only, even when the calibration has stage 2.
    #[arg(long)]
    pub stage1: bool,
    /// Aim outside the calibrated tablet area too (the result says so).
    #[arg(long)]
    pub allow_extrapolation: bool,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let map = match super::load_calibration("target", &args.calibration) {
        Ok(m) => m,
        Err(code) => return Ok(code),
    };
    let aim = match (args.uv, args.depth, args.camera_point) {
        (Some([u, v]), Some(depth), None) => Aim::Pixel { u, v, depth },
        (None, None, Some([x, y, z])) => Aim::Camera { x, y, z },
        _ => {
            eprintln!("tabletcal target: give --uv U,V with --depth Z, or --camera-point X,Y,Z");
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    let req = TargetRequest {
        aim,
        orientation: match args.rotation {
            Some(r) => HandOrientation::Denso(r),
            None => HandOrientation::Yaw(args.yaw),
        },
        hand_z: args.hand_z,
        stages: if args.stage1 {
            Stages::Stage1
        } else {
            Stages::Calibrated
        },
        allow_extrapolation: args.allow_extrapolation,
    };
    let t = match map.target(&req) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("tabletcal target: {e}");
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    if args.json {
        serde_json::to_writer_pretty(&mut *out, &t)?;
        writeln!(out)?;
        return Ok(ExitCode::SUCCESS);
    }
    let [rx, ry, rz] = t.rotation;
    let z = t
        .pose
        .map_or("(give --hand-z)".to_string(), |p| format!("{:.3}", p.z));
    writeln!(
        out,
        "hand target (base frame): X {:.3}  Y {:.3}  Z {z}  RX {rx:.3}  RY {ry:.3}  RZ {rz:.3}",
        t.x, t.y
    )?;
    writeln!(
        out,
        "tool tip aimed at base x {:.3}, y {:.3} mm (stage {})",
        t.tip_xy[0],
        t.tip_xy[1],
        if t.stages == 2 { "1+2" } else { "1" }
    )?;
    let u = &t.uncertainty;
    match (u.sigma_mm, u.radius95_mm) {
        (Some([sx, sy]), Some(r)) => writeln!(
            out,
            "uncertainty here: 1σ x {sx:.3} mm, y {sy:.3} mm; 95 % within {r:.3} mm \
             (in-sample touching error {:.2} mm, worst landmark {:.2} mm)",
            u.touch_error_mm, u.worst_landmark_mm
        )?,
        _ => writeln!(
            out,
            "expected touching error {:.2} mm (worst landmark {:.2} mm; {})",
            u.touch_error_mm, u.worst_landmark_mm, u.basis
        )?,
    }
    if t.extrapolated {
        writeln!(
            out,
            "WARNING: extrapolated {:.1} mm beyond the calibrated area; the figures above do not cover it",
            u.extrapolated_by_mm
        )?;
    }
    Ok(ExitCode::SUCCESS)
}
