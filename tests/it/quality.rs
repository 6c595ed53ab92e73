//! Calibration quality: held-out error against refits done by hand,
//! the held-out estimate and the standard errors against simulated cells with
//! known truth, the identifiability warnings on purpose-built bad datasets, and
//! the `tabletcal quality` command line.

use std::process::ExitCode;

use clap::Parser;
use harness::cells::paper;
use harness::{cli, fixture};
use protocol::layout::{GridOrder, Layout};
use tabletcal::calibration::quality::compare::Comparison;
use tabletcal::calibration::quality::holdout::{self, Scheme};
use tabletcal::calibration::quality::warnings::WarningKind;
use tabletcal::calibration::quality::{self, DEFAULT_RESTARTS, Options, QualityReport};
use tabletcal::calibration::{
    Calibration, FitSettings, HandOrientation, Model, ModelKind, calibrate,
};
use tabletcal::cli::{Cli, EXIT_BAD_INPUT};
use tabletcal::dataset::Dataset;
use tabletcal::numeric::Gaussian;
use tabletcal::sim::cell::Cell;
use tabletcal::sim::synth::{self, Noise};

fn settings(ds: &Dataset, kind: ModelKind) -> FitSettings {
    let model = Model {
        kind,
        dh_compat: false,
    };
    harness::cells::settings(ds, model, 1)
}

/// The best of `DEFAULT_RESTARTS` consecutive seeds, written out here rather
/// than taken from the quality module.
fn refit_by_hand(ds: &Dataset, s: &FitSettings) -> Calibration {
    let mut best: Option<Calibration> = None;
    for r in 0..DEFAULT_RESTARTS as u64 {
        let mut s = s.clone();
        s.stage1.seed += r;
        s.stage2.seed += r;
        s.bounds = ds.stage1_bounds(s.model.kind, false);
        let c = calibrate(&ds.problem(), &ds.intrinsics, &s, &mut |_| {
            std::ops::ControlFlow::Continue(())
        })
        .expect("refit");
        if best
            .as_ref()
            .is_none_or(|b| c.stage1.score.total < b.stage1.score.total)
        {
            best = Some(c);
        }
    }
    best.unwrap()
}

fn assess(ds: &Dataset, kind: ModelKind) -> QualityReport {
    let s = settings(ds, kind);
    let (_, r) = quality::assess(&ds.problem(), &ds.intrinsics, &s, &Options::default())
        .expect("quality report");
    r
}

