//! The calibration engine against the paper's data (`fixtures/sato2023.json`)
//! and against simulated cells: the paper's Tables 7, 8, 10 and 11, robustness
//! of the default settings over many seeds, data-derived bounds on a cell the
//! paper's ranges cannot fit, determinism across thread counts, and bad datasets
//! through the CLI.

use std::ops::ControlFlow;
use std::process::ExitCode;

use harness::cells::{fit, paper};
use harness::{cli, fixture};
use tabletcal::calibration::model::{DH_PARAMS, HTM_PARAMS};
use tabletcal::calibration::{Calibration, FitSettings, Model, ModelKind, calibrate};
use tabletcal::cli::EXIT_BAD_INPUT;
use tabletcal::devices::default_phi_deg;
use tabletcal::sim::cell::Cell;
use tabletcal::sim::synth::{self, SimTouch};

fn value(c: &Calibration, name: &str) -> f64 {
    c.stage1
        .parameters
        .iter()
        .find(|p| p.name == name)
        .unwrap_or_else(|| panic!("no parameter {name}"))
        .value
}

const HTM_OPTIMUM: [(&str, f64); 12] = [
    ("xc", -2.045),
    ("yc", 34.092),
    ("ac", -0.495),
    ("bc", 0.481),
    ("gc", 0.73),
    ("xp", -0.468),
    ("yp", -22.27),
    ("at", 1.53),
    ("bt", -11.943),
    ("gt", -1.265),
    ("xt", 193.342),
    ("yt", 31.627),
];

#[test]
fn six_dof_reproduces_tables_7_and_10_on_five_seeds() {
    let ds = paper();
    let runs: Vec<Calibration> = (1..=5).map(|s| fit(&ds, Model::HTM, s)).collect();
    for c in &runs {
        let s1 = c.stage1.score;
        assert!((s1.total - 1.674).abs() <= 0.002, "seed {}: {s1:?}", c.seed);
        assert!(
            (s1.f1 - 0.634).abs() <= 0.01 && (s1.f2 - 1.040).abs() <= 0.005,
            "{s1:?}"
        );
        // α_t, β_t come out as (+1.53, −11.94) or (−1.53, +11.94): a true symmetry.
        let flip = if value(c, "at") < 0.0 { -1.0 } else { 1.0 };
        for (name, want) in HTM_OPTIMUM {
            let sign = if name == "at" || name == "bt" {
                flip
            } else {
                1.0
            };
            let got = sign * value(c, name);
            assert!(
                (got - want).abs() <= 0.1,
                "seed {}: {name} = {got}, want {want}",
                c.seed
            );
        }
        let s2 = c.stage2.as_ref().expect("stage 2 ran").score;
        assert!(s2.total <= 1.003, "seed {}: {s2:?}", c.seed);
        assert!(
            (s2.f1 - 0.183).abs() <= 0.01 && (s2.f2 - 0.818).abs() <= 0.01,
            "{s2:?}"
        );
    }
    for c in &runs[1..] {
        let d1 = (c.stage1.score.total - runs[0].stage1.score.total).abs();
        let d2 = (c.final_score().total - runs[0].final_score().total).abs();
        assert!(
            d1 <= 1e-3 && d2 <= 1e-3,
            "seed {} differs: {d1:e}, {d2:e}",
            c.seed
        );
    }
    // Eq. 9: the predicted touching error in px and mm agree with k = 0.190262.
    let t = runs[0].touch_error_stage1;
    assert!((t.mm - t.px * 0.190_262_17).abs() < 1e-6);
}

#[test]
fn dh_reproduces_tables_8_and_11_with_the_compatibility_switch() {
    let ds = paper();
    let compat = Model {
        kind: ModelKind::Dh,
        dh_compat: true,
    };
    let runs: Vec<Calibration> = (1..=5).map(|s| fit(&ds, compat, s)).collect();
    for c in &runs {
        let s1 = c.stage1.score;
        assert!((s1.total - 7.103).abs() <= 0.01, "seed {}: {s1:?}", c.seed);
        let s2 = c.stage2.as_ref().unwrap().score;
        assert!(s2.total <= 4.28, "seed {}: {s2:?}", c.seed);
        // Only the sums are identifiable (docs/model.md): they agree across seeds.
        let sum_c = value(c, "t1c") + value(c, "gc");
        let sum_t = value(c, "t1t") + value(c, "gt");
        assert!((sum_c + 1.284).abs() <= 0.02, "t1c + gc = {sum_c}");
        assert!((sum_t + 5.9).abs() <= 0.05, "t1t + gt = {sum_t}");
        assert!((value(c, "a1c") - 91.022).abs() <= 0.05);
        assert!((value(c, "a1t") - 94.776).abs() <= 0.05);
    }
    for c in &runs[1..] {
        assert!((c.stage1.score.total - runs[0].stage1.score.total).abs() <= 1e-3);
    }
    // Eq. 20 as written (the default) has a worse optimum, ≈ 7.47.
    let plain = fit(
        &ds,
        Model {
            kind: ModelKind::Dh,
            dh_compat: false,
        },
        1,
    );
    let f = plain.stage1.score.total;
    assert!((7.40..7.55).contains(&f), "DH without the switch: F1 = {f}");
    assert_eq!(plain.stage1.parameters.len(), DH_PARAMS.len());
}

