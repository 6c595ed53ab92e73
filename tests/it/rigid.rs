//! The 3-D model on simulated cells of known truth: exact data give
//! the truth back (tilted captures) or the truth up to the height gauge
//! (straight-down captures, which the fit names); one bad sample is set
//! aside; and over seeded random cells, targets seen from hand poses the fit
//! never used land within the acceptance bound of the error the true
//! parameters make on the same measurements.

use nalgebra::Point3;
use tabletcal::calibration::capture_set::{CaptureSetPlan, turned};
use tabletcal::calibration::rigid::{self, Problem3d, RigidParams};
use tabletcal::dataset::DatasetV2;
use tabletcal::geometry::DensoPose;
use tabletcal::sim::cell::Cell;
use tabletcal::sim::recording::{Recorder, RecordingNoise};

/// The true parameters of `cell` in the 3-D model's terms.
pub(crate) fn truth(cell: &Cell) -> RigidParams {
    RigidParams {
        hand_to_camera: cell.hand_to_camera,
        pen_tip: cell.pen_tip,
        base_to_tablet: cell.base_to_tablet,
    }
}

/// A recorder for `cell`: the plan's captures (three: the capture pose and
/// two more), a 7×5 grid with the cell's layout, one touch per layout
/// landmark at the default yaws.
pub(crate) fn recorder(cell: &Cell, four_axis: bool) -> Recorder {
    let plan = CaptureSetPlan {
        extra: 2,
        ..CaptureSetPlan::DEFAULT
    };
    let plan = if four_axis { plan.four_axis() } else { plan };
    Recorder::dense_grid_set(cell, &plan)
}

/// Two hand poses no fit here uses: higher and turned one way, lower and
/// turned the other, tilted 6° (none on a four-axis arm), and the dense
/// grid as they see it (no touches).
pub(crate) fn held_out(cell: &Cell, four_axis: bool) -> Recorder {
    let tilt = if four_axis { 0.0 } else { 6.0 };
    let mut r = recorder(cell, four_axis);
    r.captures = vec![
        turned(&cell.capture_pose, 200.0, 30.0, -15.0, (tilt, 45.0)),
        turned(&cell.capture_pose, 200.0, -30.0, 20.0, (tilt, 225.0)),
    ];
    r.touches.clear();
    r
}

/// Mean and worst distance from the true point of the pen tip at targets
/// aimed with `params` from every landmark the held-out recording saw, and
/// in the screen plane only, mm: `[mean 3-D, mean in-plane]`.
pub(crate) fn target_errors(cell: &Cell, held: &DatasetV2, params: &RigidParams) -> [f64; 2] {
    let (mut sum, mut plane, mut n) = (0.0, 0.0, 0.0);
    for c in &held.captures {
        for (j, l) in c.landmarks.iter().enumerate() {
            let phi = [-60.0, 0.0, 60.0][j % 3];
            let o = DensoPose::downward(0.0, 0.0, 0.0, phi);
            let hand = params.target(
                &held.intrinsics,
                &c.hand,
                [l.image.u, l.image.v],
                l.depth_mm,
                [o.rx, o.ry, o.rz],
            );
            let tip = cell.pen_tip_in_base(&hand);
            let want: Point3<f64> = cell.page_to_base(l.page.x, l.page.y);
            sum += (tip - want).norm();
            let s = cell.base_to_page(&tip);
            let k = cell.screen.mm_per_css_px();
            plane += k * (s.x - l.page.x).hypot(s.y - l.page.y);
            n += 1.0;
        }
    }
    [sum / n, plane / n]
}

/// The any-pose study's cells: 30 seeded random ones (even seeds four-axis)
/// and both built-in ones, each with its name and whether it is four-axis.
pub(crate) fn study_cells() -> Vec<(String, Cell, bool)> {
    let mut cells: Vec<(String, Cell, bool)> = (0..30)
        .map(|s| (format!("random {s}"), Cell::random(1000 + s), s % 2 == 0))
        .collect();
    cells.push(("paper".into(), Cell::paper(), false));
    cells.push(("alternative".into(), Cell::alternative(), true));
    cells
}

/// The study's recordings of cell `i` of [`study_cells`]: the dataset the
/// fit uses and the two unseen poses' views.
pub(crate) fn study_recordings(
    i: usize,
    (name, cell, four_axis): &(String, Cell, bool),
) -> (DatasetV2, DatasetV2) {
    let seed = 50 + i as u64;
    let ds = recorder(cell, *four_axis)
        .record(cell, &RecordingNoise::DEFAULT, seed)
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    let held = held_out(cell, *four_axis)
        .record(cell, &RecordingNoise::DEFAULT, seed + 1000)
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    (ds, held)
}

