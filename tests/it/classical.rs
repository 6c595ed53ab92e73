//! The classical hand–eye baseline through OpenCV itself: on exact
//! data PnP, every AX = XB method and the four-point pen give the truth back
//! (so the comparison is not lost to a plumbing error); a four-axis arm gives
//! AX = XB and the pen fit nothing to solve, and says so; the study on a
//! cell runs every method on the same captures; the command reads a dataset.
//!
//! These tests need OpenCV's Python bindings (`./run-tests` sets them up with
//! `server/scripts/opencv.sh`); without them they fail, saying what to
//! install, rather than skip.

use clap::Parser;
use nalgebra::Isometry3;
use tabletcal::calibration::classical::{
    self, HandEyeAnswer, HandEyeJob, HandEyeMethod, MethodAnswer, Transform,
};
use tabletcal::dataset::DatasetV2;
use tabletcal::opencv;
use tabletcal::sim::cell::Cell;
use tabletcal::sim::classical::{
    DIAG_CAMERA, DIAG_PEN, JOINT_ALL, JOINT_SAME, Protocol, TRUTH, classical_label,
    compare_on_cell, recorder,
};
use tabletcal::sim::recording::RecordingNoise;

/// OpenCV's answer to `ds`'s job, or a failure that names what to install.
fn answer(ds: &DatasetV2) -> HandEyeAnswer {
    opencv::run(&HandEyeJob::of(ds)).unwrap_or_else(|e| panic!("{e}"))
}

/// The largest entry of the difference of two transforms' 4×4 matrices.
fn gap(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    (a.to_homogeneous() - b.to_homogeneous()).amax()
}

#[test]
fn exact_data_give_the_truth_back_through_pnp_every_method_and_the_pivot() {
    for cell in [Cell::paper(), Cell::alternative(), Cell::random(1003)] {
        let ds = recorder(&cell, Protocol::SIX_AXIS)
            .record(&cell, &RecordingNoise::NONE, 1)
            .unwrap();
        let a = answer(&ds);
        assert!(a.opencv.starts_with("4."), "{}", a.opencv);
        // PnP: the tablet in the camera frame, per capture.
        let tablet = cell.base_to_tablet.to_isometry();
        for (c, p) in ds.captures.iter().zip(&a.pnp) {
            let truth = cell.base_to_camera(&c.hand).inverse() * tablet;
            let got = Transform {
                rotation: p.rotation,
                translation: p.translation,
            }
            .isometry();
            assert!(gap(&got, &truth) < 1e-6, "PnP {got} vs {truth}");
            assert!(p.rms_px < 1e-6, "{}", p.rms_px);
        }
        // AX = XB, each method: the camera in the hand frame.
        let x = cell.hand_to_camera.to_isometry();
        assert_eq!(a.hand_eye.len(), 5);
        for (m, r) in &a.hand_eye {
            let MethodAnswer::Solved(t) = r else {
                panic!("{m:?}: {r:?}")
            };
            assert!(
                gap(&t.isometry(), &x) < 1e-6,
                "{m:?}: {} vs {x}",
                t.isometry()
            );
        }
        // The four-point pen and the composed calibrations.
        let c = classical::classical(&ds, &a);
        assert_eq!(c.pivot_touches.len(), 4, "{:?}", c.pivot_touches);
        let pivot = c.pivot.as_ref().unwrap();
        let pen = nalgebra::Vector3::from(pivot.pen_tip) - cell.pen_tip();
        assert!(pen.amax() < 1e-6, "{pivot:?}");
        for (m, r) in &c.methods {
            let cal = r.as_ref().unwrap_or_else(|e| panic!("{m:?}: {e}"));
            let t = cal.params.base_to_tablet.to_isometry();
            assert!(gap(&t, &tablet) < 1e-6, "{m:?}: {t} vs {tablet}");
            assert!(cal.tablet_spread_mm < 1e-6);
        }
    }
}

