//! `tabletcal quality`: how good is a calibration? Fits a dataset and reports
//! the held-out (leave-one-out or k-fold) touching error, raw and corrected
//! for leverage into the expected error over the area, parameter standard
//! errors and correlations, the predicted touching-error map and
//! identifiability warnings; `--compare` fits every model and recommends one by
//! held-out error. The same comparison is `tabletcal calibrate --compare`.
//! On a version-2 dataset the default is the 3-D model's report
//! (`calibration::quality::rigid`): captures and touches held out together.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::EXIT_BAD_INPUT;
use crate::calibration::quality::compare::{self, Comparison};
use crate::calibration::quality::holdout::Scheme;
use crate::calibration::quality::rigid::{self as quality3d, CameraFolds, Quality3d};
use crate::calibration::quality::{self, DEFAULT_RESTARTS, Options, QualityReport};
use crate::calibration::rigid::Calibration3d;
use crate::calibration::{FitSettings, Model, ModelKind};
use crate::dataset::AnyDataset;

/// Arguments of `tabletcal quality`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The dataset file (tabletcal-dataset JSON, version 1 or 2, e.g.
    /// fixtures/sato2023.json).
    pub dataset: PathBuf,
    /// The model: htm (six-DoF, the paper's default), dh, htm-depth (six-DoF
    /// with a depth scale factor), or htm3d (the 3-D model on every capture
    /// and touch; the default for a version-2 dataset, htm for version 1).
    #[arg(long, value_parser = parse_model)]
    pub model: Option<QualityModel>,
    /// Fit every model (htm, dh, htm-depth, each with and without stage 2) and
    /// rank them by held-out touching error, with a recommendation.
    #[arg(long)]
    pub compare: bool,
    /// DH only: the paper's touch-compensation quirk (Table 8's F¹ = 7.10).
    #[arg(long)]
    pub dh_compat: bool,
    /// DE seed of the first fit; each fit also tries the next seeds (--restarts).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Seeds of the fit on all landmarks, and of a held-out refit that
    /// landed away from it (the best is kept; guards against local minima).
    #[arg(long, default_value_t = DEFAULT_RESTARTS)]
    pub restarts: usize,
    /// Refit each fold from scratch (the best of --restarts DE seeds)
    /// instead of from the fit on all landmarks. By default a refit starts
    /// from that fit and restarts DE only where it lands elsewhere: the
    /// refits about four times faster, the same optimum on six-DoF and
    /// depth-scale data.
    #[arg(long)]
    pub cold_refits: bool,
    /// Hold out folds of a k-fold split instead of one landmark at a time
    /// (default: leave-one-out up to 16 landmarks, 8-fold above).
    #[arg(long, value_name = "K")]
    pub k_fold: Option<usize>,
    /// Write the predicted touching-error map (stage 1) as SVG to this file
    /// (with --compare: the recommended model's map).
    #[arg(long, value_name = "FILE.svg")]
    pub map: Option<PathBuf>,
    /// Print the report as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Which model's report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QualityModel {
    /// One of the paper's planar models (the first capture only).
    Planar(ModelKind),
    /// The 3-D model.
    Htm3d,
}

fn parse_model(s: &str) -> Result<QualityModel, String> {
    match s {
        "htm" => Ok(QualityModel::Planar(ModelKind::Htm)),
        "dh" => Ok(QualityModel::Planar(ModelKind::Dh)),
        "htm-depth" => Ok(QualityModel::Planar(ModelKind::HtmDepth)),
        "htm3d" => Ok(QualityModel::Htm3d),
        _ => Err(format!(
            "unknown model {s:?}: use htm, dh, htm-depth or htm3d"
        )),
    }
}

