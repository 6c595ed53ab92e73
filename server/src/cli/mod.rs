//! The `tabletcal` command line: argument definitions (clap) and dispatch to one
//! module per subcommand. Each subcommand writes its human output to the writer it
//! is given, so tests can run it in-process.

use std::io::Write;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod calibrate;
pub mod camera_args;
mod camera_check;
mod compare_classical;
mod detect;
mod drift_check;
mod export;
pub mod quality;
mod recalibrate_pen;
mod report;
pub mod serve;
mod sim_autotouch;
mod sim_capture;
mod sim_cell;
mod sim_robot;
mod target;

/// Exit status for bad input (a broken dataset, an invalid flag value).
pub const EXIT_BAD_INPUT: u8 = 2;

/// The run-time map of the calibration file `path` for subcommand
/// `command`; when it does not load, prints why (the file, and the JSON path
/// of what is wrong) and gives the bad-input exit status.
pub(crate) fn load_calibration(
    command: &str,
    path: &std::path::Path,
) -> Result<crate::usage::TargetMap, ExitCode> {
    crate::usage::load_map(path).map_err(|e| {
        eprintln!("tabletcal {command}: {}: {e}", path.display());
        ExitCode::from(EXIT_BAD_INPUT)
    })
}

/// Calibrate a robot's eye-in-hand camera and a pen tool with a tablet computer.
///
/// The daemon serves the tablet page and the operator console, talks to the DENSO
/// controller over b-CAP and to the camera; `calibrate` fits a recorded dataset.
/// Every part has a simulated stand-in, so the whole workflow runs without
/// hardware.
#[derive(Debug, Parser)]
#[command(name = "tabletcal", version, about, long_about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print the simulated cell's ground truth (camera in hand, pen tip, tablet
    /// pose, intrinsics, screen, layout) and where the camera sees each landmark.
    SimCell(sim_cell::Args),
    /// Run the simulated DENSO controller: a b-CAP server on TCP that any
    /// b-CAP client can drive (timed motion, keep-alives, busy replies).
    SimRobot(sim_robot::Args),
    /// Run the daemon: the tablet page (/tablet), the operator console (/),
    /// the robot over b-CAP and the camera; `--simulate` runs the whole
    /// simulated cell behind real sockets.
    Serve(serve::Args),
    /// Judge a calibration: held-out (leave-one-out) touching error, parameter
    /// standard errors, the predicted error map and identifiability warnings;
    /// `--compare` ranks the models by held-out error and recommends one.
    Quality(quality::Args),
    /// Fit a recorded dataset (two-stage: DE on the six-DoF or DH model, then two
    /// affine corrections) and print the paper's tables, residuals and the
    /// predicted touching error.
    Calibrate(calibrate::Args),
    /// The calibration report to keep: one self-contained HTML file (setup,
    /// parameters with standard errors, the expected touching error over the
    /// area (held-out), warnings, plots).
    Report(report::Args),
    /// The hand pose that puts the tool tip on an image point (u, v) with
    /// depth, or a camera-frame point, from a saved calibration.
    Target(target::Args),
    /// Export a calibration: named-transform JSON, ROS static-transform YAML,
    /// the camera-in-hand 4×4, DENSO tool data for the pen.
    Export(export::Args),
    /// After a tool change: fit only the new pen's offset from a few touches,
    /// keeping the camera and tablet of an earlier calibration.
    RecalibratePen(recalibrate_pen::Args),
    /// Plan or evaluate a quick drift check (2–3 touches and a fresh image):
    /// does the calibration still hold, and did the tablet, camera or tool move?
    DriftCheck(drift_check::Args),
    /// Detect the landmarks in a saved capture folder (colour.png, depth.png,
    /// camera.json): one (u, v, depth) per landmark id, or what went wrong with
    /// which landmark; writes overlay.png beside the capture.
    Detect(detect::Args),
    /// Save the simulated camera's capture frame as a capture folder.
    SimCapture(sim_capture::Args),
    /// The robot collects touches by itself on the simulated cell: it finds
    /// the screen from the capture pose with a rough pen length, learns the
    /// pen tip and the screen from a few contacts, then touches N points
    /// over the area the camera saw (kept in a session with --data-dir).
    SimAutotouch(sim_autotouch::Args),
    /// Check the camera before starting: one capture of the tablet's landmark
    /// page (run `tabletcal serve` without --camera and open its tablet page),
    /// the detection drawn over it, and a verdict in words: landmarks found n
    /// of N, their contrast, clipped highlights, where depth is missing.
    /// Exits 0 when ready, 1 when not.
    CameraCheck(camera_check::Args),
    /// The classical baseline beside the joint fit: OpenCV's PnP and AX = XB
    /// (Tsai, Park, Horaud, Andreff, Daniilidis) with the four-point pen, on
    /// a dataset or, with none, the simulated study's touching-error table.
    CompareClassical(compare_classical::Args),
}