#[test]
fn a_four_axis_arm_gives_ax_xb_and_the_pivot_nothing_to_solve() {
    let cell = Cell::alternative();
    let ds = recorder(&cell, Protocol::FOUR_AXIS)
        .record(&cell, &RecordingNoise::DEFAULT, 2)
        .unwrap();
    let c = classical::classical(&ds, &answer(&ds));
    assert!(c.capture_axis_spread_deg < 1e-6);
    assert!(c.pivot.as_ref().unwrap_err().contains("four-axis"));
    assert_eq!(c.methods.len(), 5);
    for (m, r) in &c.methods {
        let e = r.as_ref().unwrap_err();
        assert!(
            e.contains("AX = XB") && e.contains("four-axis"),
            "{m:?}: {e}"
        );
    }
}

#[test]
fn the_study_on_a_cell_measures_every_method_on_the_same_captures() {
    let cell = Cell::paper();
    let mut calls = 0;
    let rows = compare_on_cell(&cell, Protocol::SIX_AXIS, 3, &mut |job| {
        calls += 1;
        opencv::run(job).map_err(|e| e.to_string())
    })
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(calls, 1, "one OpenCV run per cell");
    let labels: Vec<&str> = rows.iter().map(|r| r.method.as_str()).collect();
    let mut want: Vec<String> = HandEyeMethod::ALL.map(classical_label).to_vec();
    want.extend([DIAG_CAMERA, DIAG_PEN, JOINT_SAME, JOINT_ALL, TRUTH].map(String::from));
    assert_eq!(labels, want);
    let row = |label: &str| rows.iter().find(|r| r.method == label).unwrap();
    let mean = |label: &str| {
        let e = row(label).errors.as_ref().unwrap();
        assert!(e.len() > 100, "{label}: {} targets", e.len());
        e.iter().sum::<f64>() / e.len() as f64
    };
    for m in HandEyeMethod::ALL {
        let r = row(&classical_label(m));
        assert_eq!((r.captures, r.touches), (5, 4), "{}", r.method);
    }
    assert_eq!(
        row(JOINT_SAME).touches,
        4,
        "the joint fit with the same touches"
    );
    assert_eq!(row(JOINT_SAME).captures, 5);
    assert_eq!(row(JOINT_ALL).captures, 5);
    // Every calibration aims within a few mm, none better than the truth's
    // floor by more than noise, and the joint fit within 10 % of that floor.
    let floor = mean(TRUTH);
    for label in &want {
        let m = mean(label);
        assert!(m < 5.0 && m > 0.9 * floor, "{label}: {m} (floor {floor})");
    }
    assert!(
        mean(JOINT_ALL) < 1.1 * floor,
        "{} vs {floor}",
        mean(JOINT_ALL)
    );
}

