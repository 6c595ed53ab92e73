//! `tabletcal compare-classical`: the classical hand–eye baseline (OpenCV's
//! PnP and AX = XB with the four-point pen) beside the joint fit, on a
//! recorded dataset or, with no dataset, as the simulated study (built-in
//! cells, six- and four-axis, and seeded random cells) that prints the
//! held-out touching-error table.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::EXIT_BAD_INPUT;
use crate::calibration::classical::{self, HandEyeJob, HandEyeMethod, table};
use crate::calibration::rigid::{self, RigidParams};
use crate::geometry::DensoPose;
use crate::opencv;
use crate::sim::cell::Cell;
use crate::sim::classical::{
    JOINT_ALL, JOINT_SAME, Measured, Protocol, classical_label, compare_on_cell, pool, wins,
};

/// Arguments of `tabletcal compare-classical`.
///
/// The classical protocol: the tablet's pose in each capture by PnP on the
/// landmark grid (`cv2.solvePnP`), the camera on the hand by AX = XB
/// (`cv2.calibrateHandEye`: Tsai, Park, Horaud, Andreff, Daniilidis), the pen
/// tip by the four-point method from the touches at one point (the last
/// touch and those within 3 mm of it). It needs OpenCV's Python bindings:
/// `server/scripts/opencv.sh` sets up a private environment with the pinned
/// version (or set TABLETCAL_PYTHON to a Python that has cv2).
///
/// With DATASET (version 2, several captures), it prints each calibration
/// and how far each puts the pen from the contact the tablet reported on
/// the touches outside the pivot group. With no DATASET it runs the study:
/// on the paper's and the alternative cell (six-axis and four-axis) and on
/// --cells seeded random cells, it records a capture set, the pivot touches
/// and four held-out hand poses with the default noise, and prints the
/// held-out touching error (mean, 95th percentile, worst) of every
/// calibration.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A version-2 dataset with several captures and a pivot group of
    /// touches; none: the simulated study.
    pub dataset: Option<PathBuf>,
    /// Random cells in the study.
    #[arg(long, default_value_t = 10)]
    pub cells: u64,
    /// The study's capture-set tilt on the six-axis cells, degrees (AX = XB
    /// gains from more rotation; the camera must still see the grid).
    #[arg(long, default_value_t = crate::calibration::capture_set::CaptureSetPlan::DEFAULT.tilt_deg)]
    pub tilt: f64,
    /// How far the study's pivot touches land around their common aim, CSS
    /// px σ (default: the recording noise's 3 px; 0 is the four-point
    /// method's ideal, one physical point).
    #[arg(long, default_value_t = crate::sim::recording::RecordingNoise::DEFAULT.jog_css_px)]
    pub pivot_jog: f64,
    /// First seed of the study (cells and noise).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print JSON instead of tables.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    match &args.dataset {
        Some(path) => on_dataset(path, args, out),
        None => study(args, out),
    }
}

fn run_opencv(job: &HandEyeJob) -> Result<classical::HandEyeAnswer, String> {
    opencv::run(job).map_err(|e| e.to_string())
}

