//! The 3-D model's quality report on simulated cells of known truth: its
//! expected touching error tracks the error targets from unseen poses really
//! make, and its warnings name one capture, too little pose variety, the
//! gauge and a bad sample.

use tabletcal::calibration::quality::rigid::{self as quality3d, CameraFolds, Quality3d};
use tabletcal::calibration::rigid;
use tabletcal::dataset::DatasetV2;
use tabletcal::geometry::DensoPose;
use tabletcal::sim::cell::Cell;
use tabletcal::sim::recording::RecordingNoise;

use crate::rigid::{recorder, study_cells, study_recordings, target_errors};

fn report(ds: &DatasetV2) -> (rigid::RigidFit, Quality3d) {
    let f = rigid::calibrate(ds, 1).expect("the 3-D fit runs").0;
    let q = quality3d::assess(ds, &f).expect("the report runs");
    (f, q)
}

/// The 30 random cells and both built-in ones of the any-pose study, each:
/// the report's expected touching error against the in-plane error targets
/// seen from two unseen poses really make (the tablet's measure of it).
#[test]
fn the_expected_touching_error_tracks_the_real_one_from_unseen_poses() {
    let mut ratios = Vec::new();
    for (i, c) in study_cells().iter().enumerate() {
        let (ds, held) = study_recordings(i, c);
        let (name, cell, four_axis) = c;
        let (f, q) = report(&ds);
        assert_eq!(q.camera_folds, CameraFolds::Captures { k: 3 });
        let real = target_errors(cell, &held, &f.params)[1];
        let r = q.expected_touch_error_mm / real;
        eprintln!(
            "{name:12} four_axis {four_axis:5}: expected {:.3} mm (in-sample {:.3}), real {real:.3} \
             mm, ratio {r:.3}; {} refits, camera {:.3} touch {:.3} mm rms, touch noise {:.3} h {:.2} fit {:.3}",
            q.expected_touch_error_mm,
            q.in_sample_touch_error_mm,
            q.refits,
            q.held_out_camera_rms_mm,
            q.held_out_touch_rms_mm,
            q.touch_noise_mm,
            q.touch_leverage,
            f.noise.touch_plane_mm
        );
        ratios.push(r);
    }
    let within = ratios.iter().filter(|r| (0.8..=1.2).contains(*r)).count();
    let (lo, hi) = ratios
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), r| (a.min(*r), b.max(*r)));
    eprintln!(
        "{} cells: expected/real within 20 % on {within}, from {lo:.3} to {hi:.3}",
        ratios.len()
    );
    assert!(
        within * 5 >= ratios.len() * 4,
        "within 20 % on {within} of {} cells",
        ratios.len()
    );
}

fn codes(q: &Quality3d) -> Vec<&str> {
    q.warnings.iter().map(|w| w.code.as_str()).collect()
}

#[test]
fn a_tilted_three_capture_set_gets_no_warning_and_every_sample_held_out() {
    let cell = Cell::paper();
    let ds = recorder(&cell, false)
        .record(&cell, &RecordingNoise::DEFAULT, 7)
        .unwrap();
    let (_, q) = report(&ds);
    assert!(q.warnings.is_empty(), "{:?}", q.warnings);
    assert_eq!(q.touch_folds, ds.touches.len(), "one touch per fold");
    assert_eq!(q.refits, ds.touches.len().max(3));
    let seen: usize = ds.captures.iter().map(|c| c.landmarks.len()).sum();
    assert_eq!(
        q.per_capture.iter().map(|c| c.landmarks).sum::<usize>(),
        seen,
        "every camera point held out once"
    );
    assert_eq!(q.uncertainty.len(), 15, "no gauge: all 15 parameters");
    assert!(
        q.uncertainty
            .iter()
            .all(|s| s.stderr > 0.0 && s.stderr < 1.0)
    );
    // The held-out figure is the larger: the in-sample one flatters.
    assert!(q.held_out_camera_rms_mm > 0.0 && q.expected_touch_error_mm > 0.05);
}

