//! Camera frames and landmark detection against the simulated camera's ground
//! truth: accuracy, any grid and ids, every named failure, hostile images, the
//! file format and the overlay.

use protocol::layout::{GridOrder, Landmark, Layout};
use tabletcal::camera::{CameraError, FileSource, Frame, FrameSource};
use tabletcal::sim::camera::{DarkBar, DepthHole, SimCamera, SimCameraConfig, Speck, render};
use tabletcal::sim::cell::Cell;
use tabletcal::vision::{
    self, Detection, DetectorConfig, LandmarkProblem, Problem, VisionError, analyse, detect,
};

/// Centre errors (px) and depth errors (mm) of a detection against the cell.
fn errors(cell: &Cell, detection: &Detection) -> Vec<(u32, f64, f64)> {
    assert_eq!(detection.landmarks.len(), cell.layout.len());
    cell.layout
        .landmarks
        .iter()
        .map(|l| {
            let (u, v, z) = cell.image_of_page_point(l.x, l.y).unwrap();
            let o = detection.get(l.id).expect("every id observed");
            ((l.id), (o.u - u).hypot(o.v - v), o.depth_mm - z)
        })
        .collect()
}

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (n, s) = values.fold((0usize, 0.0), |(n, s), x| (n + 1, s + x * x));
    (s / n as f64).sqrt()
}

fn five_by_five() -> Layout {
    Layout::even_grid(5, 5, (400.0, 1040.0), (150.0, 550.0), GridOrder::Snake)
}

fn problems(err: VisionError) -> Vec<LandmarkProblem> {
    match err {
        VisionError::Landmarks(p) => p,
        other => panic!("expected per-landmark problems, got {other}"),
    }
}

/// Detects `frame` against `layout` with the default detector, expecting it
/// to fail on exactly one landmark, `id`: that problem and the error's text.
fn only_problem(frame: &Frame, layout: &Layout, id: u32) -> (Problem, String) {
    let err = detect(frame, layout, &DetectorConfig::default()).unwrap_err();
    let text = err.to_string();
    let mut p = problems(err);
    assert_eq!(p.len(), 1, "{text}");
    assert_eq!(p[0].id, id, "{text}");
    (p.remove(0).problem, text)
}

#[test]
fn noiseless_centres_are_within_a_tenth_of_a_pixel() {
    for layout in [Layout::paper(), five_by_five()] {
        let cell = Cell {
            layout,
            ..Cell::paper()
        };
        let frame = render(&cell, &SimCameraConfig::noiseless(), 0);
        let detection = detect(&frame, &cell.layout, &DetectorConfig::default()).unwrap();
        let errs = errors(&cell, &detection);
        let worst = errs.iter().map(|e| e.1).fold(0.0, f64::max);
        let worst_depth = errs.iter().map(|e| e.2.abs()).fold(0.0, f64::max);
        println!(
            "{} landmarks, noiseless: worst centre error {worst:.4} px, worst depth error {worst_depth:.3} mm, fit residual {:.4} px",
            cell.layout.len(),
            detection.fit_residual_px
        );
        assert!(worst <= 0.1, "{errs:?}");
        assert!(worst_depth <= 0.2, "{errs:?}");
    }
}

#[test]
fn noisy_centres_are_within_three_tenths_rms_and_depth_within_the_noise() {
    let config = SimCameraConfig::default();
    for layout in [Layout::paper(), five_by_five()] {
        let cell = Cell {
            layout,
            ..Cell::paper()
        };
        let mut centre = Vec::new();
        let mut depth = Vec::new();
        for seed in 0..6 {
            let frame = render(&cell, &config, seed);
            let detection = detect(&frame, &cell.layout, &DetectorConfig::default())
                .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
            for (_, c, d) in errors(&cell, &detection) {
                centre.push(c);
                depth.push(d);
            }
        }
        let centre_rms = rms(centre.iter().copied());
        let depth_worst = depth.iter().map(|d| d.abs()).fold(0.0, f64::max);
        println!(
            "{} landmarks × 6 seeds, default noise: centre RMS {centre_rms:.4} px (worst {:.4}), depth RMS {:.3} mm (worst {depth_worst:.3}; noise sigma {} mm)",
            cell.layout.len(),
            centre.iter().copied().fold(0.0, f64::max),
            rms(depth.iter().copied()),
            config.depth_noise_mm
        );
        assert!(centre_rms <= 0.3);
        assert!(depth_worst <= config.depth_noise_mm);
    }
}

