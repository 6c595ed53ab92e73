//! `tabletcal calibrate`: fits a recorded dataset with the two-stage method and
//! prints the paper's tables (one column per seed), the per-landmark residuals
//! and the predicted touching error; `--json` writes the results for machines.
//! Owns only argument handling and formatting; the fit is `calibration::calibrate`.

use std::io::{IsTerminal, Write};
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;

use crate::calibration::rigid::Calibration3d;
use crate::calibration::{Calibration, FitSettings, Model, ModelKind, Progress, calibrate};
use crate::dataset::AnyDataset;

use super::EXIT_BAD_INPUT;

/// Where the stage-1 search bounds come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BoundsSource {
    /// The dataset's `bounds` section where it has one, the data-derived
    /// estimate for every parameter it leaves out.
    Dataset,
    /// Ignore the dataset's bounds: a coarse closed-form estimate of the cell
    /// from the data, widened by a margin (works for any tablet placement).
    Data,
    /// The paper's Tables 5 and 6 (only sensible for the paper's cell).
    Paper,
}

/// Arguments of `tabletcal calibrate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset file (JSON, format "tabletcal-dataset" version 1 or 2; see
    /// docs/dataset.md).
    pub dataset: PathBuf,
    /// The model: `htm` (the paper's planar six-DoF, the better of its two),
    /// `dh` (Denavit–Hartenberg), `htm-depth`, or `htm3d` (the 3-D model:
    /// camera and tablet in six DoF, pen x, y, z, fitted to every capture
    /// and touch by maximum likelihood; valid from any hand pose). Default:
    /// `htm3d` for a version-2 dataset, `htm` for version 1. The planar
    /// models fit a version-2 dataset's first capture.
    #[arg(long, value_enum)]
    pub model: Option<ModelArg>,
    /// The DE seed, or several comma-separated: one table column per seed
    /// (`--seeds` is the same flag).
    #[arg(
        long = "seed",
        alias = "seeds",
        value_name = "SEED[,SEED…]",
        value_delimiter = ',',
        default_value = "1,2,3,4,5"
    )]
    pub seeds: Vec<u64>,
    /// DE population N for both stages (default: 12, with a local polish).
    #[arg(long)]
    pub population: Option<usize>,
    /// DE generation limit G for both stages (default: 600 and 400; the run stops
    /// earlier once the population has converged).
    #[arg(long)]
    pub generations: Option<usize>,
    /// The paper's own setting: plain DE with N = G = 10 000, every generation run
    /// (10⁸ evaluations per stage and seed: seconds, not milliseconds).
    #[arg(long)]
    pub paper: bool,
    /// DH only: subtract the tablet translation in the touch compensation as the
    /// paper's code did (reproduces Table 8's F¹ = 7.10; off: Eq. 20 as written).
    #[arg(long)]
    pub dh_compat: bool,
    /// Where the search bounds come from.
    #[arg(long, value_enum, default_value = "dataset")]
    pub bounds: BoundsSource,
    /// Fit stage 1 only (`target --stage1-only` applies stage 1 only).
    #[arg(long)]
    pub stage1_only: bool,
    /// The planar models' stage-1 objective: `paper` (F¹, mean distances with
    /// the camera and touch terms weighted equally; reproduces the paper's
    /// tables) or `weighted` (from the paper's optimum, weighted least squares
    /// with each group's noise estimated from the data: the camera point
    /// against the page point, the page point against the touch; on simulated
    /// nine-landmark cells its targets miss fresh points by 1.32× the true
    /// parameters' error where the paper's miss by 1.56×). `htm3d` always
    /// weights by the estimated noise.
    #[arg(long, value_enum, default_value = "paper")]
    pub objective: ObjectiveArg,
    /// Worker threads for the parallel evaluation (default: all cores). The
    /// result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Write the results as JSON to stdout instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Fit every model (htm, dh, htm-depth, each with and without stage 2),
    /// rank them by held-out (leave-one-out) touching error and recommend one;
    /// the same as `tabletcal quality --compare` (uses the first seed).
    #[arg(long)]
    pub compare: bool,
}