fn fit(ds: &DatasetV2) -> rigid::RigidFit {
    rigid::calibrate(ds, 1).expect("the 3-D fit runs").0
}

#[test]
fn exact_tilted_captures_give_the_truth_back() {
    for cell in [Cell::paper(), Cell::alternative()] {
        let ds = recorder(&cell, false)
            .record(&cell, &RecordingNoise::NONE, 1)
            .unwrap();
        let f = fit(&ds);
        assert_eq!(f.gauge, None, "tilted captures pin every parameter");
        let t = truth(&cell);
        let d = |a: &DensoPose, b: &DensoPose| {
            (a.to_isometry().to_homogeneous() - b.to_isometry().to_homogeneous()).norm()
        };
        assert!(
            d(&f.params.hand_to_camera, &t.hand_to_camera) < 1e-4,
            "{f:?}"
        );
        assert!(
            d(&f.params.base_to_tablet, &t.base_to_tablet) < 1e-4,
            "{f:?}"
        );
        for (a, b) in f.params.pen_tip.iter().zip(t.pen_tip) {
            assert!((a - b).abs() < 1e-4, "{f:?}");
        }
        assert!(f.residuals.camera_rms_mm < 1e-5 && f.residuals.touch_rms_mm < 1e-5);
    }
}

#[test]
fn straight_down_captures_name_the_gauge_and_still_aim_right() {
    let cell = Cell::alternative();
    let ds = recorder(&cell, true)
        .record(&cell, &RecordingNoise::NONE, 1)
        .unwrap();
    let f = fit(&ds);
    let gauge = f.gauge.as_deref().expect("the gauge is named");
    assert!(gauge.contains("camera's z is held at 0"), "{gauge}");
    assert_eq!(f.params.hand_to_camera.z, 0.0);
    // The pen's height relative to the camera is what the truth has.
    let t = truth(&cell);
    let rel = f.params.pen_tip[2] - f.params.hand_to_camera.z;
    assert!(
        (rel - (t.pen_tip[2] - t.hand_to_camera.z)).abs() < 1e-4,
        "{f:?}"
    );
    let held = held_out(&cell, true)
        .record(&cell, &RecordingNoise::NONE, 2)
        .unwrap();
    let [mean, _] = target_errors(&cell, &held, &f.params);
    assert!(mean < 1e-4, "straight-down targets are exact: {mean}");
}

#[test]
fn one_bad_sample_is_set_aside_and_named() {
    let cell = Cell::paper();
    let mut ds = recorder(&cell, false)
        .record(&cell, &RecordingNoise::DEFAULT, 3)
        .unwrap();
    let clean = fit(&ds);
    ds.captures[1].landmarks[5].depth_mm += 15.0;
    let bad = fit(&ds);
    assert!(
        bad.downweighted
            .iter()
            .any(|d| d.at == "captures[1].landmarks[5]" && d.weight < 0.2),
        "{:?}",
        bad.downweighted
    );
    // The noise estimates and the aim barely move.
    assert!(
        (bad.noise.depth_mm - clean.noise.depth_mm).abs() < 0.1 * clean.noise.depth_mm,
        "{:?} vs {:?}",
        bad.noise,
        clean.noise
    );
    let held = held_out(&cell, false)
        .record(&cell, &RecordingNoise::DEFAULT, 4)
        .unwrap();
    let a = target_errors(&cell, &held, &clean.params)[0];
    let b = target_errors(&cell, &held, &bad.params)[0];
    assert!(
        (b - a).abs() < 0.05 * a,
        "clean {a} mm, with the bad sample {b} mm"
    );
}