/// Where the camera sees landmark `id` of the cell's layout.
fn truth(cell: &Cell, id: u32) -> (f64, f64) {
    let l = cell.layout.get(id).unwrap();
    let (u, v, _) = cell.image_of_page_point(l.x, l.y).unwrap();
    (u, v)
}

/// The default camera with a pen-like dark bar lying over landmark `id`.
fn pen_over(cell: &Cell, id: u32) -> SimCameraConfig {
    let (u, v) = truth(cell, id);
    SimCameraConfig {
        bars: vec![DarkBar {
            from: [u - 20.0, v - 15.0],
            to: [u + 90.0, v + 60.0],
            width_px: 9.0,
            darkness: 0.85,
        }],
        ..SimCameraConfig::default()
    }
}

/// The largest centre error (px) of a detection against the cell.
fn worst_centre(cell: &Cell, detection: &Detection) -> f64 {
    errors(cell, detection)
        .iter()
        .map(|e| e.1)
        .fold(0.0, f64::max)
}

#[test]
fn any_ids_in_any_order_are_assigned() {
    // A 5×5 grid listed in a scrambled order with ids that are not indices.
    let grid = five_by_five();
    let mut landmarks: Vec<Landmark> = grid
        .landmarks
        .iter()
        .enumerate()
        .map(|(k, l)| Landmark {
            id: 1000 + ((k as u32 * 7) % 25) * 3,
            ..*l
        })
        .collect();
    landmarks.reverse();
    landmarks.swap(3, 17);
    let cell = Cell {
        layout: Layout { landmarks },
        ..Cell::paper()
    };
    let frame = render(&cell, &SimCameraConfig::default(), 11);
    let detection = detect(&frame, &cell.layout, &DetectorConfig::default()).unwrap();
    let order: Vec<u32> = detection.landmarks.iter().map(|l| l.id).collect();
    let expected: Vec<u32> = cell.layout.landmarks.iter().map(|l| l.id).collect();
    assert_eq!(order, expected, "observations come in layout order");
    for (id, centre, _) in errors(&cell, &detection) {
        assert!(centre < 0.5, "landmark {id}: {centre} px off");
    }
}

#[test]
fn uneven_light_and_larger_landmarks_still_work() {
    let cell = Cell::paper();
    for config in [
        SimCameraConfig {
            vignetting: 0.6,
            light_gradient: 0.6,
            ..SimCameraConfig::default()
        },
        SimCameraConfig {
            landmark_size_css: 3.0,
            ..SimCameraConfig::default()
        },
    ] {
        let frame = render(&cell, &config, 3);
        let detection = detect(&frame, &cell.layout, &DetectorConfig::default()).unwrap();
        let worst = worst_centre(&cell, &detection);
        assert!(worst < 0.4, "{config:?}: worst {worst}");
    }
}

#[test]
fn a_landmark_the_page_did_not_draw_is_named_missing() {
    let cell = Cell::paper();
    let mut drawn = cell.clone();
    drawn.layout.landmarks.retain(|l| l.id != 4);
    let frame = render(&drawn, &SimCameraConfig::default(), 5);
    let (problem, text) = only_problem(&frame, &cell.layout, 4);
    let Problem::Missing { predicted } = problem else {
        panic!("{text}");
    };
    let t = truth(&cell, 4);
    assert!(
        (predicted.0 - t.0).hypot(predicted.1 - t.1) < 2.0,
        "{predicted:?} vs {t:?}"
    );
    assert!(text.starts_with("landmark 4: missing"), "{text}");
}

#[test]
fn a_speck_beside_a_landmark_makes_it_ambiguous() {
    let cell = Cell::paper();
    let (u, v) = truth(&cell, 2);
    let config = SimCameraConfig {
        specks: vec![Speck {
            u: u + 4.0,
            v: v - 1.0,
            radius_px: 0.7,
            darkness: 0.5,
        }],
        ..SimCameraConfig::default()
    };
    let frame = render(&cell, &config, 5);
    let (problem, text) = only_problem(&frame, &cell.layout, 2);
    assert!(matches!(problem, Problem::Ambiguous { .. }), "{text}");
    assert!(text.contains("reflection or a speck"), "{text}");
}