#[test]
fn default_settings_reach_the_optimum_on_a_hundred_seeds() {
    // Stage 1 has local minima at F1 ≈ 1.698 and ≈ 1.926; every seed must escape.
    let ds = paper();
    let mut worst: f64 = 0.0;
    for seed in 1..=100 {
        let c = fit(&ds, Model::HTM, seed);
        worst = worst.max(c.stage1.score.total);
        assert!(
            c.stage1.score.total < 1.6745,
            "seed {seed}: {:?}",
            c.stage1.score
        );
        assert!(
            c.final_score().total <= 1.003,
            "seed {seed}: {:?}",
            c.final_score()
        );
    }
    assert!(worst > 1.6735, "the optimum is 1.6739, worst {worst}");
}

/// DH (Eq. 20 as written) on the paper's data: its optimum has the camera's
/// link length a1c on its bound (20 mm), and the polish holds a parameter
/// the descent pushes against its bound. Before it did, the polish's clamped
/// steps were refused there and it stalled: 85 of 100 seeds within 0.0045 mm
/// of the optimum, F¹ up to 7.505. The fit now also starts from its own block
/// fits to the coarse estimate (`calibration::dh_start`), and its polish moves
/// θ1c + γc and θ1t + γt as sums and curves less along each residual
/// (`fit::DH_POLISH_RADIAL`). Measured now: F¹ 7.4674833 and F² 3.8906877 on
/// all 100 seeds; asserted within 10⁻⁴.
#[test]
fn dh_default_settings_reach_the_optimum_on_a_hundred_seeds() {
    let ds = paper();
    let dh = Model {
        kind: ModelKind::Dh,
        dh_compat: false,
    };
    for seed in 1..=100 {
        let c = fit(&ds, dh, seed);
        assert!(
            (c.stage1.score.total - 7.46748).abs() < 1e-4,
            "seed {seed}: {:?}",
            c.stage1.score
        );
        assert!(
            (c.final_score().total - 3.89069).abs() < 1e-4,
            "seed {seed}: {:?}",
            c.final_score()
        );
    }
}

/// The paper's cell turned by `yaw` degrees about the layout centre and moved
/// by `shift` mm (camera capture pose moved along), with touches at the paper's
/// yaw schedule and small offsets.
fn moved_cell(yaw: f64, shift: [f64; 2]) -> Cell {
    let mut cell = Cell::paper();
    let (cx, cy) = cell.layout_centre();
    let before = cell.page_to_base(cx, cy);
    cell.base_to_tablet.rz += yaw;
    let after = cell.page_to_base(cx, cy);
    cell.base_to_tablet.x += before.x - after.x + shift[0];
    cell.base_to_tablet.y += before.y - after.y + shift[1];
    // The operator turns the capture pose with the tablet (about the same
    // vertical axis) so that every landmark stays in view.
    let (s, c) = yaw.to_radians().sin_cos();
    let (dx, dy) = (
        cell.capture_pose.x - before.x,
        cell.capture_pose.y - before.y,
    );
    cell.capture_pose.x = before.x + c * dx - s * dy + shift[0];
    cell.capture_pose.y = before.y + s * dx + c * dy + shift[1];
    cell.capture_pose.rz += yaw;
    cell
}

fn touches(n: usize) -> Vec<SimTouch> {
    (0..n)
        .map(|m| SimTouch {
            phi: default_phi_deg(m, n),
            dx: [-3.0, 2.0, 1.0, -1.0, 0.0, 3.0][m % 6],
            dy: [1.0, -2.0, 0.0, 4.0, -1.0, 2.0][m % 6],
        })
        .collect()
}

#[test]
fn a_tablet_turned_35_degrees_and_moved_is_fitted_with_the_default_bounds() {
    let cell = moved_cell(35.0, [60.0, -40.0]);
    let ds = synth::noise_free(&cell, &touches(cell.layout.len())).expect("all landmarks in view");
    let truth = [
        cell.hand_to_camera.x,
        cell.hand_to_camera.y,
        cell.hand_to_camera.rx - 180.0,
        cell.hand_to_camera.ry - 180.0,
        cell.hand_to_camera.rz,
        cell.pen_tip[0],
        cell.pen_tip[1],
        cell.base_to_tablet.rx - 180.0,
        cell.base_to_tablet.ry,
        cell.base_to_tablet.rz,
        cell.base_to_tablet.x,
        cell.base_to_tablet.y,
    ];
    // The paper's ranges cannot hold this tablet (γ_t ≈ 33.7° > 30°, x_t, y_t out).
    let paper_b = tabletcal::calibration::bounds::PAPER_HTM;
    assert!(truth[9] > paper_b[9][1]);
    for seed in 1..=10 {
        let c = fit(&ds, Model::HTM, seed);
        assert!(
            c.stage1.score.total < 1e-3,
            "seed {seed}: {:?}",
            c.stage1.score
        );
        let flip = if c.stage1.vector[7] * truth[7] < 0.0 {
            -1.0
        } else {
            1.0
        };
        for (i, p) in HTM_PARAMS.iter().enumerate() {
            let sign = if i == 7 || i == 8 { flip } else { 1.0 };
            let got = sign * c.stage1.vector[i];
            assert!(
                (got - truth[i]).abs() < 0.02,
                "seed {seed}: {} = {got}, truth {}",
                p.name,
                truth[i]
            );
        }
        // The hand-target mapping sends each landmark's pixel to the hand pose
        // that touches it exactly.
        for l in &cell.layout.landmarks {
            let (u, v, z) = cell.image_of_page_point(l.x, l.y).unwrap();
            let want = cell.hand_pose_touching(l.x, l.y, 30.0, 0.0);
            let got = c.hand_target(u, v, z, &tabletcal::calibration::HandOrientation::Yaw(30.0));
            assert!(
                (got[0] - want.x).abs() < 0.02 && (got[1] - want.y).abs() < 0.02,
                "{got:?} vs {want:?}"
            );
        }
    }
}