/// Issue 14's acceptance, held-out part: over 30 seeded random cells (half
/// four-axis) and both built-in cells, targets seen from two poses the fit
/// never used, against the true parameters' targets from the same
/// measurements.
#[test]
fn targets_from_unseen_poses_are_nearly_as_good_as_the_truths() {
    let mut ratios = Vec::new();
    let mut plane_ratios = Vec::new();
    let mut capture_ratios = Vec::new();
    for (i, c) in study_cells().iter().enumerate() {
        let (ds, held) = study_recordings(i, c);
        let (name, cell, four_axis) = c;
        let seed = 50 + i as u64;
        // A fresh image from the capture pose itself (the operator's).
        let mut at_capture = held_out(cell, *four_axis);
        at_capture.captures = vec![cell.capture_pose];
        let at_capture = at_capture
            .record(cell, &RecordingNoise::DEFAULT, seed + 2000)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let f = fit(&ds);
        let got = target_errors(cell, &held, &f.params);
        let best = target_errors(cell, &held, &truth(cell));
        let r = got[0] / best[0];
        let rp = got[1] / best[1];
        let rc = target_errors(cell, &at_capture, &f.params)[0]
            / target_errors(cell, &at_capture, &truth(cell))[0];
        capture_ratios.push(rc);
        eprintln!(
            "{name:12} four_axis {four_axis:5}: fit {:.3} mm, truth {:.3} mm, ratio {r:.3}; \
             in-plane {:.3} / {:.3} = {rp:.3}; at the capture pose {rc:.3}; noise {:?}",
            got[0], best[0], got[1], best[1], f.noise
        );
        ratios.push(r);
        plane_ratios.push(rp);
    }
    let stats = |v: &[f64]| {
        (
            v.iter().sum::<f64>() / v.len() as f64,
            v.iter().copied().fold(f64::MIN, f64::max),
        )
    };
    let (mean, worst) = stats(&ratios);
    let (pmean, pworst) = stats(&plane_ratios);
    let (cmean, cworst) = stats(&capture_ratios);
    eprintln!(
        "{} cells: 3-D ratio mean {mean:.3}, worst {worst:.3}; in-plane mean {pmean:.3}, worst \
         {pworst:.3}; at the capture pose mean {cmean:.3}, worst {cworst:.3}",
        ratios.len()
    );
    assert!(mean <= 1.10, "mean ratio {mean}");
    assert!(worst <= 1.25, "worst ratio {worst}");
    assert!(cmean <= 1.10, "at the capture pose: mean ratio {cmean}");
    assert!(cworst <= 1.25, "at the capture pose: worst ratio {cworst}");
    // In the screen's plane alone the distances are smaller (the height is
    // left out), so the same few µm of difference move the ratio more:
    // measured 1.096 mean and 1.269 worst over these 32 cells.
    assert!(pmean <= 1.20, "in-plane mean ratio {pmean}");
    assert!(pworst <= 1.50, "in-plane worst ratio {pworst}");
}