#[test]
fn a_speck_far_from_every_landmark_is_reported_but_harmless() {
    let cell = Cell::paper();
    let config = SimCameraConfig {
        specks: vec![Speck {
            u: 240.0,
            v: 170.0,
            radius_px: 1.0,
            darkness: 0.6,
        }],
        ..SimCameraConfig::default()
    };
    let frame = render(&cell, &config, 5);
    let detection = detect(&frame, &cell.layout, &DetectorConfig::default()).unwrap();
    assert_eq!(detection.unassigned.len(), 1);
    let speck = detection.unassigned[0];
    assert!((speck.u - 240.0).abs() < 0.5 && (speck.v - 170.0).abs() < 0.5);
}

#[test]
fn a_landmark_under_the_pen_is_named_covered() {
    let cell = Cell::paper();
    let config = pen_over(&cell, 7);
    let frame = render(&cell, &config, 5);
    let (problem, text) = only_problem(&frame, &cell.layout, 7);
    assert!(matches!(problem, Problem::Covered { .. }), "{text}");
    assert!(text.contains("landmark 7: covered"), "{text}");
}

#[test]
fn a_depth_hole_at_a_landmark_is_named() {
    let cell = Cell::paper();
    let (u, v) = truth(&cell, 5);
    let config = SimCameraConfig {
        depth_holes: vec![DepthHole {
            u,
            v,
            radius_px: 6.0,
        }],
        ..SimCameraConfig::default()
    };
    let frame = render(&cell, &config, 5);
    let (problem, text) = only_problem(&frame, &cell.layout, 5);
    assert!(
        matches!(problem, Problem::DepthHole { valid: 0, .. }),
        "{text}"
    );
    assert!(text.contains("landmark 5: depth hole"), "{text}");
}

fn plain_frame(w: u32, h: u32, grey: u8) -> Frame {
    let mut frame = render(&Cell::paper(), &SimCameraConfig::noiseless(), 0);
    frame.colour = image::RgbImage::from_pixel(w, h, image::Rgb([grey; 3]));
    frame.depth = image::ImageBuffer::from_pixel(w, h, image::Luma([1350u16]));
    frame.intrinsics.width = w;
    frame.intrinsics.height = h;
    frame
}

#[test]
fn hostile_frames_give_clear_errors_and_never_panic() {
    let layout = Layout::paper();
    let config = DetectorConfig::default();
    let black = detect(&plain_frame(640, 480, 0), &layout, &config).unwrap_err();
    assert!(matches!(black, VisionError::NoScreen { .. }), "{black}");
    let white = detect(&plain_frame(640, 480, 255), &layout, &config).unwrap_err();
    assert!(matches!(white, VisionError::NoBlobs { .. }), "{white}");
    assert!(
        white
            .to_string()
            .contains("landmarks 0, 1, 2, 3, 4, 5, 6, 7, 8 missing"),
        "{white}"
    );
    for (w, h) in [(1, 1), (3, 640), (0, 0)] {
        let _ = analyse(&plain_frame(w, h, 200), &layout, &config);
    }
    // Depth not aligned to colour.
    let mut frame = render(&Cell::paper(), &SimCameraConfig::noiseless(), 0);
    frame.depth = image::ImageBuffer::new(320, 240);
    let err = detect(&frame, &layout, &config).unwrap_err();
    assert!(err.to_string().contains("depth image is 320×240"), "{err}");
    // Pure noise: an error, not a panic.
    let mut noise = plain_frame(640, 480, 0);
    let mut state = 12345u32;
    for p in noise.colour.pixels_mut() {
        state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
        *p = image::Rgb([(state >> 24) as u8; 3]);
    }
    assert!(detect(&noise, &layout, &config).is_err());
    assert!(matches!(
        detect(&frame, &Layout { landmarks: vec![] }, &config),
        Err(VisionError::EmptyLayout | VisionError::InvalidFrame(_))
    ));
}