#[test]
fn the_fit_is_bit_identical_on_one_and_two_threads() {
    let ds = paper();
    let mut s = FitSettings::fast(Model::HTM, 11);
    // Large enough that DE evaluates in parallel.
    s.stage1.population = 300;
    s.stage1.generations = 25;
    s.stage2.population = 300;
    s.stage2.generations = 10;
    s.bounds = ds.stage1_bounds(ModelKind::Htm, false);
    let on = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                calibrate(&ds.problem(), &ds.intrinsics, &s, &mut |_| {
                    ControlFlow::Continue(())
                })
            })
            .unwrap()
    };
    let (a, b) = (on(1), on(2));
    let bits = |c: &Calibration| {
        let mut v: Vec<u64> = c.stage1.vector.iter().map(|x| x.to_bits()).collect();
        v.extend(
            c.stage2
                .as_ref()
                .unwrap()
                .parameters
                .iter()
                .map(|p| p.value.to_bits()),
        );
        v
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a, b);
}

#[test]
fn calibrate_command_prints_the_tables_and_json() {
    let path = fixture("sato2023.json");
    let p = path.to_str().unwrap();
    let (code, text) = cli(&["calibrate", p, "--seed", "1,2"]);
    assert_eq!(code, ExitCode::SUCCESS);
    for needle in [
        "seed 1",
        "seed 2",
        "F1st",
        "F2nd",
        "1.674",
        "1.001",
        "predicted touching error",
    ] {
        assert!(text.contains(needle), "missing {needle:?} in\n{text}");
    }
    let (code, text) = cli(&["calibrate", p, "--seed", "3", "--json"]);
    assert_eq!(code, ExitCode::SUCCESS);
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let run0 = &v["runs"][0];
    assert_eq!(run0["seed"], 3);
    let f = run0["stage1"]["score"]["total"].as_f64().unwrap();
    assert!((f - 1.674).abs() < 0.002, "{f}");
    assert_eq!(run0["stage1"]["parameters"][0]["name"], "xc");
    let (code, text) = cli(&[
        "calibrate",
        p,
        "--model",
        "dh",
        "--dh-compat",
        "--seed",
        "1",
    ]);
    assert_eq!(code, ExitCode::SUCCESS);
    assert!(text.contains("7.103") && text.contains("t1c+gc"), "{text}");
}

#[test]
fn bad_datasets_exit_with_status_2() {
    let dir = std::env::temp_dir().join(format!("tabletcal-calib-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(fixture("sato2023.json")).unwrap();
    let cases = [
        ("nan", text.replacen("168.2", "NaN", 1)),
        ("negative-depth", text.replacen("168.2", "-168.2", 1)),
        ("truncated", text[..text.len() / 2].to_string()),
        ("duplicate", text.replacen("\"id\": 1,", "\"id\": 0,", 1)),
        (
            "bounds",
            text.replacen("\"xc\": [\n    -20,\n    20\n   ]", "\"xc\": [20, -20]", 1),
        ),
    ];
    for (name, body) in cases {
        assert_ne!(body, text, "case {name} edits the file");
        let path = dir.join(format!("{name}.json"));
        std::fs::write(&path, body).unwrap();
        let (code, _) = cli(&["calibrate", path.to_str().unwrap(), "--seed", "1"]);
        assert_eq!(code, ExitCode::from(EXIT_BAD_INPUT), "case {name}");
    }
    let (code, _) = cli(&["calibrate", dir.join("missing.json").to_str().unwrap()]);
    assert_eq!(code, ExitCode::from(EXIT_BAD_INPUT));
    let (code, _) = cli(&[
        "calibrate",
        fixture("sato2023.json").to_str().unwrap(),
        "--dh-compat",
    ]);
    assert_eq!(
        code,
        ExitCode::from(EXIT_BAD_INPUT),
        "--dh-compat without --model dh"
    );
    std::fs::remove_dir_all(&dir).ok();
}