/// The `--objective` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ObjectiveArg {
    /// The paper's F¹.
    Paper,
    /// Weighted least squares, noise estimated from the data.
    Weighted,
}

/// The `--model` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModelArg {
    /// Six-DoF homogeneous transforms.
    Htm,
    /// Denavit–Hartenberg.
    Dh,
    /// Six-DoF with a depth scale factor (13 parameters; see `tabletcal quality`).
    HtmDepth,
    /// The 3-D model (15 parameters, every capture and touch).
    Htm3d,
}

/// The JSON output.
#[derive(Debug, Serialize)]
struct Output<'a> {
    dataset: String,
    model: &'static str,
    runs: &'a [Calibration],
}

fn bad_input(msg: impl std::fmt::Display) -> anyhow::Result<ExitCode> {
    eprintln!("tabletcal calibrate: error: {msg}");
    Ok(ExitCode::from(EXIT_BAD_INPUT))
}

pub(super) fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let any = match crate::dataset::load_any(&args.dataset) {
        Ok(d) => d,
        Err(e) => return bad_input(format_args!("dataset {}: {e}", args.dataset.display())),
    };
    let model = args.model.unwrap_or(if any.version() >= 2 {
        ModelArg::Htm3d
    } else {
        ModelArg::Htm
    });
    if model == ModelArg::Htm3d && !args.compare {
        return run_3d(args, &any, out);
    }
    // The paper's planar models fit a version-2 dataset's first capture.
    let ds = match any.planar() {
        Ok(ds) => ds,
        Err(e) => return bad_input(format_args!("dataset {}: {e}", args.dataset.display())),
    };
    if args.compare {
        return super::quality::run(&compare_args(args), out);
    }
    let kind = match model {
        ModelArg::Htm | ModelArg::Htm3d => ModelKind::Htm,
        ModelArg::Dh => ModelKind::Dh,
        ModelArg::HtmDepth => ModelKind::HtmDepth,
    };
    if args.dh_compat && kind != ModelKind::Dh {
        return bad_input("--dh-compat applies to --model dh only");
    }
    if args.seeds.is_empty() {
        return bad_input("--seed needs at least one seed");
    }
    let model = Model {
        kind,
        dh_compat: args.dh_compat,
    };
    let bounds = match args.bounds {
        BoundsSource::Dataset => ds.stage1_bounds(kind, false),
        BoundsSource::Data => crate::calibration::bounds::from_data(&ds.problem(), kind),
        BoundsSource::Paper => Some(crate::calibration::bounds::paper(kind)),
    };
    let Some(bounds) = bounds else {
        let why = crate::calibration::bounds::data_bounds(&ds.problem(), kind)
            .err()
            .map_or_else(|| "degenerate geometry".to_owned(), |e| e.to_string());
        return bad_input(format!(
            "cannot derive search bounds from these data: {why}; add a `bounds` section"
        ));
    };
    let problem = ds.problem();
    let pool = {
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(t) = args.threads {
            if t == 0 {
                return bad_input("--threads must be at least 1");
            }
            b = b.num_threads(t);
        }
        b.build().context("starting the worker threads")?
    };
    let show_bar = !args.json && std::io::stderr().is_terminal();
    let mut runs = Vec::new();
    let mut times = Vec::new();
    for &seed in &args.seeds {
        let mut s = if args.paper {
            FitSettings::paper(model, seed)
        } else {
            FitSettings::fast(model, seed)
        };
        if let Some(n) = args.population {
            s.stage1.population = n;
            s.stage2.population = n;
        }
        if let Some(g) = args.generations {
            s.stage1.generations = g;
            s.stage2.generations = g;
        }
        s.bounds = Some(bounds.clone());
        s.stage2_bounds = ds.stage2_bounds();
        s.run_stage2 = !args.stage1_only;
        s.objective = match args.objective {
            ObjectiveArg::Paper => crate::calibration::Objective::Paper,
            ObjectiveArg::Weighted => crate::calibration::Objective::Weighted,
        };
        let start = Instant::now();
        let mut last = Instant::now();
        let mut bar = |p: &Progress| {
            if show_bar && last.elapsed() > Duration::from_millis(100) {
                last = Instant::now();
                let frac = p.de.generation as f64 / p.de.generations.max(1) as f64;
                let filled = (frac * 30.0) as usize;
                eprint!(
                    "\rseed {seed} stage {} [{}{}] gen {}/{} best {:.4}   ",
                    p.stage,
                    "#".repeat(filled),
                    " ".repeat(30 - filled.min(30)),
                    p.de.generation,
                    p.de.generations,
                    p.de.best
                );
            }
            ControlFlow::Continue(())
        };
        let result = pool.install(|| calibrate(&problem, &ds.intrinsics, &s, &mut bar));
        if show_bar {
            eprint!("\r{:78}\r", "");
        }
        match result {
            Ok(c) => runs.push(c),
            Err(e) => return bad_input(e),
        }
        times.push(start.elapsed());
    }
    if args.json {
        let o = Output {
            dataset: args.dataset.display().to_string(),
            model: kind.name(),
            runs: &runs,
        };
        // One write: stdout is line-buffered, and the pretty JSON of one run
        // has a thousand lines (a write each cost as much as the fit).
        let mut text = serde_json::to_vec_pretty(&o)?;
        text.push(b'\n');
        out.write_all(&text)?;
        return Ok(ExitCode::SUCCESS);
    }
    print_tables(out, args, &ds, &runs, &times)?;
    Ok(ExitCode::SUCCESS)
}