/// Leave-one-out on the paper's data for each model, cold refits (each the
/// best of four seeds), checked against refits on datasets with one landmark
/// deleted, the hand target from `Calibration::hand_target` (pixels, depth,
/// DENSO orientation) and the touch compensation of Eq. 20 computed here.
#[test]
fn paper_loo_matches_refits_by_hand() {
    let ds = paper();
    let k = ds.screen.mm_per_css_px();
    let cold = Options {
        warm_start: false,
        ..Options::default()
    };
    for kind in [ModelKind::Htm, ModelKind::Dh, ModelKind::HtmDepth] {
        let s = settings(&ds, kind);
        let (_, r) = quality::assess(&ds.problem(), &ds.intrinsics, &s, &cold).unwrap();
        assert_eq!(r.hold_out.scheme, Scheme::LeaveOneOut);
        assert_eq!(r.hold_out.landmarks.len(), 9);
        let mut sum1 = 0.0;
        for (m, l) in ds.landmarks.iter().enumerate() {
            let mut sub = ds.clone();
            sub.landmarks.remove(m);
            let c = refit_by_hand(&sub, &settings(&sub, kind));
            let o = HandOrientation::Denso([l.touch.hand.rx, l.touch.hand.ry, l.touch.hand.rz]);
            let t = &c.stage1.kinematics.tablet;
            let (dx, dy) = (k * l.touch.delta.dx, k * l.touch.delta.dy);
            let comp = [
                l.touch.hand.x - (t[0][0] * dx + t[0][1] * dy),
                l.touch.hand.y - (t[1][0] * dx + t[1][1] * dy),
            ];
            let h1 = c.hand_target_stage1(l.image.u, l.image.v, l.depth_mm, &o);
            let h2 = c.hand_target(l.image.u, l.image.v, l.depth_mm, &o);
            let e1 = (h1[0] - comp[0]).hypot(h1[1] - comp[1]);
            let e2 = (h2[0] - comp[0]).hypot(h2[1] - comp[1]);
            let got = &r.hold_out.landmarks[m];
            assert_eq!(got.id, l.id);
            assert!(
                (got.stage1_mm - e1).abs() < 1e-9,
                "{kind:?} landmark {m}: {} vs {e1}",
                got.stage1_mm
            );
            assert!(
                (got.stage2_mm.unwrap() - e2).abs() < 1e-9,
                "{kind:?} landmark {m}: {:?} vs {e2}",
                got.stage2_mm
            );
            sum1 += e1;
        }
        assert!((r.hold_out.stage1.mm - sum1 / 9.0).abs() < 1e-9);
        assert!((r.hold_out.stage1.px - sum1 / 9.0 / k).abs() < 1e-6);
        // Held out, every model misses by more than it claims on its own landmarks.
        assert!(r.hold_out.stage1.mm > r.stage1.f2, "{kind:?}");
        println!(
            "paper {}: F1 {:.4}, in-sample f2 {:.3} mm, LOO stage 1 {:.3} mm ({:.2} px), \
             stage 1+2 {:.3} mm; {} refits in {:.2} s",
            r.model,
            r.stage1.total,
            r.stage1.f2,
            r.hold_out.stage1.mm,
            r.hold_out.stage1.px,
            r.hold_out.stage2.unwrap().mm,
            r.hold_out.folds,
            r.hold_out.seconds
        );
        match kind {
            // F¹ 1.674 is the paper's Table 7. The held-out 1.392 / 1.251 mm
            // are README's figures: regression pins of this code's own output
            // (the fit is deterministic), not independent truths.
            ModelKind::Htm => {
                assert!((r.stage1.total - 1.674).abs() < 0.002);
                assert!((r.hold_out.stage1.mm - 1.392).abs() < 0.001);
                assert!((r.hold_out.stage2.unwrap().mm - 1.251).abs() < 0.001);
            }
            // One extra parameter: F¹ 1.674 → ≈ 0.89, with x_c at its bound
            // (a regression pin of this code's output; the paper has no
            // depth-scale model).
            ModelKind::HtmDepth => {
                assert!((r.stage1.total - 0.889).abs() < 0.003, "{}", r.stage1.total);
                assert!(r.stage1_uncertainty.get("xc").unwrap().at_bound);
                assert!(
                    r.problems()
                        .any(|w| w.kind == WarningKind::AtBound && w.parameters == ["xc"])
                );
            }
            // DH without the compatibility switch: a regression pin (the
            // paper's DH figure needs `--dh-compat`, tested with the tables).
            ModelKind::Dh => assert!((r.stage1.total - 7.47).abs() < 0.01),
        }
    }
}

/// The paper's dataset with the default model: only the known symmetries.
#[test]
fn paper_warnings_are_only_the_known_symmetries() {
    let ds = paper();
    let r = assess(&ds, ModelKind::Htm);
    let problems: Vec<&str> = r.problems().map(|w| w.message.as_str()).collect();
    assert!(problems.is_empty(), "{problems:#?}");
    assert!(
        r.warnings
            .iter()
            .any(|w| w.kind == WarningKind::SignSymmetry && w.known)
    );
    // DH: the two sums are reported as known flat directions, with their SE.
    let r = assess(&ds, ModelKind::Dh);
    let flat: Vec<_> = r
        .warnings
        .iter()
        .filter(|w| w.kind == WarningKind::FlatDirection && w.known)
        .collect();
    assert_eq!(flat.len(), 2, "{:#?}", r.warnings);
    assert!(flat[0].message.contains("t1c + gc") && flat[1].message.contains("t1t + gt"));
    assert!(
        !r.warnings
            .iter()
            .any(|w| w.kind == WarningKind::FlatDirection && !w.known),
        "{:#?}",
        r.warnings
    );
    let u = &r.stage1_uncertainty;
    assert!(u.get("t1c").unwrap().se.is_none() && u.get("gc").unwrap().se.is_none());
    assert!(u.combination_se(&[("t1c", 1.0), ("gc", 1.0)]).unwrap() < 5.0);
}

