//! `tabletcal export`: writes a calibration for other software — the
//! named-transform JSON, the camera-in-hand transform as a ROS static-transform
//! YAML and as a 4×4, and the pen tip as DENSO tool data.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::EXIT_BAD_INPUT;
use crate::usage::export::{self, RosFrames, TransformsFile};

/// Arguments of `tabletcal export`.
///
/// Writes into DIR: `transforms.json` (every transform named with its
/// direction, mm and degrees, quaternions x, y, z, w; `tabletcal target`
/// and `recalibrate-pen` read it back), `hand_to_camera.yaml` (ROS
/// geometry_msgs/TransformStamped, metres, with the static_transform_publisher
/// command lines), `hand_to_camera.txt` (the 4×4, mm) and, with --pen-z,
/// `pen_tool.txt` (DENSO tool data X, Y, Z, RX, RY, RZ).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The calibration (as `tabletcal calibrate` wrote it, or a transforms file).
    pub calibration: PathBuf,
    /// Folder to write into (created if missing).
    #[arg(long, short)]
    pub out: PathBuf,
    /// The camera's height below the flange along the hand z axis, mm, measured
    /// by other means (the planar calibration cannot see it; 0 otherwise).
    #[arg(long, allow_hyphen_values = true)]
    pub camera_z: Option<f64>,
    /// The pen tip's distance below the flange along the hand z axis, mm (the
    /// pen length; needed for the DENSO tool data, which is skipped without it).
    #[arg(long, allow_hyphen_values = true)]
    pub pen_z: Option<f64>,
    /// ROS parent frame id (the flange link).
    #[arg(long, default_value = "flange")]
    pub parent_frame: String,
    /// ROS child frame id (the camera's colour optical frame).
    #[arg(long, default_value = "camera_color_optical_frame")]
    pub child_frame: String,
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let map = match crate::usage::load_any(&args.calibration) {
        Ok(crate::usage::Loaded::Planar(m)) => m,
        Ok(crate::usage::Loaded::Rigid(cal)) => return run_3d(args, &cal, out),
        Err(e) => {
            eprintln!("tabletcal export: {}: {e}", args.calibration.display());
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    for (name, v) in [("--camera-z", args.camera_z), ("--pen-z", args.pen_z)] {
        if v.is_some_and(|v| !v.is_finite()) {
            eprintln!("tabletcal export: {name} must be a finite number of mm");
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    }
    let write = writer(args)?;
    let file = TransformsFile::from_map(&map, args.camera_z, args.pen_z);
    let frames = RosFrames {
        parent: args.parent_frame.clone(),
        child: args.child_frame.clone(),
    };
    let mut hc = map.hand_to_camera;
    if let Some(z) = args.camera_z {
        hc.translation.vector.z = z;
    }
    let mut written = vec![
        write("transforms.json", &(file.to_json() + "\n"))?,
        write(
            "hand_to_camera.yaml",
            &export::ros_static_transform_yaml(&map, &frames, args.camera_z),
        )?,
        write(
            "hand_to_camera.txt",
            &format!(
                "{}# tabletcal hand→camera: the camera optical frame in the hand (flange) frame,\n# p_hand = T · p_camera; 4×4 row-major, mm.\n{}",
                export::depth_scale_note(&map),
                export::matrix_text(&hc, "")
            ),
        )?,
    ];
    match args.pen_z {
        Some(z) => written.push(write("pen_tool.txt", &export::denso_tool_text(&map, z))?),
        None => writeln!(
            out,
            "note: no --pen-z: pen_tool.txt (DENSO tool data) needs the pen length, which the planar calibration cannot see"
        )?,
    }
    if map.depth_scale != 1.0 {
        writeln!(
            out,
            "note: model htm-depth: camera depths must be scaled by {} before the rigid \
             hand→camera transform (transforms.json carries depth_scale; the YAML and text say so)",
            map.depth_scale
        )?;
    }
    if args.camera_z.is_none() {
        writeln!(
            out,
            "note: the camera's z on the hand is not observable and is exported as 0 (give --camera-z)"
        )?;
    }
    for p in written {
        writeln!(out, "wrote {}", p.display())?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Creates the output directory; the function that writes one file there.
fn writer(args: &Args) -> anyhow::Result<impl Fn(&str, &str) -> anyhow::Result<PathBuf> + '_> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    Ok(|name: &str, text: &str| -> anyhow::Result<PathBuf> {
        let path = args.out.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(path)
    })
}

/// The exports of a 3-D calibration: every z fitted (or, under the height
/// gauge, the camera's held at 0 and said so).
fn run_3d(
    args: &Args,
    cal: &crate::calibration::rigid::Calibration3d,
    out: &mut dyn Write,
) -> anyhow::Result<ExitCode> {
    use crate::usage::export3d;
    if args.camera_z.is_some() || args.pen_z.is_some() {
        eprintln!(
            "tabletcal export: --camera-z/--pen-z: a 3-D calibration has fitted both; leave them out"
        );
        return Ok(ExitCode::from(EXIT_BAD_INPUT));
    }
    let write = writer(args)?;
    let frames = RosFrames {
        parent: args.parent_frame.clone(),
        child: args.child_frame.clone(),
    };
    let json = serde_json::to_string_pretty(&export3d::transforms_3d(cal))? + "\n";
    let written = [
        write("transforms.json", &json)?,
        write("hand_to_camera.yaml", &export3d::ros_yaml_3d(cal, &frames))?,
        write("hand_to_camera.txt", &export3d::matrix_text_3d(cal))?,
        write("pen_tool.txt", &export3d::denso_tool_text_3d(cal))?,
    ];
    if let Some(g) = &cal.fit.gauge {
        writeln!(out, "note: {g}")?;
    }
    for p in written {
        writeln!(out, "wrote {}", p.display())?;
    }
    Ok(ExitCode::SUCCESS)
}