/// The JSON output of the 3-D model.
#[derive(Debug, Serialize)]
struct Output3d<'a> {
    dataset: String,
    model: &'static str,
    calibration3d: &'a Calibration3d,
}

/// `--model htm3d`: the 3-D model on every capture and touch.
fn run_3d(args: &Args, any: &AnyDataset, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    if args.dh_compat {
        return bad_input("--dh-compat applies to --model dh only");
    }
    if args.objective != ObjectiveArg::Paper {
        return bad_input(
            "--objective applies to the planar models: htm3d always weights by the estimated noise",
        );
    }
    let Some(&seed) = args.seeds.first() else {
        return bad_input("--seed needs at least one seed");
    };
    let ds = any.to_v2();
    let start = Instant::now();
    let cal = match Calibration3d::of(&ds, seed) {
        Ok(c) => c,
        Err(e) => return bad_input(format_args!("dataset {}: {e}", args.dataset.display())),
    };
    let took = start.elapsed();
    if args.json {
        let o = Output3d {
            dataset: args.dataset.display().to_string(),
            model: "htm3d",
            calibration3d: &cal,
        };
        serde_json::to_writer_pretty(&mut *out, &o)?;
        writeln!(out)?;
        return Ok(ExitCode::SUCCESS);
    }
    let f = &cal.fit;
    writeln!(
        out,
        "{}: {} captures, {} camera points, {} touches; 3-D model (htm3d), maximum likelihood \
         from {}, {:.1} ms",
        args.dataset.display(),
        ds.captures.len(),
        f.counts[0],
        f.counts[1],
        if cal.planar_start.is_empty() {
            "the touches alone (none aims at a landmark: the pen and the screen from the contacts)"
                .to_string()
        } else {
            format!("the planar six-DoF fit of captures[0] (seed {seed})")
        },
        took.as_secs_f64() * 1e3
    )?;
    let pose = |out: &mut dyn Write, name: &str, p: &crate::geometry::DensoPose| {
        writeln!(
            out,
            "{name:<16} X {:>9.3}  Y {:>9.3}  Z {:>9.3} mm  RX {:>9.3}  RY {:>9.3}  RZ {:>9.3} deg",
            p.x, p.y, p.z, p.rx, p.ry, p.rz
        )
    };
    pose(out, "camera in hand", &f.params.hand_to_camera)?;
    let [px, py, pz] = f.params.pen_tip;
    writeln!(
        out,
        "{:<16} X {px:>9.3}  Y {py:>9.3}  Z {pz:>9.3} mm",
        "pen tip in hand"
    )?;
    pose(out, "tablet in base", &f.params.base_to_tablet)?;
    super::quality::write_noise(out, &f.noise)?;
    let r = &f.residuals;
    writeln!(
        out,
        "residuals (RMS): camera points {:.3} mm, touches {:.3} mm ({:.3} mm in the screen)",
        r.camera_rms_mm, r.touch_rms_mm, r.touch_plane_rms_mm
    )?;
    if let Some(g) = &f.gauge {
        writeln!(out, "NOTE: {g}")?;
    }
    for d in &f.downweighted {
        writeln!(
            out,
            "WARNING: {} is {:.1} sigma off; weighted {:.2} (a bad sample?)",
            d.at, d.sigmas, d.weight
        )?;
    }
    Ok(ExitCode::SUCCESS)
}