#[test]
fn a_parameter_forced_to_its_bound_is_reported() {
    let mut ds = paper();
    // The six-DoF optimum has x_c ≈ −2 mm: forbid negative values.
    ds.bounds
        .as_mut()
        .unwrap()
        .htm
        .insert("xc".into(), [0.0, 20.0]);
    let r = assess(&ds, ModelKind::Htm);
    let w: Vec<_> = r
        .problems()
        .filter(|w| w.kind == WarningKind::AtBound)
        .collect();
    assert_eq!(w.len(), 1, "{:#?}", r.warnings);
    assert_eq!(w[0].parameters, ["xc"]);
    assert!(w[0].message.contains("lower bound 0"), "{}", w[0].message);
}

#[test]
fn touches_at_one_hand_yaw_are_reported() {
    let cell = Cell::paper();
    let mut g = Gaussian::new(11);
    let mut ds = synth::dataset(&cell, &Noise::DEFAULT, 11);
    ds.landmarks = cell
        .layout
        .landmarks
        .iter()
        .map(|l| synth::landmark(&cell, l.id, (l.x, l.y), 30.0, &Noise::DEFAULT, &mut g).unwrap())
        .collect();
    let r = assess(&ds, ModelKind::Htm);
    let kinds: Vec<WarningKind> = r.problems().map(|w| w.kind).collect();
    assert!(
        kinds.contains(&WarningKind::LittleHandRotation),
        "{:#?}",
        r.warnings
    );
    // And the fit itself shows it: the pen offset trades off against the rest.
    assert!(
        r.problems().any(|w| matches!(
            w.kind,
            WarningKind::FlatDirection | WarningKind::PoorlyDetermined
        ) && w.parameters.iter().any(|p| p == "xp" || p == "yp")),
        "{:#?}",
        r.warnings
    );
    // The same cell with the paper's yaw schedule raises neither.
    let r = assess(&synth::dataset(&cell, &Noise::DEFAULT, 11), ModelKind::Htm);
    assert!(r.problems().next().is_none(), "{:#?}", r.warnings);
}

#[test]
fn landmarks_close_together_are_reported() {
    let mut cell = Cell::paper();
    let mut layout = Layout::paper();
    // Landmark 8 moved to 10 CSS px (1.9 mm) from landmark 7.
    layout.landmarks[8].x = layout.landmarks[7].x + 10.0;
    layout.landmarks[8].y = layout.landmarks[7].y;
    cell.layout = layout;
    let ds = synth::dataset(&cell, &Noise::DEFAULT, 3);
    let w = quality::warnings::data_warnings(&ds.problem(), &Default::default());
    assert_eq!(w.len(), 1, "{w:#?}");
    assert_eq!(w[0].kind, WarningKind::LandmarksClose);
    assert!(
        w[0].message.contains("landmarks 7 and 8"),
        "{}",
        w[0].message
    );
}

/// Mean held-out estimates against the mean true error on fresh landmarks,
/// over several noise seeds.
#[derive(Debug, Default)]
struct Tracking {
    cells: usize,
    /// Raw leave-one-out, stage 1 and 1 + 2, mm.
    raw: [f64; 2],
    /// Corrected over the cells area, stage 1 and 1 + 2, mm.
    cells_area: [f64; 2],
    /// Corrected over the hull, stage 1 and 1 + 2, mm.
    hull_area: [f64; 2],
    /// The sandwich-only prediction over the cells area, stage 1, mm.
    predicted: f64,
    /// True mean error on fresh landmarks over the cells area, stage 1 and 1 + 2.
    truth_cells: [f64; 2],
    /// The same over the hull.
    truth_hull: [f64; 2],
    refit_seconds: f64,
    correction_seconds: f64,
}