/// The options the arguments ask for.
fn options(args: &Args) -> Result<Options, String> {
    if args.restarts == 0 {
        return Err("--restarts must be at least 1".into());
    }
    let scheme = match args.k_fold {
        None => None,
        Some(k) if k >= 2 => Some(Scheme::KFold { k, seed: args.seed }),
        Some(k) => return Err(format!("--k-fold must be at least 2, got {k}")),
    };
    Ok(Options {
        scheme,
        restarts: args.restarts,
        warm_start: !args.cold_refits,
        ..Options::default()
    })
}

/// Runs `tabletcal quality` (and `calibrate --compare`).
pub fn run(args: &Args, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let any = match crate::dataset::load_any(&args.dataset) {
        Ok(d) => d,
        Err(err) => {
            eprintln!("tabletcal: error: {}: {err}", args.dataset.display());
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    let choice = args
        .model
        .unwrap_or(if any.version() >= 2 && !args.compare {
            QualityModel::Htm3d
        } else {
            QualityModel::Planar(ModelKind::Htm)
        });
    let kind = match choice {
        QualityModel::Htm3d => return run_3d(args, &any, out),
        QualityModel::Planar(kind) => kind,
    };
    let ds = match any.planar() {
        Ok(ds) => ds,
        Err(err) => {
            eprintln!("tabletcal: error: {}: {err}", args.dataset.display());
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    let opts = match options(args) {
        Ok(o) => o,
        Err(msg) => {
            eprintln!("tabletcal: error: {msg}");
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    let problem = ds.problem();
    let model = Model {
        kind,
        dh_compat: args.dh_compat,
    };
    let mut base = FitSettings::fast(model, args.seed);
    base.stage2_bounds = ds.stage2_bounds();
    let bounds_for = |kind: ModelKind| ds.stage1_bounds(kind, false);
    let result = if args.compare {
        let mut models = compare::default_models();
        for m in &mut models {
            m.dh_compat = m.kind == ModelKind::Dh && args.dh_compat;
        }
        compare::compare(&problem, &ds.intrinsics, &base, &models, &bounds_for, &opts)
            .map(Output::Compare)
    } else {
        base.bounds = bounds_for(model.kind);
        quality::assess(&problem, &ds.intrinsics, &base, &opts)
            .map(|(_, r)| Output::One(Box::new(r)))
    };
    let output = match result {
        Ok(o) => o,
        Err(err) => {
            eprintln!("tabletcal: error: {}: {err}", args.dataset.display());
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    if let Some(path) = &args.map {
        let (report, title) = match &output {
            Output::One(r) => (
                r.as_ref(),
                format!("{}: {}", args.dataset.display(), r.model),
            ),
            Output::Compare(c) => {
                let name = &c.ranking[c.recommended].model;
                let r = c
                    .reports
                    .iter()
                    .find(|r| &r.model == name)
                    .expect("the recommended model was fitted");
                (
                    r,
                    format!("{}: {} (recommended)", args.dataset.display(), r.model),
                )
            }
        };
        if let Some(m) = &report.map {
            std::fs::write(path, crate::plots::error_map::svg(m, &title))
                .with_context(|| format!("cannot write the map to {}", path.display()))?;
        }
    }
    match &output {
        Output::One(r) if args.json => serde_json::to_writer_pretty(&mut *out, r)?,
        Output::Compare(c) if args.json => serde_json::to_writer_pretty(&mut *out, c)?,
        Output::One(r) => write_report(out, r)?,
        Output::Compare(c) => write_comparison(out, c)?,
    }
    writeln!(out)?;
    Ok(ExitCode::SUCCESS)
}

/// The 3-D model's report (`--model htm3d`, the default on version 2).
fn run_3d(args: &Args, any: &AnyDataset, out: &mut dyn Write) -> anyhow::Result<ExitCode> {
    let refused = [
        (args.compare, "--compare ranks the planar models"),
        (args.dh_compat, "--dh-compat applies to --model dh"),
        (
            args.cold_refits,
            "--cold-refits applies to the planar models",
        ),
        (
            args.k_fold.is_some(),
            "--k-fold applies to the planar models",
        ),
        (
            args.map.is_some(),
            "--map draws the planar models' error map",
        ),
    ];
    if let Some((_, why)) = refused.iter().find(|(on, _)| *on) {
        eprintln!(
            "tabletcal: error: {why}; the 3-D model (htm3d) holds captures and touches out by \
             itself (give --model htm for the paper's)"
        );
        return Ok(ExitCode::from(EXIT_BAD_INPUT));
    }
    let ds = any.to_v2();
    let started = std::time::Instant::now();
    let report = Calibration3d::of(&ds, args.seed)
        .map_err(|e| e.to_string())
        .and_then(|cal| {
            quality3d::assess(&ds, &cal.fit)
                .map(|q| (cal, q))
                .map_err(|e| e.to_string())
        });
    let (cal, q) = match report {
        Ok(r) => r,
        Err(err) => {
            eprintln!("tabletcal: error: {}: {err}", args.dataset.display());
            return Ok(ExitCode::from(EXIT_BAD_INPUT));
        }
    };
    let took = started.elapsed();
    if args.json {
        serde_json::to_writer_pretty(&mut *out, &q)?;
        writeln!(out)?;
        return Ok(ExitCode::SUCCESS);
    }
    write_report_3d(out, &cal, &q)?;
    writeln!(out, "(fit and report {:.0} ms)", took.as_secs_f64() * 1e3)?;
    Ok(ExitCode::SUCCESS)
}

/// The text report of the 3-D model.
pub fn write_report_3d(
    out: &mut dyn Write,
    cal: &Calibration3d,
    q: &Quality3d,
) -> std::io::Result<()> {
    writeln!(
        out,
        "calibration quality: model htm3d, {} captures, {} camera points, {} touches",
        q.captures, q.camera_points, q.touches
    )?;
    let folds = match q.camera_folds {
        CameraFolds::Captures { k } => format!("each of the {k} captures"),
        CameraFolds::Landmarks { k } => format!("landmarks in {k} folds (fewer than 3 captures)"),
    };
    writeln!(
        out,
        "held out: {folds}, with touches in {} folds; {} refits",
        q.touch_folds, q.refits
    )?;
    writeln!(
        out,
        "expected touching error (seen and touched from poses the fit did not use): {:.3} mm \
         (in-sample {:.3} mm)",
        q.expected_touch_error_mm, q.in_sample_touch_error_mm
    )?;
    writeln!(
        out,
        "held-out RMS: camera points {:.3} mm, touches {:.3} mm (touch noise {:.3} mm per axis \
         taken out)",
        q.held_out_camera_rms_mm, q.held_out_touch_rms_mm, q.touch_noise_mm
    )?;
    for c in &q.per_capture {
        writeln!(
            out,
            "  captures[{}]: {} landmarks, held out {:.3} mm",
            c.capture, c.landmarks, c.camera_mean_mm
        )?;
    }
    write_noise(out, &cal.fit.noise)?;
    if !q.uncertainty.is_empty() {
        writeln!(out, "standard errors (1σ):")?;
        for s in &q.uncertainty {
            writeln!(out, "  {:<26} {:.4} {}", s.parameter, s.stderr, s.unit)?;
        }
    }
    for c in &q.correlations {
        writeln!(
            out,
            "correlation {} – {}: {:+.3}",
            c.between[0], c.between[1], c.r
        )?;
    }
    if q.warnings.is_empty() {
        writeln!(out, "warnings: none")?;
    }
    for w in &q.warnings {
        writeln!(out, "warning ({}): {}", w.code, w.message)?;
    }
    Ok(())
}

/// The 3-D fit's noise estimates in one line.
pub(super) fn write_noise(
    out: &mut dyn Write,
    n: &crate::calibration::rigid::NoiseLevels,
) -> std::io::Result<()> {
    writeln!(
        out,
        "noise (estimated): blob {:.3} px, depth {:.3} mm, touch {:.3} mm in the screen, {:.3} mm \
         along its normal",
        n.pixel, n.depth_mm, n.touch_plane_mm, n.touch_normal_mm
    )
}

enum Output {
    One(Box<QualityReport>),
    Compare(Comparison),
}

fn opt(v: Option<f64>, prec: usize) -> String {
    v.map_or("-".into(), |v| format!("{v:.prec$}"))
}

/// The text report of one model.
pub fn write_report(out: &mut dyn Write, r: &QualityReport) -> std::io::Result<()> {
    let h = &r.hold_out;
    writeln!(
        out,
        "calibration quality: model {}{}, {} landmarks",
        r.model,
        if r.dh_compat {
            " (paper compatibility)"
        } else {
            ""
        },
        r.landmarks
    )?;
    writeln!(
        out,
        "fit on all landmarks (in-sample): F¹ {:.4} mm (f1 {:.4}, f2 {:.4}){}",
        r.stage1.total,
        r.stage1.f1,
        r.stage1.f2,
        r.stage2.map_or(String::new(), |s| format!(
            "; stage 2 F² {:.4} mm (f1 {:.4}, f2 {:.4})",
            s.total, s.f1, s.f2
        ))
    )?;
    let scheme = match h.scheme {
        Scheme::LeaveOneOut => "leave-one-out".to_string(),
        Scheme::KFold { k, .. } => format!("{k}-fold"),
    };
    writeln!(
        out,
        "\nheld-out touching error ({scheme}: {} refits in {:.3} s, {}; fit on all {:.3} s)",
        h.folds,
        h.seconds,
        match h.restarted() {
            0 => "all warm from the fit on all landmarks".to_string(),
            n if n == h.folds => "all from scratch".to_string(),
            n => format!("{n} restarted from scratch (the warm refit landed elsewhere)"),
        },
        r.timings.fit
    )?;
    writeln!(
        out,
        "  {:>4}  {:>10} {:>8}  {:>12} {:>8}",
        "id", "stage 1 mm", "px", "stage 1+2 mm", "px"
    )?;
    let k = r.mm_per_css_px;
    for l in &h.landmarks {
        writeln!(
            out,
            "  {:>4}  {:>10.3} {:>8.2}  {:>12} {:>8}",
            l.id,
            l.stage1_mm,
            l.stage1_mm / k,
            opt(l.stage2_mm, 3),
            opt(l.stage2_mm.map(|e| e / k), 2)
        )?;
    }
    writeln!(
        out,
        "  {:>4}  {:>10.3} {:>8.2}  {:>12} {:>8}   (± {:.3} mm standard error of the mean)",
        "mean",
        h.stage1.mm,
        h.stage1.px,
        opt(h.stage2.map(|s| s.mm), 3),
        opt(h.stage2.map(|s| s.px), 2),
        h.stage1.se_mm
    )?;
    writeln!(
        out,
        "  {:>4}  {:>10.3} {:>8.2}  {:>12} {:>8}   (in-sample f2: what the fit claims on its own landmarks)",
        "fit",
        h.in_sample_stage1_mm,
        h.in_sample_stage1_mm / k,
        opt(h.in_sample_stage2_mm, 3),
        opt(h.in_sample_stage2_mm.map(|e| e / k), 2)
    )?;
    let x = &r.expected;
    writeln!(
        out,
        "\nexpected touching error over the calibrated area (held-out errors rescaled for \
         leverage; {:.3} s)",
        x.seconds
    )?;
    for (name, a) in [("cells", &x.cells), ("hull", &x.hull)] {
        writeln!(
            out,
            "  {name:>5}  {:>10.3} {:>8.2}  {:>12} {:>8}   (leverage: area {:.2}, held out {:.2}; \
             sandwich alone {:.3} mm)",
            a.stage1.mm,
            a.stage1.px,
            opt(a.stage2.map(|s| s.mm), 3),
            opt(a.stage2.map(|s| s.px), 2),
            a.leverage.area1,
            a.leverage.held_out1,
            a.leverage.predicted1_mm
        )?;
    }
    writeln!(
        out,
        "  (cells: the landmarks' box widened by half a spacing; hull: the area the target \
         endpoint accepts)"
    )?;
    let u = &r.stage1_uncertainty;
    writeln!(
        out,
        "\nstage-1 parameters, 1σ standard errors (Jacobian sandwich at the optimum)"
    )?;
    for p in &u.parameters {
        writeln!(
            out,
            "  {:>4} {:>10.4} {:<3} ± {:>9}   bounds [{}, {}]{}",
            p.name,
            p.value,
            p.unit,
            opt(p.se, 4),
            p.bounds[0],
            p.bounds[1],
            if p.at_bound { "  AT BOUND" } else { "" }
        )?;
    }
    let mut strong = Vec::new();
    for i in 0..u.parameters.len() {
        for j in i + 1..u.parameters.len() {
            let Some(c) = u.correlation[i][j] else {
                continue;
            };
            if c.abs() > 0.9 {
                strong.push(format!(
                    "{}–{} {c:+.3}",
                    u.parameters[i].name, u.parameters[j].name
                ));
            }
        }
    }
    if !strong.is_empty() {
        writeln!(
            out,
            "  strong correlations (|r| > 0.9): {}",
            strong.join(", ")
        )?;
    }
    writeln!(
        out,
        "  residual σ per axis: camera–tablet {:.3} mm, hand {:.3} mm; their correlation {:+.2}",
        u.sigma_f1_mm, u.sigma_f2_mm, u.rho
    )?;
    if let Some(u2) = &r.stage2_uncertainty {
        let s: Vec<String> = u2
            .parameters
            .iter()
            .map(|p| format!("{} {:.4}±{}", p.name, p.value, opt(p.se, 4)))
            .collect();
        writeln!(out, "stage-2 parameters (stage 1 fixed): {}", s.join(", "))?;
    }
    if let Some(m) = &r.map {
        writeln!(
            out,
            "\npredicted touching error (stage 1) over the tablet: {:.3} mm mean at the landmarks, \
             {:.3} mm worst on the map, {:.3} mm noise floor (write it with --map FILE.svg)",
            m.mean_at_landmarks_mm,
            m.max_mm(),
            m.floor_mm
        )?;
    }
    writeln!(out, "\nwarnings")?;
    if r.warnings.is_empty() {
        writeln!(out, "  none")?;
    }
    for w in &r.warnings {
        let tag = if w.known { "known" } else { "WARNING" };
        writeln!(out, "  [{tag}] {}", w.message)?;
    }
    Ok(())
}

/// The text report of a comparison.
pub fn write_comparison(out: &mut dyn Write, c: &Comparison) -> std::io::Result<()> {
    writeln!(
        out,
        "model comparison, ranked by held-out touching error ({:.2} s)",
        c.seconds
    )?;
    writeln!(
        out,
        "  {:<2} {:<20} {:>6} {:>10} {:>12} {:>18} {:>8}",
        "#", "candidate", "params", "fitness", "in-sample", "held-out mm", "px"
    )?;
    for (i, k) in c.ranking.iter().enumerate() {
        writeln!(
            out,
            "  {:<2} {:<20} {:>6} {:>10.4} {:>12.3} {:>10.3} ± {:<5.3} {:>8.2}{}",
            i + 1,
            k.name,
            k.parameters,
            k.fitness,
            k.in_sample_mm,
            k.held_out.mm,
            k.held_out.se_mm,
            k.held_out.px,
            if i == c.recommended {
                "  ← recommended"
            } else {
                ""
            }
        )?;
    }
    writeln!(out, "\nrecommendation: {}", c.reason)?;
    for r in &c.reports {
        let problems: Vec<&str> = r.problems().map(|w| w.message.as_str()).collect();
        if !problems.is_empty() {
            writeln!(out, "\n{} warnings:", r.model)?;
            for p in problems {
                writeln!(out, "  - {p}")?;
            }
        }
    }
    Ok(())
}