fn print_tables(
    out: &mut dyn Write,
    args: &Args,
    ds: &crate::dataset::Dataset,
    runs: &[Calibration],
    times: &[Duration],
) -> anyhow::Result<()> {
    let first = &runs[0];
    let model = first.settings.model;
    let title = match model.kind {
        ModelKind::Htm => "six-DoF (HTM) model",
        ModelKind::Dh if model.dh_compat => "DH model, paper-compatible touch compensation",
        ModelKind::Dh => "DH model",
        ModelKind::HtmDepth => "six-DoF model with a depth scale factor",
    };
    writeln!(
        out,
        "{}: {} landmarks, {title}, {}{}",
        args.dataset.display(),
        ds.landmarks.len(),
        if args.paper {
            "paper setting N = G = 10000"
        } else {
            "fast setting (DE + polish)"
        },
        match args.objective {
            ObjectiveArg::Paper => "",
            ObjectiveArg::Weighted => {
                ", weighted objective (stage 1 refined by weighted least squares; F1st is \
                 the paper's measure of it, not what it minimises)"
            }
        }
    )?;
    let header = |out: &mut dyn Write, what: &str| -> std::io::Result<()> {
        write!(out, "{what:<10} {:<5}", "unit")?;
        for r in runs {
            write!(out, " {:>10}", format!("seed {}", r.seed))?;
        }
        writeln!(out)
    };
    let row = |out: &mut dyn Write, name: &str, unit: &str, vals: &mut dyn Iterator<Item = f64>| {
        write!(out, "{name:<10} {unit:<5}")?;
        for v in vals {
            write!(out, " {v:>10.3}")?;
        }
        writeln!(out)
    };
    writeln!(out, "\nstage 1 (paper Tables 7/8)")?;
    header(out, "parameter")?;
    for (i, p) in model.params().iter().enumerate() {
        row(
            out,
            p.name,
            p.unit,
            &mut runs.iter().map(|r| r.stage1.vector[i]),
        )?;
    }
    if model.kind == ModelKind::Dh {
        // Flat directions: only these sums are identifiable.
        row(
            out,
            "t1c+gc",
            "deg",
            &mut runs.iter().map(|r| r.stage1.vector[0] + r.stage1.vector[4]),
        )?;
        row(
            out,
            "t1t+gt",
            "deg",
            &mut runs.iter().map(|r| r.stage1.vector[5] + r.stage1.vector[9]),
        )?;
    }
    row(
        out,
        "F1st",
        "mm",
        &mut runs.iter().map(|r| r.stage1.score.total),
    )?;
    row(out, "f1", "mm", &mut runs.iter().map(|r| r.stage1.score.f1))?;
    row(out, "f2", "mm", &mut runs.iter().map(|r| r.stage1.score.f2))?;
    write!(out, "{:<10} {:<5}", "evals", "")?;
    for r in runs {
        write!(out, " {:>10}", r.stage1.run.evaluations)?;
    }
    writeln!(out)?;
    if model.kind == ModelKind::Dh {
        writeln!(
            out,
            "(only t1c+gc and t1t+gt are identifiable; the split between them is arbitrary)"
        )?;
    }
    if first.stage2.is_some() {
        writeln!(out, "\nstage 2 (paper Tables 10/11)")?;
        header(out, "parameter")?;
        for (i, (name, unit)) in crate::calibration::stage2::STAGE2_PARAMS.iter().enumerate() {
            row(
                out,
                name,
                unit,
                &mut runs
                    .iter()
                    .filter_map(|r| r.stage2.as_ref().map(|s| s.parameters[i].value)),
            )?;
        }
        row(
            out,
            "F2nd",
            "mm",
            &mut runs
                .iter()
                .filter_map(|r| r.stage2.as_ref().map(|s| s.score.total)),
        )?;
        row(
            out,
            "f1",
            "mm",
            &mut runs
                .iter()
                .filter_map(|r| r.stage2.as_ref().map(|s| s.score.f1)),
        )?;
        row(
            out,
            "f2",
            "mm",
            &mut runs
                .iter()
                .filter_map(|r| r.stage2.as_ref().map(|s| s.score.f2)),
        )?;
    }
    write!(out, "{:<10} {:<5}", "time", "ms")?;
    for t in times {
        write!(out, " {:>10.2}", t.as_secs_f64() * 1e3)?;
    }
    writeln!(out)?;

    let k = first.mm_per_css_px;
    writeln!(
        out,
        "\nper-landmark residuals (seed {}), mm [tablet px]",
        first.seed
    )?;
    write!(out, "{:>4} {:>18} {:>18}", "id", "camera-tablet", "touch")?;
    if first.stage2.is_some() {
        write!(out, " {:>18} {:>18}", "camera-tablet 2", "touch 2")?;
    }
    writeln!(out)?;
    for (i, r) in first.stage1.residuals.iter().enumerate() {
        let cell = |mm: f64| format!("{mm:.3} [{:.2}]", mm / k);
        write!(
            out,
            "{:>4} {:>18} {:>18}",
            r.id,
            cell(r.camera_tablet_mm),
            cell(r.hand_mm)
        )?;
        if let Some(s2) = &first.stage2 {
            let q = &s2.residuals[i];
            write!(
                out,
                " {:>18} {:>18}",
                cell(q.camera_tablet_mm),
                cell(q.hand_mm)
            )?;
        }
        writeln!(out)?;
    }
    writeln!(
        out,
        "\npredicted touching error (mean f2 on the fitting landmarks)"
    )?;
    for r in runs {
        write!(
            out,
            "  seed {}: stage 1 {:.2} px = {:.3} mm",
            r.seed, r.touch_error_stage1.px, r.touch_error_stage1.mm
        )?;
        if let Some(t) = r.touch_error_stage2 {
            write!(out, ", stage 2 {:.2} px = {:.3} mm", t.px, t.mm)?;
        }
        writeln!(out)?;
    }
    Ok(())
}

/// `calibrate --compare`'s arguments as a `quality --compare` run.
fn compare_args(a: &Args) -> super::quality::Args {
    super::quality::Args {
        dataset: a.dataset.clone(),
        model: None,
        compare: true,
        dh_compat: a.dh_compat,
        seed: a.seeds.first().copied().unwrap_or(1),
        restarts: crate::calibration::quality::DEFAULT_RESTARTS,
        cold_refits: false,
        k_fold: None,
        map: None,
        json: a.json,
    }
}