impl Tracking {
    fn print(&self, name: &str) {
        let r = |a: f64, b: f64| a / b;
        println!(
            "{name}, {} cells: true {:.3} mm (hull {:.3}); stage 1 ratios to the truth: raw LOO {:.3}, \
             corrected over the cells {:.3}, over the hull {:.3} (vs hull truth), sandwich-only {:.3}; \
             stage 1+2: raw {:.3}, corrected {:.3}, hull {:.3}; LOO refits {:.2} s, corrections {:.4} s",
            self.cells,
            self.truth_cells[0],
            self.truth_hull[0],
            r(self.raw[0], self.truth_cells[0]),
            r(self.cells_area[0], self.truth_cells[0]),
            r(self.hull_area[0], self.truth_hull[0]),
            r(self.predicted, self.truth_cells[0]),
            r(self.raw[1], self.truth_cells[1]),
            r(self.cells_area[1], self.truth_cells[1]),
            r(self.hull_area[1], self.truth_hull[1]),
            self.refit_seconds,
            self.correction_seconds,
        );
    }
}

/// Fresh landmarks drawn uniformly over the area the layout samples (or its
/// hull), random hand yaw in [−90°, 90°], the same noise.
fn loo_vs_truth(cell: &Cell, seeds: std::ops::Range<u64>) -> Tracking {
    let noise = Noise::DEFAULT;
    let fresh_cells = synth::fresh_observations(cell, synth::layout_area(cell), &noise, 400, 77);
    let fresh_hull = synth::fresh_observations(cell, synth::layout_hull_box(cell), &noise, 400, 78);
    let mut t = Tracking::default();
    let n = (seeds.end - seeds.start) as f64;
    let mean_true = |c: &Calibration, fresh: &[tabletcal::calibration::model::Observation]| {
        let mut e = [0.0; 2];
        for o in fresh {
            let (e1, e2) = holdout::prediction_error(c, o);
            let e2 = e2.expect("stage 2 ran");
            e[0] += e1[0].hypot(e1[1]) / fresh.len() as f64;
            e[1] += e2[0].hypot(e2[1]) / fresh.len() as f64;
        }
        e
    };
    for seed in seeds {
        let ds = synth::dataset(cell, &noise, seed);
        let opts = Options {
            map_grid: None,
            ..Options::default()
        };
        let (c, r) = quality::assess(
            &ds.problem(),
            &ds.intrinsics,
            &FitSettings::fast(Model::HTM, 1),
            &opts,
        )
        .unwrap();
        let (tc, th) = (mean_true(&c, &fresh_cells), mean_true(&c, &fresh_hull));
        let (x, h) = (&r.expected.cells, &r.expected.hull);
        for s in 0..2 {
            t.truth_cells[s] += tc[s] / n;
            t.truth_hull[s] += th[s] / n;
        }
        t.raw[0] += r.hold_out.stage1.mm / n;
        t.raw[1] += r.hold_out.stage2.unwrap().mm / n;
        t.cells_area[0] += x.stage1.mm / n;
        t.cells_area[1] += x.stage2.unwrap().mm / n;
        t.hull_area[0] += h.stage1.mm / n;
        t.hull_area[1] += h.stage2.unwrap().mm / n;
        t.predicted += x.leverage.predicted1_mm / n;
        t.refit_seconds += r.hold_out.seconds;
        t.correction_seconds += r.expected.seconds;
        t.cells += 1;
    }
    t
}