/// A fresh, empty folder under the system's temp dir.
fn scratch_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("tabletcal-vision-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn a_saved_capture_replays_and_detects_the_same() {
    let cell = Cell::paper();
    let mut camera = SimCamera::new(cell.clone(), SimCameraConfig::default());
    let frame = camera.capture().unwrap();
    let dir = scratch_dir("replay");
    frame.save(&dir).unwrap();
    let mut files = FileSource::new(vec![dir.clone()]).unwrap();
    let replay = files.capture().unwrap();
    assert_eq!(replay.colour, frame.colour);
    assert_eq!(replay.depth, frame.depth);
    assert_eq!(replay.intrinsics, frame.intrinsics);
    assert_eq!(replay.depth_scale_mm, frame.depth_scale_mm);
    assert_eq!(replay.captured_at_unix_ms(), frame.captured_at_unix_ms());
    let config = DetectorConfig::default();
    assert_eq!(
        detect(&replay, &cell.layout, &config).unwrap(),
        detect(&frame, &cell.layout, &config).unwrap()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn broken_capture_files_name_the_file() {
    let frame = render(&Cell::paper(), &SimCameraConfig::noiseless(), 0);
    let dir = scratch_dir("broken");
    frame.save(&dir).unwrap();
    // Truncated colour PNG.
    let colour = dir.join("colour.png");
    let bytes = std::fs::read(&colour).unwrap();
    std::fs::write(&colour, &bytes[..bytes.len() / 2]).unwrap();
    let err = Frame::load(&dir).unwrap_err();
    assert!(matches!(err, CameraError::Image { .. }), "{err}");
    assert!(err.to_string().contains("colour.png"), "{err}");
    // A colour image where the depth should be.
    std::fs::write(&colour, &bytes).unwrap();
    std::fs::copy(&colour, dir.join("depth.png")).unwrap();
    let err = Frame::load(&dir).unwrap_err();
    assert!(
        err.to_string().contains("depth.png") && err.to_string().contains("16-bit"),
        "{err}"
    );
    // Missing and malformed camera.json.
    std::fs::write(dir.join("camera.json"), "{\"intrinsics\": 3}").unwrap();
    let err = Frame::load(&dir).unwrap_err();
    assert!(
        matches!(err, CameraError::Json { .. }) && err.to_string().contains("camera.json"),
        "{err}"
    );
    std::fs::remove_file(dir.join("camera.json")).unwrap();
    let err = Frame::load(&dir).unwrap_err();
    assert!(
        matches!(err, CameraError::Io { .. }) && err.to_string().contains("camera.json"),
        "{err}"
    );
    assert!(FileSource::new(vec![]).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_overlay_marks_found_and_covered_landmarks() {
    let cell = Cell::paper();
    let config = pen_over(&cell, 7);
    let frame = render(&cell, &config, 5);
    let analysis = analyse(&frame, &cell.layout, &DetectorConfig::default());
    let image = vision::overlay::overlay(&frame.colour, &analysis);
    assert_eq!(image.dimensions(), frame.colour.dimensions());
    let has = |(u, v): (f64, f64), r: i64, colour: [u8; 3]| {
        (-r..=r).any(|dy| {
            (-r..=r).any(|dx| {
                let (x, y) = (u.round() as i64 + dx, v.round() as i64 + dy);
                image.get_pixel(x as u32, y as u32).0 == colour
            })
        })
    };
    for id in [0, 1, 2, 3, 4, 5, 6, 8] {
        assert!(
            has(truth(&cell, id), 6, [0, 200, 0]),
            "green cross at landmark {id}"
        );
    }
    assert!(
        has(truth(&cell, 7), 9, [220, 0, 220]),
        "magenta circle at landmark 7"
    );
    assert!(
        !has(truth(&cell, 7), 3, [0, 200, 0]),
        "no green cross at landmark 7"
    );
}

#[test]
fn blob_quality_serialises_as_the_dataset_expects() {
    let cell = Cell::paper();
    let frame = render(&cell, &SimCameraConfig::default(), 2);
    let detection = detect(&frame, &cell.layout, &DetectorConfig::default()).unwrap();
    let q = detection.landmarks[0].quality;
    let json = serde_json::to_value(q).unwrap();
    let keys: Vec<&String> = json.as_object().unwrap().keys().collect();
    assert_eq!(keys, ["area_px", "contrast", "depth_spread_mm"]);
    assert!(
        q.area_px >= 1 && q.contrast > 0.04 && q.contrast < 1.0,
        "{q:?}"
    );
    // The simulated depth noise is 0.5 mm and the 12° tilt adds a little.
    assert!(q.depth_spread_mm > 0.1 && q.depth_spread_mm < 1.5, "{q:?}");
}

/// The committed capture `fixtures/camera/paper-sim` (written by
/// `tabletcal sim-capture fixtures/camera/paper-sim --seed 4`) detects as its
/// `expected.json` says. `REGENERATE=1` rewrites expected.json on purpose.
#[test]
fn the_fixture_capture_detects_as_recorded() {
    let dir = harness::fixture("camera/paper-sim");
    let frame = FileSource::new(vec![dir.clone()])
        .unwrap()
        .capture()
        .unwrap();
    let detection = detect(&frame, &Layout::paper(), &DetectorConfig::default()).unwrap();
    let expected_path = dir.join("expected.json");
    if std::env::var_os("REGENERATE").is_some() {
        let json = serde_json::to_string_pretty(&detection.landmarks).unwrap();
        std::fs::write(&expected_path, json + "\n").unwrap();
    }
    let expected: Vec<vision::LandmarkObservation> =
        serde_json::from_slice(&std::fs::read(&expected_path).unwrap()).unwrap();
    assert_eq!(expected.len(), detection.landmarks.len());
    for (e, got) in expected.iter().zip(&detection.landmarks) {
        assert_eq!(e.id, got.id);
        assert!(
            (e.u - got.u).abs() < 1e-9 && (e.v - got.v).abs() < 1e-9,
            "{e:?} vs {got:?}"
        );
        assert!((e.depth_mm - got.depth_mm).abs() < 1e-9, "{e:?} vs {got:?}");
        assert_eq!(e.quality.area_px, got.quality.area_px);
    }
    // And it is close to the simulated cell's truth.
    let cell = Cell::paper();
    for (id, centre, depth) in errors(&cell, &detection) {
        assert!(
            centre < 0.4 && depth.abs() < 0.5,
            "landmark {id}: {centre} px, {depth} mm"
        );
    }
}

#[test]
fn the_detect_command_reports_landmarks_and_bad_input() {
    use clap::Parser;
    use tabletcal::cli::{Cli, run};
    let dir = harness::fixture("camera/paper-sim");
    let cli = Cli::try_parse_from(["tabletcal", "detect", dir.to_str().unwrap(), "--no-overlay"])
        .unwrap();
    let mut out = Vec::new();
    assert_eq!(run(cli, &mut out), std::process::ExitCode::SUCCESS);
    let text = String::from_utf8(out).unwrap();
    assert_eq!(text.lines().count(), 11, "{text}");
    assert!(text.contains("grid fit residual"), "{text}");

    let missing = scratch_dir("cli-missing").join("nothing-here");
    let cli = Cli::try_parse_from(["tabletcal", "detect", missing.to_str().unwrap()]).unwrap();
    let mut out = Vec::new();
    assert_eq!(
        run(cli, &mut out),
        std::process::ExitCode::from(tabletcal::cli::EXIT_BAD_INPUT)
    );
}

#[test]
fn a_landmark_drawn_off_its_place_is_named_misplaced() {
    // The page drew landmark 3 eight CSS px (≈ 5 camera px) right of where the
    // layout says: matched, but the grid fit exposes it.
    let cell = Cell::paper();
    let mut drawn = cell.clone();
    for l in &mut drawn.layout.landmarks {
        if l.id == 3 {
            l.x += 8.0;
        }
    }
    let frame = render(&drawn, &SimCameraConfig::default(), 9);
    let (problem, text) = only_problem(&frame, &cell.layout, 3);
    let Problem::Misplaced { residual_px, .. } = problem else {
        panic!("{text}");
    };
    assert!(residual_px > 4.0, "{text}");
}

#[test]
fn a_camera_mounted_upside_down_needs_the_orientation_setting() {
    // Turn the camera half a turn about its optical axis.
    let mut cell = Cell::paper();
    let turn = nalgebra::Isometry3::rotation(nalgebra::Vector3::z() * std::f64::consts::PI);
    cell.hand_to_camera =
        tabletcal::geometry::DensoPose::from_isometry(&(cell.hand_to_camera.to_isometry() * turn));
    let frame = render(&cell, &SimCameraConfig::default(), 21);
    let upside_down = DetectorConfig {
        orientation: vision::Orientation::Deg180,
        ..DetectorConfig::default()
    };
    let detection = detect(&frame, &cell.layout, &upside_down).unwrap();
    for (id, centre, _) in errors(&cell, &detection) {
        assert!(centre < 0.5, "landmark {id}: {centre} px");
    }
    // With the default prior the grid cannot be matched the right way round.
    match detect(&frame, &cell.layout, &DetectorConfig::default()) {
        Err(_) => {}
        Ok(wrong) => {
            let worst = worst_centre(&cell, &wrong);
            assert!(worst > 50.0, "a 180° camera matched under the 0° prior");
        }
    }
}