#[test]
fn one_capture_is_held_out_by_landmark_and_warned_about() {
    let cell = Cell::paper();
    let mut r = recorder(&cell, false);
    r.captures.truncate(1);
    let ds = r.record(&cell, &RecordingNoise::DEFAULT, 8).unwrap();
    let (_, q) = report(&ds);
    assert_eq!(q.camera_folds, CameraFolds::Landmarks { k: 8 });
    assert!(codes(&q).contains(&"one_capture"), "{:?}", q.warnings);
    // A single straight-down capture also leaves the gauge open.
    assert!(codes(&q).contains(&"gauge"), "{:?}", q.warnings);
    assert_eq!(q.uncertainty.len(), 14, "the held camera z has no error");
}

#[test]
fn captures_from_nearly_one_pose_and_touches_at_one_yaw_are_warned_about() {
    let cell = Cell::paper();
    let mut r = recorder(&cell, false);
    let p = r.captures[0];
    r.captures = vec![
        p,
        DensoPose::new(p.x + 5.0, p.y, p.z, p.rx, p.ry, p.rz + 3.0),
        DensoPose::new(p.x, p.y - 5.0, p.z + 5.0, p.rx, p.ry, p.rz - 3.0),
    ];
    for t in &mut r.touches {
        t.orientation = [180.0, 0.0, 180.0];
    }
    let ds = r.record(&cell, &RecordingNoise::DEFAULT, 9).unwrap();
    let (_, q) = report(&ds);
    let w = codes(&q);
    assert!(w.contains(&"little_pose_variety"), "{:?}", q.warnings);
    assert!(w.contains(&"touches_one_orientation"), "{:?}", q.warnings);
    let variety = &q.warnings[w.iter().position(|c| *c == "little_pose_variety").unwrap()];
    assert!(
        variety.message.contains("3 captures"),
        "{}",
        variety.message
    );
}

#[test]
fn a_bad_sample_is_named_in_the_warnings() {
    let cell = Cell::paper();
    let mut ds = recorder(&cell, false)
        .record(&cell, &RecordingNoise::DEFAULT, 3)
        .unwrap();
    ds.captures[1].landmarks[5].depth_mm += 15.0;
    let (_, q) = report(&ds);
    let bad = q
        .warnings
        .iter()
        .find(|w| w.code == "downweighted")
        .expect("the bad sample is warned about");
    assert!(
        bad.message.contains("captures[1].landmarks[5]"),
        "{}",
        bad.message
    );
}

#[test]
fn too_few_touches_to_hold_out_is_refused_in_words() {
    let cell = Cell::paper();
    let mut ds = recorder(&cell, false)
        .record(&cell, &RecordingNoise::DEFAULT, 3)
        .unwrap();
    let f = rigid::calibrate(&ds, 1).unwrap().0;
    ds.touches.truncate(1);
    let err = quality3d::assess(&ds, &f).unwrap_err().to_string();
    assert!(err.contains("at least 2") && err.contains("has 1"), "{err}");
}