/// Issue 8's acceptance: the expected error over the area (leave-one-out
/// corrected for leverage) is within 20 % of the true error on fresh
/// landmarks, on the paper's 3×3 layout (36 cells) and on a 4×4 one (24
/// cells). Twelve cells are too few to judge a bias: over five sets of
/// twelve 3×3 cells the corrected ratio ranged 0.89–1.13 and the raw
/// leave-one-out 0.89–1.14, so the earlier "LOO overstates on 3×3" (1.14–1.26
/// on single sets of twelve) was mostly the spread between sets.
#[test]
fn loo_tracks_the_true_error_on_simulated_cells() {
    let mut cell = Cell::paper();
    cell.layout = Layout::even_grid(4, 4, (400.0, 1040.0), (150.0, 550.0), GridOrder::Snake);
    let t4 = loo_vs_truth(&cell, 100..124);
    t4.print("4x4");
    let t3 = loo_vs_truth(&Cell::paper(), 200..236);
    t3.print("3x3");
    for (name, t, cells) in [("4x4", &t4, 24), ("3x3", &t3, 36)] {
        assert_eq!(t.cells, cells);
        let c = t.cells_area[0] / t.truth_cells[0];
        assert!((c - 1.0).abs() < 0.2, "{name}: corrected/true {c}");
        // The raw leave-one-out, and the version over the hull against
        // fresh landmarks inside the hull.
        let raw = t.raw[0] / t.truth_cells[0];
        assert!((raw - 1.0).abs() < 0.2, "{name}: raw LOO/true {raw}");
        // Measured 0.99 (4×4) and 1.17 (3×3): a looser bound for this one.
        let h = t.hull_area[0] / t.truth_hull[0];
        assert!((h - 1.0).abs() < 0.25, "{name}: hull corrected/true {h}");
        let p = t.predicted / t.truth_cells[0];
        assert!((p - 1.0).abs() < 0.2, "{name}: sandwich-only/true {p}");
        // Stage 1 + 2 as well.
        let c2 = t.cells_area[1] / t.truth_cells[1];
        assert!(
            (c2 - 1.0).abs() < 0.2,
            "{name}: stage 1+2 corrected/true {c2}"
        );
    }
}

#[test]
fn standard_errors_cover_the_truth_at_their_nominal_rate() {
    let started = std::time::Instant::now();
    let (mut in1, mut in2, mut total) = (0usize, 0usize, 0usize);
    let cells = 100;
    for seed in 0..cells {
        // Each cell a little different from the paper's.
        let (cell, p) = harness::cells::varied_cell(5000 + seed);
        let ds = synth::dataset(&cell, &Noise::DEFAULT, 9000 + seed);
        let problem = ds.problem();
        let mut s = FitSettings::fast(Model::HTM, 1);
        s.run_stage2 = false;
        let c = holdout::fit_best(&problem, &ds.intrinsics, &s, DEFAULT_RESTARTS).unwrap();
        let (u, _) = quality::uncertainties(&problem, &c);
        let truth = [
            p.xc, p.yc, p.ac, p.bc, p.gc, p.xp, p.yp, p.at, p.bt, p.gt, p.xt, p.yt,
        ];
        let mut v = c.stage1.vector.clone();
        // The (α_t, β_t) sign symmetry: compare on the truth's branch.
        if (v[8] > 0.0) != (truth[8] > 0.0) {
            v[7] = -v[7];
            v[8] = -v[8];
        }
        for (j, q) in u.parameters.iter().enumerate() {
            let (Some(se), false) = (q.se, q.at_bound) else {
                continue;
            };
            let d = (v[j] - truth[j]).abs();
            total += 1;
            in1 += usize::from(d <= se);
            in2 += usize::from(d <= 2.0 * se);
        }
    }
    let (c1, c2) = (in1 as f64 / total as f64, in2 as f64 / total as f64);
    println!(
        "{cells} cells, {total} parameter estimates: {:.1} % within 1σ, {:.1} % within 2σ ({:.2} s)",
        100.0 * c1,
        100.0 * c2,
        started.elapsed().as_secs_f64()
    );
    assert!(total > 1000);
    assert!((0.58..0.78).contains(&c1), "1σ coverage {c1}");
    assert!((0.90..0.99).contains(&c2), "2σ coverage {c2}");
}