#[test]
fn compare_classical_reads_a_dataset_and_prints_every_method() {
    let cell = Cell::alternative();
    let ds = recorder(&cell, Protocol::SIX_AXIS)
        .record(&cell, &RecordingNoise::DEFAULT, 4)
        .unwrap();
    let dir = crate::console::temp_dir("classical");
    let path = dir.join("dataset.json");
    std::fs::write(&path, ds.to_json()).unwrap();
    let cli = tabletcal::cli::Cli::try_parse_from([
        "tabletcal",
        "compare-classical",
        path.to_str().unwrap(),
    ])
    .unwrap();
    let mut out = Vec::new();
    assert_eq!(
        tabletcal::cli::run(cli, &mut out),
        std::process::ExitCode::SUCCESS
    );
    let text = String::from_utf8(out).unwrap();
    for m in HandEyeMethod::ALL {
        assert!(text.contains(&classical_label(m)), "{text}");
    }
    assert!(text.contains(JOINT_ALL), "{text}");
    assert!(text.contains("four-point pen (4 touches"), "{text}");
    // Two captures are too few for AX = XB: a clear refusal, exit 2.
    let mut short = ds.clone();
    short.captures.truncate(2);
    std::fs::write(&path, short.to_json()).unwrap();
    let cli = tabletcal::cli::Cli::try_parse_from([
        "tabletcal",
        "compare-classical",
        path.to_str().unwrap(),
    ])
    .unwrap();
    assert_eq!(
        tabletcal::cli::run(cli, &mut Vec::new()),
        std::process::ExitCode::from(2)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_python_without_opencv_is_named_with_what_to_install() {
    let cell = Cell::paper();
    let ds = recorder(&cell, Protocol::SIX_AXIS)
        .record(&cell, &RecordingNoise::NONE, 1)
        .unwrap();
    let job = HandEyeJob::of(&ds);
    let e = opencv::run_with(std::path::Path::new("/nonexistent/python3"), &job).unwrap_err();
    assert!(matches!(e, opencv::OpencvError::NoPython { .. }), "{e}");
    assert!(e.to_string().contains("TABLETCAL_PYTHON"), "{e}");
    // A Python that cannot see any installed package (no site directory)
    // has no cv2: the error says how to install it.
    let dir = crate::console::temp_dir("classical-nocv2");
    let bare = dir.join("python");
    std::fs::write(&bare, "#!/bin/sh\nexec python3 -S -I \"$@\"\n").unwrap();
    std::fs::set_permissions(&bare, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let e = opencv::run_with(&bare, &job).unwrap_err();
    assert!(matches!(e, opencv::OpencvError::Missing { .. }), "{e}");
    let text = e.to_string();
    assert!(
        text.contains("server/scripts/opencv.sh") && text.contains("requirements.txt"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The study as `compare-classical … --json` prints it, one entry per column.
fn study_json(extra: &[&str]) -> Vec<serde_json::Value> {
    let mut args = vec!["tabletcal", "compare-classical", "--json"];
    args.extend_from_slice(extra);
    let cli = tabletcal::cli::Cli::try_parse_from(args).unwrap();
    let mut out = Vec::new();
    assert_eq!(
        tabletcal::cli::run(cli, &mut out),
        std::process::ExitCode::SUCCESS
    );
    serde_json::from_slice(&out).unwrap()
}

/// The README's comparison table: each row's label and its cells.
fn readme_table() -> Vec<(String, Vec<String>)> {
    let readme = include_str!("../../README.md");
    let section = readme
        .split("## Beside classical hand–eye calibration")
        .nth(1)
        .expect("the README has the comparison section");
    section
        .lines()
        .skip_while(|l| !l.starts_with("| method |"))
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let cells: Vec<String> = l
                .trim_matches('|')
                .split('|')
                .map(|c| c.trim().to_owned())
                .collect();
            (cells[0].clone(), cells[3..].to_vec())
        })
        .collect()
}

/// A mean / 95th-percentile cell as printed (`None`: "no answer").
fn figures(cell: &str) -> Option<[f64; 2]> {
    if cell == "no answer" {
        return None;
    }
    let (m, p) = cell.split_once(" / ").unwrap_or_else(|| panic!("{cell:?}"));
    Some([m.parse().unwrap(), p.parse().unwrap()])
}

/// Mean and 95th percentile of a study row (`None`: no answer).
fn of_row(row: &serde_json::Value) -> Option<[f64; 2]> {
    let e = row.get("error").filter(|e| !e.is_null())?;
    Some([e["mean"].as_f64().unwrap(), e["p95"].as_f64().unwrap()])
}

/// Issue 21: the README's table and the sentences under it are what the
/// study computes now. Each figure is compared to the printed digits (±0.0011
/// mm: a rounding edge may move the third decimal between CPUs, whose SIMD
/// paths differ in the last bits), and each claim in words is asserted as
/// stated: the joint fit wins on 10 of 10 random cells (9 of 10 with the
/// pivot touches alone under the classical protocol's ideal), within 2 % of
/// the floor, the best classical method 2.1× its mean, the diagnostics.
#[test]
fn the_readme_comparison_table_is_what_the_study_computes() {
    let default = study_json(&[]);
    let ideal = study_json(&["--tilt", "20", "--pivot-jog", "0"]);
    assert_eq!(
        default.len(),
        5,
        "paper, alternative, both four-axis, random"
    );
    // The README's columns: the five default columns, then the random cells
    // under the classical protocol's ideal.
    let columns: Vec<&serde_json::Value> = default.iter().chain(ideal.last()).collect();
    let table = readme_table();
    let rows = |c: &serde_json::Value| -> Vec<serde_json::Value> {
        c["rows"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| !r["method"].as_str().unwrap().starts_with("(diagnostic)"))
            .cloned()
            .collect()
    };
    assert_eq!(table.len(), rows(columns[0]).len(), "{table:?}");
    for (k, column) in columns.iter().enumerate() {
        for ((label, cells), row) in table.iter().zip(rows(column)) {
            let method = row["method"].as_str().unwrap();
            let head: String = method
                .split_whitespace()
                .take(2)
                .collect::<Vec<_>>()
                .join(" ");
            assert!(
                label.starts_with(&head),
                "README row {label:?} vs {method:?}"
            );
            let (readme, now) = (figures(&cells[k]), of_row(&row));
            match (readme, now) {
                (None, None) => {}
                (Some(r), Some(n)) => assert!(
                    (r[0] - n[0]).abs() <= 0.0011 && (r[1] - n[1]).abs() <= 0.0011,
                    "{} / {label}: README {r:?}, the study now {n:?}",
                    column["cells"]
                ),
                _ => panic!(
                    "{} / {label}: README {readme:?}, the study now {now:?}",
                    column["cells"]
                ),
            }
        }
    }
    let find = |c: &serde_json::Value, label: &str| -> [f64; 2] {
        let row = c["rows"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["method"] == label)
            .unwrap_or_else(|| panic!("no row {label}"));
        of_row(row).unwrap()
    };
    // "13 / 20 / ≤ 24" touches: the layouts' 9, 16 or 20 landmarks and the
    // four pivot touches; "about 160–180 targets per cell".
    let touches: Vec<u64> = default
        .iter()
        .map(|c| {
            let mut rows = c["rows"].as_array().unwrap().iter();
            rows.find(|r| r["method"] == JOINT_ALL).unwrap()["touches"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(touches[..4], [13, 20, 13, 20]);
    assert!(touches[4] <= 24, "{touches:?}");
    for c in &columns {
        let cells = if c["cells"] == "10 random cells" {
            10
        } else {
            1
        };
        let per_cell = find_n(c, TRUTH) / cells;
        assert!(
            (155..=185).contains(&per_cell),
            "{}: {per_cell} targets per cell",
            c["cells"]
        );
    }
    let random = &default[4];
    assert_eq!(random["cells"], "10 random cells");
    assert_eq!(random["joint_all_wins"], serde_json::json!([10, 10]));
    assert_eq!(random["joint_same_wins"], serde_json::json!([10, 10]));
    let ideal_random = ideal.last().unwrap();
    assert_eq!(ideal_random["joint_all_wins"], serde_json::json!([10, 10]));
    assert_eq!(ideal_random["joint_same_wins"], serde_json::json!([9, 10]));
    for c in &columns {
        let ratio = find(c, JOINT_ALL)[0] / find(c, TRUTH)[0];
        assert!(
            ratio < 1.02,
            "{}: joint fit {ratio:.4} × the floor",
            c["cells"]
        );
    }
    let joint = find(random, JOINT_ALL)[0];
    let best = HandEyeMethod::ALL
        .iter()
        .map(|&m| find(random, &classical_label(m))[0])
        .fold(f64::INFINITY, f64::min);
    assert_eq!(format!("{:.1}", best / joint), "2.1", "{best} / {joint}");
    assert_eq!(format!("{:.3}", find(random, DIAG_CAMERA)[0]), "0.670");
    assert_eq!(format!("{:.3}", find(random, DIAG_PEN)[0]), "0.789");
    let park = find(ideal_random, &classical_label(HandEyeMethod::Park))[0];
    let ideal_joint = find(ideal_random, JOINT_ALL)[0];
    assert_eq!(format!("{park:.3}"), "0.500");
    assert_eq!(format!("{:.0}", 100.0 * (park / ideal_joint - 1.0)), "12");
}

/// How many held-out targets the row `label` of a study column measured.
fn find_n(column: &serde_json::Value, label: &str) -> u64 {
    column["rows"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["method"] == label)
        .and_then(|r| r["error"]["n"].as_u64())
        .unwrap_or_else(|| panic!("no row {label} with a count"))
}
