//! `tabletcal target`: the hand pose that puts the tool tip on an image point
//! (u, v) with depth, or on a camera-frame point, using a saved calibration.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use super::EXIT_BAD_INPUT;
use crate::calibration::HandOrientation;
use crate::geometry::DensoPose;
use crate::usage::anywhere::Target3d;
use crate::usage::{Aim, Loaded, Stages, TargetError, TargetRequest};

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
/// With a 3-D calibration (`calibrate --model htm3d`) the image may have been
/// taken at any hand pose (--image-pose; default: the calibration's capture
/// pose) and the result is the full hand pose, z included, with how far the
/// tip may land from the point (RMS, the calibration's uncertainty and the
/// sighting's noise); points beside the recorded page area (1 mm tolerance)
/// or more than 20 mm off the screen's plane are refused unless
/// --allow-extrapolation is given. With a planar one (the paper's models)
/// the image must have been taken at the calibration's capture pose; the
/// result is the hand (flange) pose in the base frame, mm and degrees, and
/// points outside the calibrated tablet area (the landmarks' hull, 1 mm
/// tolerance) are refused unless --allow-extrapolation is given.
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
    /// The hand pose "X,Y,Z,RX,RY,RZ" (mm, DENSO degrees) the image was taken
    /// at. A 3-D calibration aims from any pose (default: its capture pose); a
    /// planar one only from its capture pose.
    #[arg(long, value_parser = numbers::<6>, allow_hyphen_values = true)]
    pub image_pose: Option<[f64; 6]>,
    /// Hand Z (mm) to complete the pose: the planar calibration does not know
    /// the height at which the tip touches (a 3-D one does: not with it).
    #[arg(long, allow_hyphen_values = true)]
    pub hand_z: Option<f64>,
    /// Apply stage 1 only, even when the calibration has stage 2 (the
    /// same name as `calibrate --stage1-only`; `--stage1` is the same flag).
    #[arg(long = "stage1-only", alias = "stage1")]
    pub stage1: bool,
    /// Aim outside the calibrated tablet area too (the result says so).
    #[arg(long)]
    pub allow_extrapolation: bool,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

fn bad_input(msg: impl std::fmt::Display) -> anyhow::Result<ExitCode> {
    eprintln!("tabletcal target: {msg}");
    Ok(ExitCode::from(EXIT_BAD_INPUT))
}

/// A refused target in words, naming the flag to change: the engine's
/// messages speak of its request fields, the command line of its flags.
fn refusal(e: &TargetError) -> String {
    match e {
        TargetError::OutsideArea { .. } => format!("{e} (--allow-extrapolation)"),
        TargetError::OffImage { .. } => format!("--uv: {e}"),
        TargetError::Depth(_) => format!("--depth: {e}"),
        _ => e.to_string(),
    }
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let loaded = match crate::usage::load_any(&args.calibration) {
        Ok(l) => l,
        Err(e) => return bad_input(format_args!("{}: {e}", args.calibration.display())),
    };
    let aim = match (args.uv, args.depth, args.camera_point) {
        (Some([u, v]), Some(depth), None) => Aim::Pixel { u, v, depth },
        (None, None, Some([x, y, z])) => Aim::Camera { x, y, z },
        _ => return bad_input("give --uv U,V with --depth Z, or --camera-point X,Y,Z"),
    };
    if let (Aim::Pixel { depth, .. }, true) = (aim, args.depth.is_some_and(|d| d <= 0.0)) {
        return bad_input(format_args!(
            "--depth: {depth} mm is not in front of the camera"
        ));
    }
    let orientation = match args.rotation {
        Some(r) => HandOrientation::Denso(r),
        None => HandOrientation::Yaw(args.yaw),
    };
    let image_pose = args.image_pose.map(DensoPose::from_array);
    let map = match loaded {
        Loaded::Rigid(cal) => {
            if args.hand_z.is_some() {
                return bad_input(
                    "--hand-z: a 3-D calibration knows the hand's z at the target; leave it out",
                );
            }
            return match crate::usage::anywhere::target(
                &cal,
                &aim,
                image_pose,
                &orientation,
                args.allow_extrapolation,
            ) {
                Ok(t) => print_3d(&t, args.json, out),
                Err(e) => bad_input(format_args!("{e} (--allow-extrapolation)")),
            };
        }
        Loaded::Planar(map) => map,
    };
    if let Some(p) = image_pose {
        let at = map.capture;
        let moved = (p.x - at.translation.x).hypot(p.y - at.translation.y);
        let turned = p.to_isometry().rotation.angle_to(&at.rotation).to_degrees();
        if moved > 1e-3 || turned > 1e-3 {
            return bad_input(format_args!(
                "--image-pose: this planar calibration aims from its capture pose only ({moved:.1} \
                 mm and {turned:.1}° away); fit the 3-D model (`tabletcal calibrate --model \
                 htm3d` on a version-2 dataset) to aim from any pose"
            ));
        }
    }
    let req = TargetRequest {
        aim,
        orientation,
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
        Err(e) => return bad_input(refusal(&e)),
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

fn print_3d(t: &Target3d, json: bool, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    if json {
        serde_json::to_writer_pretty(&mut *out, t)?;
        writeln!(out)?;
        return Ok(ExitCode::SUCCESS);
    }
    let p = &t.pose;
    writeln!(
        out,
        "hand target (base frame): X {:.3}  Y {:.3}  Z {:.3}  RX {:.3}  RY {:.3}  RZ {:.3}",
        p.x, p.y, p.z, p.rx, p.ry, p.rz
    )?;
    let [x, y, z] = t.tip;
    let i = &t.image_pose;
    writeln!(
        out,
        "tool tip aimed at base x {x:.3}, y {y:.3}, z {z:.3} mm (3-D model), seen from the hand at \
         {:.3}, {:.3}, {:.3}, {:.3}, {:.3}, {:.3}{}",
        i.x,
        i.y,
        i.z,
        i.rx,
        i.ry,
        i.rz,
        if t.image_pose_assumed {
            " (the capture pose: no --image-pose given)"
        } else {
            ""
        }
    )?;
    if let Some(u) = &t.uncertainty {
        writeln!(
            out,
            "uncertainty here (RMS): {:.3} mm in the screen's plane ({:.3} mm from the \
             calibration alone, the rest the sighting's noise), {:.3} mm along its normal",
            u.with_sighting_mm, u.parameters_mm, u.normal_mm
        )?;
    }
    if let Some(a) = t.area.filter(|a| !a.inside) {
        writeln!(
            out,
            "extrapolated: {:.1} mm beside the calibrated area, {:.1} mm off the screen's plane",
            a.beside_mm, a.height_mm
        )?;
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::refusal;
    use crate::usage::TargetError;

    #[test]
    fn a_refused_target_names_the_flag_to_change() {
        let outside = TargetError::OutsideArea {
            x: 1.0,
            y: 2.0,
            distance_mm: 30.0,
            tolerance_mm: 1.0,
            landmarks: 9,
        };
        assert!(refusal(&outside).ends_with("(--allow-extrapolation)"));
        let off = TargetError::OffImage {
            u: -1.0,
            v: 0.0,
            width: 640,
            height: 480,
        };
        assert!(refusal(&off).starts_with("--uv: pixel (-1, 0)"));
        assert!(refusal(&TargetError::Depth(-3.0)).starts_with("--depth: "));
    }
}