#[test]
fn quality_command_prints_json_and_writes_the_map() {
    let data = fixture("sato2023.json");
    let map = std::env::temp_dir().join(format!("tabletcal-quality-{}.svg", std::process::id()));
    let (code, out) = cli(&[
        "quality",
        data.to_str().unwrap(),
        "--json",
        "--map",
        map.to_str().unwrap(),
    ]);
    assert_eq!(code, ExitCode::SUCCESS);
    let r: QualityReport = serde_json::from_str(&out).expect("the JSON is a report");
    assert_eq!(r.model, "htm");
    assert_eq!(r.hold_out.landmarks.len(), 9);
    let svg = std::fs::read_to_string(&map).unwrap();
    std::fs::remove_file(&map).ok();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    // Every landmark labelled (plotters puts each text on lines of its own).
    let text = svg.replace('\n', "");
    for l in &r.hold_out.landmarks {
        assert!(text.contains(&format!(">{}: ", l.id)), "landmark {}", l.id);
    }
    assert!(text.contains("page x (mm)"), "mm axes");
}

#[test]
fn quality_compare_ranks_by_held_out_error() {
    let data = fixture("sato2023.json");
    let (code, out) = cli(&["quality", data.to_str().unwrap(), "--compare"]);
    assert_eq!(code, ExitCode::SUCCESS);
    assert!(out.contains("recommendation:"), "{out}");
    for name in [
        "htm ",
        "dh ",
        "htm-depth ",
        "htm + stage 2",
        "htm-depth + stage 2",
    ] {
        assert!(out.contains(name), "{name} missing in\n{out}");
    }
    assert!(out.contains("← recommended"), "{out}");
    // `calibrate --compare` is the same comparison; its JSON is ranked.
    let (code, out) = cli(&["calibrate", data.to_str().unwrap(), "--compare", "--json"]);
    assert_eq!(code, ExitCode::SUCCESS);
    let c: Comparison = serde_json::from_str(&out).expect("the JSON is a comparison");
    assert_eq!(c.ranking.len(), 6);
    assert!(c.recommended < 6);
    assert!(
        c.ranking
            .windows(2)
            .all(|w| w[0].held_out.mm <= w[1].held_out.mm)
    );
    assert_eq!(c.reports.len(), 3);
    // Ranked by held-out error, not by training fit: DH is last either way,
    // and every candidate's held-out error exceeds its in-sample one.
    assert!(c.ranking.iter().all(|k| k.held_out.mm > k.in_sample_mm));
    assert_eq!(c.ranking[5].name, "dh");
}

#[test]
fn quality_command_rejects_bad_input_with_status_2() {
    let dir = std::env::temp_dir();
    let bad = dir.join(format!("tabletcal-quality-bad-{}.json", std::process::id()));
    std::fs::write(&bad, "{\"format\": \"tabletcal-dataset\"").unwrap();
    let (code, _) = cli(&["quality", bad.to_str().unwrap()]);
    std::fs::remove_file(&bad).ok();
    assert_eq!(code, ExitCode::from(EXIT_BAD_INPUT));
    let data = fixture("sato2023.json");
    let (code, _) = cli(&["quality", data.to_str().unwrap(), "--k-fold", "1"]);
    assert_eq!(code, ExitCode::from(EXIT_BAD_INPUT));
    assert!(Cli::try_parse_from(["tabletcal", "quality", "x.json", "--model", "nope"]).is_err());
}

/// A 5×5 layout gets 8-fold cross-validation by default, every landmark held
/// out exactly once, with the same figures as the explicit scheme.
#[test]
fn larger_layouts_get_k_fold() {
    let mut cell = Cell::paper();
    cell.layout = Layout::even_grid(5, 5, (400.0, 1040.0), (150.0, 550.0), GridOrder::Snake);
    let ds = synth::dataset(&cell, &Noise::DEFAULT, 42);
    assert_eq!(ds.landmarks.len(), 25);
    let opts = Options {
        map_grid: None,
        ..Options::default()
    };
    let s = FitSettings::fast(Model::HTM, 1);
    let (_, r) = quality::assess(&ds.problem(), &ds.intrinsics, &s, &opts).unwrap();
    assert!(matches!(r.hold_out.scheme, Scheme::KFold { k: 8, .. }));
    assert_eq!(r.hold_out.folds, 8);
    let mut counts = [0usize; 8];
    for l in &r.hold_out.landmarks {
        counts[l.fold] += 1;
    }
    assert!(counts.iter().all(|&c| c == 3 || c == 4), "{counts:?}");
    assert!(r.hold_out.stage1.mm > r.stage1.f2);
    println!(
        "5x5 8-fold: in-sample {:.3} mm, held out {:.3} mm, {:.2} s",
        r.stage1.f2, r.hold_out.stage1.mm, r.hold_out.seconds
    );
}