/// Runs a parsed command line, writing its output to `out`.
pub fn run(cli: Cli, out: &mut dyn Write) -> ExitCode {
    let result = match cli.command {
        Command::SimCell(args) => sim_cell::run(&args, out),
        Command::SimRobot(args) => sim_robot::run(&args, out),
        Command::Serve(args) => serve::run(&args, out),
        Command::Quality(args) => quality::run(&args, out),
        Command::Calibrate(args) => calibrate::run(&args, out),
        Command::Detect(args) => detect::run(&args, out),
        Command::SimCapture(args) => sim_capture::run(&args, out),
        Command::SimAutotouch(args) => sim_autotouch::run(&args, out),
        Command::CameraCheck(args) => camera_check::run(&args, out),
        Command::Target(args) => target::run(&args, out),
        Command::Report(args) => report::run(&args, out),
        Command::Export(args) => export::run(&args, out),
        Command::RecalibratePen(args) => recalibrate_pen::run(&args, out),
        Command::DriftCheck(args) => drift_check::run(&args, out),
        Command::CompareClassical(args) => compare_classical::run(&args, out),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            // `{:#}` prints the whole anyhow chain on one line.
            eprintln!("tabletcal: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::{CommandFactory, Parser};

    use super::{Cli, Command};

    /// Every subcommand's flags with this long name, with their help.
    fn flags(long: &str) -> Vec<(String, String)> {
        Cli::command()
            .get_subcommands()
            .flat_map(|sub| {
                sub.get_arguments()
                    .filter(|a| a.get_long() == Some(long))
                    .map(|a| {
                        let help = a
                            .get_long_help()
                            .or(a.get_help())
                            .map(ToString::to_string)
                            .unwrap_or_default();
                        (sub.get_name().to_owned(), help)
                    })
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    fn commands(flags: &[(String, String)]) -> Vec<&str> {
        flags.iter().map(|(c, _)| c.as_str()).collect()
    }

    #[test]
    fn a_flag_name_means_one_thing_in_every_command() {
        let sim = flags("sim-speed");
        assert_eq!(commands(&sim), ["sim-robot", "serve", "sim-autotouch"]);
        for (command, help) in &sim {
            assert!(help.contains("mm/s"), "{command} --sim-speed: {help}");
        }
        let max = flags("max-speed");
        assert_eq!(commands(&max), ["serve"]);
        assert!(max[0].1.contains('%'), "{}", max[0].1);
        assert_eq!(commands(&flags("stage1-only")), ["calibrate", "target"]);
        assert!(flags("stage1").is_empty());
        assert!(flags("seeds").is_empty());
        let seed = commands(&flags("seed")).join(" ");
        for command in ["calibrate", "quality", "sim-autotouch"] {
            assert!(seed.contains(command), "--seed in {seed}");
        }
    }

    #[test]
    fn the_old_flag_names_still_parse_as_the_new_ones() {
        let Command::SimRobot(robot) =
            Cli::parse_from(["tabletcal", "sim-robot", "--max-speed", "900"]).command
        else {
            panic!("sim-robot");
        };
        assert_eq!(robot.max_speed, 900.0);
        let Command::Calibrate(fit) =
            Cli::parse_from(["tabletcal", "calibrate", "d.json", "--seeds", "4,7"]).command
        else {
            panic!("calibrate");
        };
        assert_eq!(fit.seeds, [4, 7]);
        let Command::Target(target) = Cli::parse_from([
            "tabletcal",
            "target",
            "c.json",
            "--uv",
            "1,2",
            "--depth",
            "300",
            "--stage1",
        ])
        .command
        else {
            panic!("target");
        };
        assert!(target.stage1);
    }
}