#[test]
fn the_quality_command_reports_a_version_2_dataset_in_3_d() {
    use harness::cli;
    use std::process::ExitCode;
    let cell = Cell::paper();
    let ds = recorder(&cell, false)
        .record(&cell, &RecordingNoise::DEFAULT, 12)
        .unwrap();
    let dir = std::env::temp_dir().join(format!("tabletcal-quality3d-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let data = dir.join("v2.json");
    std::fs::write(&data, ds.to_json()).unwrap();
    let path = data.to_str().unwrap();
    // The default model for a version-2 dataset is the 3-D one, as in calibrate.
    let (code, text) = cli(&["quality", path, "--json"]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    let q: Quality3d = serde_json::from_str(&text).expect("the JSON is a 3-D report");
    // The same as the library's report of the same fit (seed 1).
    let cal = rigid::Calibration3d::of(&ds, 1).unwrap();
    assert_eq!(q, quality3d::assess(&ds, &cal.fit).unwrap());
    let (code, text) = cli(&["quality", path]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    eprintln!("{text}");
    for want in [
        "model htm3d, 3 captures",
        "held out: each of the 3 captures",
        "expected touching error",
        "standard errors (1σ):",
        "pen z",
        "warnings: none",
    ] {
        assert!(text.contains(want), "{want:?} missing in\n{text}");
    }
    // The planar report is still there for the same file.
    let (code, text) = cli(&["quality", path, "--model", "htm", "--json"]);
    assert_eq!(code, ExitCode::SUCCESS, "{text}");
    assert!(text.contains("\"model\": \"htm\""), "{text}");
    // Options of the planar report are refused with the 3-D one.
    for extra in [
        &["--k-fold", "3"][..],
        &["--map", "x.svg"],
        &["--cold-refits"],
    ] {
        let mut a = vec!["quality", path, "--model", "htm3d"];
        a.extend_from_slice(extra);
        let (code, _) = cli(&a);
        assert_eq!(code, ExitCode::from(2), "{extra:?}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Per cell: the RMS in-plane distance of the pen tip from the true point
/// over every target aimed from the two unseen poses, against the RMS of
/// the uncertainty the calibration predicts for each.
fn predicted_against_real(i: usize, c: &(String, Cell, bool)) -> (f64, f64) {
    use tabletcal::calibration::HandOrientation;
    use tabletcal::usage::anywhere;
    use tabletcal::usage::map::Aim;
    let (ds, held) = study_recordings(i, c);
    let cell = &c.1;
    let cal = rigid::Calibration3d::of(&ds, 1).unwrap();
    let k = cell.screen.mm_per_css_px();
    let (mut real, mut predicted, mut n) = (0.0, 0.0, 0.0);
    for c in &held.captures {
        for (j, l) in c.landmarks.iter().enumerate() {
            let aim = Aim::Pixel {
                u: l.image.u,
                v: l.image.v,
                depth: l.depth_mm,
            };
            let yaw = HandOrientation::Yaw([-60.0, 0.0, 60.0][j % 3]);
            // The unseen poses see a little beyond what the fit's captures
            // saw: those targets are extrapolations, and counted too.
            let t = anywhere::target(&cal, &aim, Some(c.hand), &yaw, true).unwrap();
            let area = t.area.expect("a new calibration keeps its area");
            assert!(area.height_mm < 2.0, "{area:?}");
            let tip = cell.pen_tip_in_base(&t.pose);
            let s = cell.base_to_page(&tip);
            let e = k * (s.x - l.page.x).hypot(s.y - l.page.y);
            let u = t
                .uncertainty
                .expect("a new calibration keeps its covariance");
            assert!(u.parameters_mm < u.with_sighting_mm);
            real += e * e;
            predicted += u.with_sighting_mm.powi(2);
            n += 1.0;
        }
    }
    ((real / n).sqrt(), (predicted / n).sqrt())
}

/// The target's predicted uncertainty (the parameters' covariance and the
/// sighting's estimated noise) against the real in-plane error of targets
/// from unseen poses, over 12 of the study's cells.
#[test]
fn a_3d_targets_uncertainty_is_the_size_of_its_real_error() {
    let mut ratios = Vec::new();
    for (s, c) in study_cells().iter().take(12).enumerate() {
        let (real, predicted) = predicted_against_real(s, c);
        let r = real / predicted;
        eprintln!("random {s:2}: real {real:.3} mm RMS, predicted {predicted:.3} mm, ratio {r:.3}");
        ratios.push(r);
    }
    let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
    eprintln!("mean ratio {mean:.3}");
    assert!((0.8..=1.25).contains(&mean), "mean real/predicted {mean}");
    assert!(ratios.iter().all(|r| (0.6..=1.6).contains(r)), "{ratios:?}");
}

/// A point beside the recorded area, or well off the screen, is refused in
/// words unless extrapolation is allowed; a calibration saved before the
/// area was kept is not checked.
#[test]
fn a_3d_target_outside_the_calibrated_area_is_refused_unless_allowed() {
    use tabletcal::calibration::HandOrientation;
    use tabletcal::usage::anywhere;
    use tabletcal::usage::map::Aim;
    let cell = Cell::paper();
    let ds = recorder(&cell, false)
        .record(&cell, &RecordingNoise::DEFAULT, 5)
        .unwrap();
    let mut cal = rigid::Calibration3d::of(&ds, 1).unwrap();
    let c = &ds.captures[0];
    let l = &c.landmarks[0];
    let yaw = HandOrientation::Yaw(0.0);
    let at = |u: f64, v: f64, depth: f64| Aim::Pixel { u, v, depth };
    let inside = anywhere::target(
        &cal,
        &at(l.image.u, l.image.v, l.depth_mm),
        None,
        &yaw,
        false,
    );
    assert!(inside.is_ok(), "{inside:?}");
    // 60 mm nearer the camera: off the screen's plane.
    let high = at(l.image.u, l.image.v, l.depth_mm - 60.0);
    let err = anywhere::target(&cal, &high, None, &yaw, false).unwrap_err();
    assert!(err.height_mm > 50.0 && err.height_mm < 70.0, "{err:?}");
    let text = err.to_string();
    assert!(
        text.contains("off the screen's plane") && text.contains("allow extrapolation"),
        "{text}"
    );
    let allowed = anywhere::target(&cal, &high, None, &yaw, true).unwrap();
    assert!(!allowed.area.unwrap().inside);
    // Beside the page: the image's corner is off the recorded area's hull
    // when the depth puts it on the screen's plane extended.
    let corner = at(2.0, 2.0, l.depth_mm);
    let err = anywhere::target(&cal, &corner, None, &yaw, false).unwrap_err();
    assert!(err.beside_mm > 1.0, "{err:?}");
    // An older calibration file (no area, no covariance) aims as before.
    cal.area.clear();
    cal.covariance.clear();
    let old = anywhere::target(&cal, &corner, None, &yaw, false).unwrap();
    assert!(old.area.is_none() && old.uncertainty.is_none());
}

/// README's limits of the calibrated area, at their edges: a point 0.9 mm
/// beside the recorded hull (on the screen) is aimed at and one 1.1 mm beside
/// it is refused; a point over the hull 19 mm off the screen's plane is aimed
/// at and one 21 mm off it is refused. The points are placed in the fitted
/// tablet frame and seen from the capture pose, so the fit's own error does
/// not move them.
#[test]
fn the_calibrated_area_ends_one_mm_beside_the_hull_and_twenty_mm_off_the_screen() {
    use nalgebra::Point3;
    use tabletcal::calibration::HandOrientation;
    use tabletcal::usage::anywhere::{self, AREA_HEIGHT_MM, AREA_TOLERANCE_MM};
    use tabletcal::usage::map::Aim;
    assert_eq!((AREA_TOLERANCE_MM, AREA_HEIGHT_MM), (1.0, 20.0));
    let cell = Cell::paper();
    let ds = recorder(&cell, false)
        .record(&cell, &RecordingNoise::DEFAULT, 5)
        .unwrap();
    let cal = rigid::Calibration3d::of(&ds, 1).unwrap();
    let p = &cal.fit.params;
    let camera = p.base_to_camera(&cal.capture_pose).inverse() * p.base_to_tablet.to_isometry();
    let aim = |x: f64, y: f64, z: f64| {
        let c = camera * Point3::new(x, y, z);
        anywhere::target(
            &cal,
            &Aim::Camera {
                x: c.x,
                y: c.y,
                z: c.z,
            },
            None,
            &HandOrientation::Yaw(0.0),
            false,
        )
    };
    // The middle of the hull's first edge and its outward normal (the hull
    // runs counter-clockwise).
    let (a, b) = (cal.area[0], cal.area[1]);
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = dx.hypot(dy);
    let (nx, ny) = (dy / len, -dx / len);
    let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
    let beside = |d: f64| aim(mid[0] + d * nx, mid[1] + d * ny, 0.0);
    let near = beside(0.9).expect("0.9 mm beside the hull is inside the area");
    let place = near.area.expect("the area is kept");
    assert!((place.beside_mm - 0.9).abs() < 1e-6, "{place:?}");
    let err = beside(1.1).expect_err("1.1 mm beside the hull is outside");
    assert!((err.beside_mm - 1.1).abs() < 1e-6, "{err:?}");
    // Over the hull's centre, off the plane.
    let n = cal.area.len() as f64;
    let (cx, cy) = (
        cal.area.iter().map(|q| q[0]).sum::<f64>() / n,
        cal.area.iter().map(|q| q[1]).sum::<f64>() / n,
    );
    for side in [1.0, -1.0] {
        let up = aim(cx, cy, 19.0 * side).expect("19 mm off the screen is inside");
        assert!((up.area.unwrap().height_mm - 19.0).abs() < 1e-6);
        let err = aim(cx, cy, 21.0 * side).expect_err("21 mm off the screen is outside");
        assert!(
            (err.height_mm - 21.0).abs() < 1e-6 && err.beside_mm == 0.0,
            "{err:?}"
        );
    }
}