/// A report asked to stop (a daemon shutting down) ends early with the fit's
/// "stopped" error instead of running every refit; once it says stop, no
/// further DE generation asks again for long. Never asked, the same report
/// completes.
#[test]
fn a_quality_report_asked_to_stop_ends_early_and_says_so() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use tabletcal::calibration::FitError;
    use tabletcal::calibration::quality::holdout::HoldOutError;
    use tabletcal::calibration::quality::{QualityError, StopWhen};

    let ds = paper();
    let s = settings(&ds, ModelKind::Htm);
    let full = holdout::fit_best(&ds.problem(), &ds.intrinsics, &s, 1).unwrap();
    let asked = Arc::new(AtomicUsize::new(0));
    let counter = asked.clone();
    let opts = Options {
        restarts: 4,
        // Stop after the first few generations of the first refits.
        stop: StopWhen::new(move || counter.fetch_add(1, Ordering::SeqCst) >= 5),
        ..Options::default()
    };
    let r = quality::assess_fitted(&ds.problem(), &ds.intrinsics, &s, &full, 0.0, &opts);
    match r {
        Err(QualityError::HoldOut(HoldOutError::Fit {
            source: FitError::Stopped,
            ..
        })) => {}
        other => panic!("expected the hold-out to stop, got {other:?}"),
    }
    assert_eq!(
        FitError::Stopped.to_string(),
        "stopped before the fit finished"
    );
    // Every fold asks at each generation: stopping after 5 asks must not
    // have let the nine folds run (one generation each at the least).
    let n = asked.load(Ordering::SeqCst);
    assert!(
        n < 200,
        "the refits went on after the stop: asked {n} times"
    );
    let never = Options {
        restarts: 1,
        ..Options::default()
    };
    assert!(quality::assess_fitted(&ds.problem(), &ds.intrinsics, &s, &full, 0.0, &never).is_ok());
}