#[test]
fn the_problem_sees_every_capture_and_touch() {
    let cell = Cell::paper();
    let ds = recorder(&cell, true)
        .record(&cell, &RecordingNoise::NONE, 1)
        .unwrap();
    let p = Problem3d::new(&ds);
    assert!(p.gauge_open);
    let seen: usize = ds.captures.iter().map(|c| c.landmarks.len()).sum();
    let f = fit(&ds);
    assert_eq!(f.counts, [seen, ds.touches.len()]);
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("tabletcal-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn pose_arg(p: &DensoPose) -> String {
    p.to_array().map(|v| format!("{v}")).join(",")
}

#[test]
fn calibrate_fits_a_version_2_dataset_in_3_d_and_target_aims_from_an_unseen_pose() {
    use harness::cli;
    use std::process::ExitCode;
    let cell = Cell::paper();
    let ds = recorder(&cell, false)
        .record(&cell, &RecordingNoise::DEFAULT, 11)
        .unwrap();
    let dir = temp_dir("htm3d");
    let data = dir.join("v2.json");
    std::fs::write(&data, ds.to_json()).unwrap();
    // The default model for a version-2 dataset is the 3-D one.
    let (code, text) = cli(&["calibrate", data.to_str().unwrap(), "--json"]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["model"], "htm3d");
    assert_eq!(v["calibration3d"]["fit"]["gauge"], serde_json::Value::Null);
    let cal = dir.join("cal.json");
    std::fs::write(&cal, &text).unwrap();
    let (code, table) = cli(&["calibrate", data.to_str().unwrap(), "--model", "htm3d"]);
    assert_eq!(code, ExitCode::SUCCESS);
    assert!(
        table.contains("camera in hand") && table.contains("noise (estimated)"),
        "{table}"
    );

    // A landmark seen from a pose the fit never used.
    let held = held_out(&cell, false)
        .record(&cell, &RecordingNoise::DEFAULT, 12)
        .unwrap();
    let c = &held.captures[1];
    let l = c.landmarks[c.landmarks.len() / 2];
    let (code, text) = cli(&[
        "target",
        cal.to_str().unwrap(),
        "--uv",
        &format!("{},{}", l.image.u, l.image.v),
        "--depth",
        &format!("{}", l.depth_mm),
        "--image-pose",
        &pose_arg(&c.hand),
        "--yaw",
        "30",
        "--json",
    ]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    let t: serde_json::Value = serde_json::from_str(&text).unwrap();
    let pose: DensoPose = serde_json::from_value(t["pose"].clone()).unwrap();
    assert_eq!(t["image_pose_assumed"], false);
    assert_eq!([pose.rx, pose.ry, pose.rz], [180.0, 0.0, 150.0]);
    let miss = (cell.pen_tip_in_base(&pose) - cell.page_to_base(l.page.x, l.page.y)).norm();
    assert!(miss < 2.0, "the pen tip lands {miss} mm from the landmark");
    // The same request through the library gives the same pose.
    let loaded: rigid::Calibration3d = serde_json::from_value(v["calibration3d"].clone()).unwrap();
    let o = DensoPose::downward(0.0, 0.0, 0.0, 30.0);
    let want = loaded.fit.params.target(
        &loaded.intrinsics,
        &c.hand,
        [l.image.u, l.image.v],
        l.depth_mm,
        [o.rx, o.ry, o.rz],
    );
    assert!((want.x - pose.x).abs() < 1e-9 && (want.z - pose.z).abs() < 1e-9);

    // The exports carry the real z (tilted captures pin it).
    let out = dir.join("export");
    let (code, text) = cli(&[
        "export",
        cal.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("transforms.json")).unwrap())
            .unwrap();
    let camera_z = json["transforms"]["hand→camera"]["translation_mm"][2]
        .as_f64()
        .unwrap();
    let pen_z = json["hand→pen_tip"]["z_mm"].as_f64().unwrap();
    assert!(
        (camera_z - cell.hand_to_camera.z).abs() < 1.5,
        "camera z {camera_z}"
    );
    assert!((pen_z - cell.pen_tip[2]).abs() < 1.5, "pen z {pen_z}");
    let yaml = std::fs::read_to_string(out.join("hand_to_camera.yaml")).unwrap();
    assert!(
        yaml.contains(&format!("    z: {}", camera_z / 1000.0)),
        "{yaml}"
    );
    let tool = std::fs::read_to_string(out.join("pen_tool.txt")).unwrap();
    assert!(tool.contains(&format!("Z = {pen_z:.4}")), "{tool}");

    // No image pose: the capture pose, and the text form says so.
    let l0 = ds.captures[0].landmarks[4];
    let (code, text) = cli(&[
        "target",
        cal.to_str().unwrap(),
        "--uv",
        &format!("{},{}", l0.image.u, l0.image.v),
        "--depth",
        &format!("{}", l0.depth_mm),
        "--rotation",
        "178,3,170",
    ]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    assert!(
        text.contains("the capture pose: no --image-pose given"),
        "{text}"
    );
    assert!(text.contains("RX 178.000  RY 3.000  RZ 170.000"), "{text}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn target_refuses_what_a_calibration_cannot_do_naming_the_argument() {
    use harness::cli;
    use std::process::ExitCode;
    use tabletcal::cli::EXIT_BAD_INPUT;
    let cell = Cell::paper();
    let ds = recorder(&cell, true)
        .record(&cell, &RecordingNoise::DEFAULT, 13)
        .unwrap();
    let dir = temp_dir("htm3d-bad");
    let data = dir.join("v2.json");
    std::fs::write(&data, ds.to_json()).unwrap();
    let fit_with = |model: &str| {
        let (code, text) = cli(&[
            "calibrate",
            data.to_str().unwrap(),
            "--model",
            model,
            "--seed",
            "1",
            "--json",
        ]);
        assert_eq!(code, ExitCode::SUCCESS, "{text}");
        let path = dir.join(format!("{model}.json"));
        std::fs::write(&path, text).unwrap();
        path
    };
    let (rigid_cal, planar_cal) = (fit_with("htm3d"), fit_with("htm"));
    let moved = DensoPose {
        x: cell.capture_pose.x + 20.0,
        ..cell.capture_pose
    };
    let run = |cal: &std::path::Path, extra: &[&str]| {
        let mut args = vec![
            "target",
            cal.to_str().unwrap(),
            "--uv",
            "320,240",
            "--depth",
            "170",
        ];
        args.extend_from_slice(extra);
        cli(&args).0
    };
    let bad = ExitCode::from(EXIT_BAD_INPUT);
    // A planar calibration holds at its capture pose only.
    assert_eq!(run(&planar_cal, &["--image-pose", &pose_arg(&moved)]), bad);
    assert_eq!(
        run(
            &planar_cal,
            &["--image-pose", &pose_arg(&cell.capture_pose)]
        ),
        ExitCode::SUCCESS
    );
    assert_eq!(
        run(&rigid_cal, &["--image-pose", &pose_arg(&moved)]),
        ExitCode::SUCCESS
    );
    // A 3-D calibration knows the hand's z.
    assert_eq!(run(&rigid_cal, &["--hand-z", "100"]), bad);
    let behind = [
        "target",
        rigid_cal.to_str().unwrap(),
        "--uv",
        "320,240",
        "--depth",
        "-3",
    ];
    assert_eq!(cli(&behind).0, bad);
    // A 3-D calibration has its z's: --camera-z/--pen-z are refused, and it
    // is not a planar one for the planar-only commands.
    let exported = dir.join("export");
    let export = |extra: &[&str]| {
        let mut a = vec![
            "export",
            rigid_cal.to_str().unwrap(),
            "--out",
            exported.to_str().unwrap(),
        ];
        a.extend_from_slice(extra);
        cli(&a)
    };
    assert_eq!(export(&["--pen-z", "150"]).0, bad);
    let (code, text) = export(&[]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    assert!(
        text.contains("camera's z is held at 0"),
        "straight-down poses: {text}"
    );
    let (code, _) = cli(&[
        "recalibrate-pen",
        rigid_cal.to_str().unwrap(),
        data.to_str().unwrap(),
        "--out",
        dir.join("pen.json").to_str().unwrap(),
    ]);
    assert_eq!(code, bad);
    // A broken 3-D calibration names the field.
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&rigid_cal).unwrap()).unwrap();
    v["calibration3d"]["fit"]["params"]["pen_tip"] = serde_json::json!([1, 2]);
    let broken = dir.join("broken.json");
    std::fs::write(&broken, v.to_string()).unwrap();
    let e = tabletcal::usage::load_any(&broken).unwrap_err().to_string();
    assert!(e.starts_with("at calibration3d.fit.params.pen_tip"), "{e}");
    assert_eq!(run(&broken, &[]), bad);
    std::fs::remove_dir_all(&dir).ok();
}

/// Issue 15: touches that aim at no landmark (the robot's automatic ones)
/// have no planar start; the 3-D fit then starts from the touches alone (the
/// pen and the screen from the contacts, the camera from the captures) and
/// lands where the planar start's fit of the same samples does, on arms with
/// six axes and four. `tabletcal calibrate` says which start it took.
#[test]
fn touches_aimed_at_no_landmark_are_fitted_from_the_touches_alone() {
    use harness::cli;
    use std::process::ExitCode;
    let cells = [
        ("paper", Cell::paper(), false),
        ("alternative", Cell::alternative(), true),
        ("random 1003", Cell::random(1003), false),
        ("random 1004", Cell::random(1004), true),
    ];
    for (i, (name, cell, four_axis)) in cells.iter().enumerate() {
        let seed = 70 + i as u64;
        let ds = recorder(cell, *four_axis)
            .record(cell, &RecordingNoise::DEFAULT, seed)
            .unwrap();
        let held = held_out(cell, *four_axis)
            .record(cell, &RecordingNoise::DEFAULT, seed + 1000)
            .unwrap();
        let mut auto = ds.clone();
        for t in &mut auto.touches {
            t.landmark = None;
        }
        let why = rigid::calibrate(&auto, 1).unwrap_err().to_string();
        assert!(why.starts_with("the planar start"), "{name}: {why}");
        let (f, planar) = rigid::calibrate_any(&auto, 1).expect("the touches' start");
        assert!(planar.is_none(), "{name}: started from the touches");
        let by_planar = fit(&ds);
        let got = target_errors(cell, &held, &f.params)[0];
        let same = target_errors(cell, &held, &by_planar.params)[0];
        let best = target_errors(cell, &held, &truth(cell))[0];
        eprintln!(
            "{name:12} four_axis {four_axis:5}: from the touches {got:.4} mm, from the planar \
             start {same:.4} mm, truth {best:.4} mm"
        );
        assert!((got - same).abs() < 0.01, "{name}: {got} vs {same}");
        assert!(got <= 1.25 * best, "{name}: {got} vs truth {best}");
    }
    // Through the command line, which says where it started.
    let cell = Cell::paper();
    let mut auto = recorder(&cell, false)
        .record(&cell, &RecordingNoise::DEFAULT, 5)
        .unwrap();
    for t in &mut auto.touches {
        t.landmark = None;
    }
    let dir = temp_dir("touches-alone");
    let data = dir.join("auto.json");
    std::fs::write(&data, auto.to_json()).unwrap();
    let (code, text) = cli(&["calibrate", data.to_str().unwrap()]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    assert!(text.contains("from the touches alone"), "{text}");
    let (code, text) = cli(&["calibrate", data.to_str().unwrap(), "--json"]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["calibration3d"]["planar_start"], serde_json::json!([]));
}