fn on_dataset(
    path: &std::path::Path,
    args: &Args,
    out: &mut dyn Write,
) -> anyhow::Result<ExitCode> {
    let ds = match crate::dataset::load_any(path) {
        Ok(d) => d.to_v2(),
        Err(e) => {
            eprintln!("tabletcal: error: {}: {e}", path.display());
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    if ds.captures.len() < 3 {
        eprintln!(
            "tabletcal: error: {}: AX = XB needs at least 3 captures (two motions), the dataset \
             has {}",
            path.display(),
            ds.captures.len()
        );
        return Ok(ExitCode::from(EXIT_BAD_INPUT));
    }
    let answer = opencv::run(&HandEyeJob::of(&ds))?;
    let c = classical::classical(&ds, &answer);
    let joint = rigid::calibrate(&ds, args.seed).map(|(f, _)| f);
    let others: Vec<usize> = (0..ds.touches.len())
        .filter(|i| !c.pivot_touches.contains(i))
        .collect();
    // The distance, in the screen plane, from the reported contact of the pen
    // tip at each other touch's hand pose.
    let residuals = |p: &RigidParams| -> Vec<f64> {
        let k = ds.screen.mm_per_css_px();
        let tablet = p.base_to_tablet.to_isometry();
        others
            .iter()
            .map(|&i| {
                let t = &ds.touches[i];
                let tip = tablet.inverse_transform_point(
                    &(t.hand.to_isometry() * nalgebra::Point3::from(p.pen_tip)),
                );
                (tip.x - k * t.contact.x).hypot(tip.y - k * t.contact.y)
            })
            .collect()
    };
    if args.json {
        let report = serde_json::json!({
            "classical": c,
            "joint": joint.as_ref().map_err(|e| e.to_string()),
            "other_touches": others,
        });
        writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
        return Ok(ExitCode::SUCCESS);
    }
    writeln!(
        out,
        "{}: {} captures, {} touches; OpenCV {}; captures' rotation axes spread {:.1}°",
        path.display(),
        ds.captures.len(),
        ds.touches.len(),
        c.opencv,
        c.capture_axis_spread_deg
    )?;
    for (i, p) in answer.pnp.iter().enumerate() {
        writeln!(
            out,
            "  PnP capture {i}: reprojection RMS {:.3} px",
            p.rms_px
        )?;
    }
    match &c.pivot {
        Ok(p) => writeln!(
            out,
            "four-point pen ({} touches: {:?}): tip {} mm in the hand, pivot RMS {:.3} mm",
            p.touches,
            c.pivot_touches,
            fmt3(&p.pen_tip),
            p.rms_mm
        )?,
        Err(e) => writeln!(out, "four-point pen: no answer: {e}")?,
    }
    let mut rows = Vec::new();
    let row = |label: String, p: Result<&RigidParams, String>, touches: usize| {
        let (error, note) = match p {
            Ok(p) => (
                classical::ErrorStats::of(&residuals(p)),
                format!(
                    "camera {} · pen {}",
                    fmt_pose(&p.hand_to_camera),
                    fmt3(&p.pen_tip)
                ),
            ),
            Err(e) => (None, e),
        };
        classical::Row {
            method: label,
            captures: ds.captures.len(),
            touches,
            error,
            note,
        }
    };
    for (m, r) in &c.methods {
        rows.push(row(
            classical_label(*m),
            r.as_ref().map(|c| &c.params).map_err(Clone::clone),
            c.pivot_touches.len(),
        ));
    }
    rows.push(row(
        JOINT_ALL.to_string(),
        joint.as_ref().map(|f| &f.params).map_err(|e| e.to_string()),
        ds.touches.len(),
    ));
    writeln!(
        out,
        "\nIn-plane distance of the pen tip from the reported contact on the {} touches outside \
         the pivot group (the joint fit used them, the classical ones did not):\n",
        others.len()
    )?;
    write!(out, "{}", table(&rows))?;
    Ok(ExitCode::SUCCESS)
}

fn fmt3(v: &[f64; 3]) -> String {
    format!("({:.2}, {:.2}, {:.2})", v[0], v[1], v[2])
}

fn fmt_pose(p: &DensoPose) -> String {
    format!(
        "({:.2}, {:.2}, {:.2} mm; {:.2}, {:.2}, {:.2}°)",
        p.x, p.y, p.z, p.rx, p.ry, p.rz
    )
}

/// A group of the study: its title, its named cells, how the arm moves.
type Group = (String, Vec<(String, Cell)>, Protocol);

/// The study: see [`Args`].
fn study(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let mut opencv = run_opencv;
    if !(0.0..=30.0).contains(&args.tilt) {
        eprintln!("tabletcal: error: --tilt {} is outside 0–30°", args.tilt);
        return Ok(ExitCode::from(EXIT_BAD_INPUT));
    }
    if !(0.0..=20.0).contains(&args.pivot_jog) {
        eprintln!(
            "tabletcal: error: --pivot-jog {} is outside 0–20 CSS px",
            args.pivot_jog
        );
        return Ok(ExitCode::from(EXIT_BAD_INPUT));
    }
    let six = Protocol {
        tilt_deg: args.tilt,
        pivot_jog_css_px: args.pivot_jog,
        ..Protocol::SIX_AXIS
    };
    let four = Protocol {
        pivot_jog_css_px: args.pivot_jog,
        ..Protocol::FOUR_AXIS
    };
    let groups: Vec<Group> = {
        let random: Vec<(String, Cell)> = (0..args.cells)
            .map(|i| {
                let s = args.seed + i;
                (format!("random {s}"), Cell::random(1000 + s))
            })
            .collect();
        vec![
            (
                "paper cell".into(),
                vec![("paper".into(), Cell::paper())],
                six,
            ),
            (
                "alternative cell".into(),
                vec![("alternative".into(), Cell::alternative())],
                six,
            ),
            (
                "paper cell, four-axis arm".into(),
                vec![("paper".into(), Cell::paper())],
                four,
            ),
            (
                "alternative cell, four-axis arm".into(),
                vec![("alternative".into(), Cell::alternative())],
                four,
            ),
            (format!("{} random cells", args.cells), random, six),
        ]
    };
    let others: Vec<String> = HandEyeMethod::ALL.map(classical_label).to_vec();
    let mut report = Vec::new();
    for (title, cells, protocol) in &groups {
        let mut measured: Vec<Vec<Measured>> = Vec::new();
        for (i, (name, cell)) in cells.iter().enumerate() {
            eprintln!(
                "compare-classical: {title}: {name} ({} of {})",
                i + 1,
                cells.len()
            );
            let seed = args.seed + i as u64;
            measured.push(
                compare_on_cell(cell, *protocol, seed, &mut opencv)
                    .map_err(anyhow::Error::msg)
                    .with_context(|| format!("{title}: {name}"))?,
            );
        }
        let rows = pool(&measured);
        let (won, of) = wins(&measured, JOINT_ALL, &others);
        let (won_same, of_same) = wins(&measured, JOINT_SAME, &others);
        if args.json {
            report.push(serde_json::json!({
                "cells": title, "four_axis": protocol.four_axis,
                "tilt_deg": protocol.tilt_deg,
                "pivot_jog_css_px": protocol.pivot_jog_css_px, "rows": rows,
                "joint_all_wins": [won, of], "joint_same_wins": [won_same, of_same],
            }));
            continue;
        }
        writeln!(
            out,
            "\n## {title} (capture set tilted {}°, pivot touches within {} CSS px σ)\n\n\
             Held-out touching error (3-D distance of the pen tip from the landmark, targets \
             from 4 unseen hand poses per cell), mm:\n",
            protocol.tilt_deg, protocol.pivot_jog_css_px
        )?;
        write!(out, "{}", table(&rows))?;
        if of == 0 {
            writeln!(
                out,
                "\nNo classical method has an answer on these cells; the joint fit has."
            )?;
        } else {
            writeln!(
                out,
                "\nThe joint fit (all touches) has a lower mean than every classical method on \
                 {won} of {of} cells; with the pivot touches only, on {won_same} of {of_same}."
            )?;
        }
    }
    if args.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
    }
    Ok(ExitCode::SUCCESS)
}