/// Warm refits (the default) against cold ones (each the best of four DE
/// seeds), fold by fold, on the paper's data and 16 simulated 3×3 cells.
/// Six-DoF and depth scale on the simulated cells: the same optimum (F¹
/// within 10⁻⁴ mm in every fold, measured ≤ 7·10⁻⁵; held-out mean within
/// 0.002 mm, measured ≤ 0.0012). The paper's six-DoF data: F¹ within 10⁻⁶ mm
/// and the held-out mean within 10⁻⁴ mm. DH fits a six-DoF cell with a model
/// that cannot represent it, and its folds have several nearby minima that
/// neither refit always finds: fold by fold the F¹ of the two differ either
/// way (measured: the warm one at most 0.023 mm above, and +0.021 mm summed
/// over all 153 folds), asserted within 0.05 mm for each fold and for the
/// sum. (The held-out means differ more, the warm one lower on 16 of the 17
/// sets: which of nearby minima a fold lands in moves its prediction.)
#[test]
fn warm_refits_reach_the_cold_refits_optimum() {
    let mut sets: Vec<(String, Dataset)> = vec![("paper".into(), paper())];
    for seed in 300..316 {
        sets.push((
            format!("3x3 seed {seed}"),
            synth::dataset(&Cell::paper(), &Noise::DEFAULT, seed),
        ));
    }
    let mut dh_sum = 0.0;
    for kind in [ModelKind::Htm, ModelKind::Dh, ModelKind::HtmDepth] {
        for (name, ds) in &sets {
            let s = settings(ds, kind);
            let p = ds.problem();
            let full = holdout::fit_best(&p, &ds.intrinsics, &s, DEFAULT_RESTARTS).unwrap();
            let run = |warm: bool| {
                let o = Options {
                    warm_start: warm,
                    map_grid: None,
                    ..Options::default()
                };
                holdout::hold_out(&p, &ds.intrinsics, &s, &full, Scheme::LeaveOneOut, &o).unwrap()
            };
            let (cold, warm) = (run(false), run(true));
            assert!(cold.refits.iter().all(|r| r.restarted));
            let df: Vec<f64> = cold
                .refits
                .iter()
                .zip(&warm.refits)
                .map(|(c, w)| w.stage1_fitness.unwrap() - c.stage1_fitness.unwrap())
                .collect();
            let worst = df.iter().copied().fold(f64::MIN, f64::max);
            let dmm = (warm.stage1.mm - cold.stage1.mm).abs();
            println!(
                "{kind:?} {name}: held out cold {:.4} warm {:.4} mm; F¹ warm − cold {:.2e} summed, worst fold {worst:.2e}; {} restarted",
                cold.stage1.mm,
                warm.stage1.mm,
                df.iter().sum::<f64>(),
                warm.restarted()
            );
            match (kind, name.as_str()) {
                (ModelKind::Dh, _) => {
                    assert!(worst < 0.05, "{name}: {worst}");
                    dh_sum += df.iter().sum::<f64>();
                }
                (ModelKind::Htm, "paper") => {
                    assert!(dmm < 1e-4 && worst < 1e-6, "{dmm} mm, {worst}")
                }
                // The paper's depth-scale optimum has x_c at its bound.
                (ModelKind::HtmDepth, "paper") => {}
                _ => assert!(
                    dmm < 0.002 && worst < 1e-4,
                    "{kind:?} {name}: {dmm} mm, {worst}"
                ),
            }
        }
    }
    println!("DH: F¹ warm − cold summed over every fold of the 17 sets: {dh_sum:.4} mm");
    assert!(dh_sum.abs() < 0.05, "{dh_sum}");
}

/// README's "on the paper's 3×3 grid eight of nine landmarks are on the hull,
/// and a refit without a corner extrapolates to it": on the paper's page
/// points, each landmark but the centre moved 1 CSS px away from the grid's
/// centre leaves the hull of all nine (it is on the hull's edge), and left
/// out in turn, the four corners lie outside the hull of the other eight
/// (by 170 CSS px, the grid's spacing over √2) while the edge landmarks lie
/// on its edge and the centre inside it.
#[test]
fn eight_of_the_papers_nine_landmarks_are_on_the_hull_and_four_outside_the_others() {
    use tabletcal::area::Area;
    let text = std::fs::read_to_string(fixture("sato2023.json")).expect("the paper's dataset");
    let ds = Dataset::from_json(&text).expect("it parses");
    let page: Vec<[f64; 2]> = ds.landmarks.iter().map(|l| [l.page.x, l.page.y]).collect();
    assert_eq!(page.len(), 9);
    let n = page.len() as f64;
    let centre = [
        page.iter().map(|p| p[0]).sum::<f64>() / n,
        page.iter().map(|p| p[1]).sum::<f64>() / n,
    ];
    let all = Area::hull_of(&page);
    let on_hull = page
        .iter()
        .filter(|p| {
            let (dx, dy) = (p[0] - centre[0], p[1] - centre[1]);
            let r = dx.hypot(dy);
            r > 0.0 && all.outside_by([p[0] + dx / r, p[1] + dy / r]) > 0.5
        })
        .count();
    assert_eq!(on_hull, 8, "landmarks on the hull of all nine");
    let outside: Vec<f64> = (0..page.len())
        .map(|i| {
            let others: Vec<[f64; 2]> = (0..page.len())
                .filter(|&j| j != i)
                .map(|j| page[j])
                .collect();
            Area::hull_of(&others).outside_by(page[i])
        })
        .collect();
    let beyond = outside.iter().filter(|&&d| d > 5.0).count();
    let within = outside.iter().filter(|&&d| d == 0.0).count();
    assert_eq!(
        (beyond, within),
        (4, 5),
        "CSS px outside the others' hull: {outside:?}"
    );
}
