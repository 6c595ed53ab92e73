//! Camera frames and landmark detection against the simulated camera's ground
//! truth: accuracy, any grid and ids, every named failure, hostile images, the
//! file format and the overlay; on a real screen (the LCD's sub-pixel moiré,
//! blur, glare, the emitter's speckle) from single frames and from coded
//! captures (difference images, ids read from the codes, strays ignored).

use protocol::layout::{GridOrder, Landmark, Layout, Screen};
use tabletcal::camera::pages::{load_pages, pages_frame, save_pages};
use tabletcal::camera::{self, CameraError, FileSource, Frame, FrameSource};
use tabletcal::geometry::{DensoPose, Intrinsics};
use tabletcal::sim::camera::{
    DarkBar, DepthHole, Emitter, Glare, Scene, SimCamera, SimCameraConfig, Speck, coded_pages,
    render,
};
use tabletcal::sim::cell::{Cell, SixDof};
use tabletcal::vision::{
    self, Detection, DetectorConfig, LandmarkProblem, Method, PageRole, Pages, Plan, Problem,
    StrayReason, VisionError, analyse, analyse_pages, detect, detect_pages,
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
fn noisy_centres_are_within_a_tenth_rms_and_depth_within_the_noise() {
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
        // Measured 0.047 px (9 landmarks) and 0.044 px (25) over 6 seeds,
        // worst single centre 0.12 px: about twice the RMS is the bound (an
        // RMS over 54 or 150 centres moves by a tenth of itself between
        // seed sets, not by half).
        assert!(centre_rms <= 0.1, "centre RMS {centre_rms} px");
        // A single centre: 0.12 px at worst, bounded at 2.5× that.
        let centre_worst = centre.iter().copied().fold(0.0, f64::max);
        assert!(centre_worst <= 0.3, "worst centre {centre_worst} px");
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
    camera::file::save(&frame, &dir).unwrap();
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
    camera::file::save(&frame, &dir).unwrap();
    // Truncated colour PNG.
    let colour = dir.join("colour.png");
    let bytes = std::fs::read(&colour).unwrap();
    std::fs::write(&colour, &bytes[..bytes.len() / 2]).unwrap();
    let err = camera::file::load(&dir).unwrap_err();
    assert!(matches!(err, CameraError::Image { .. }), "{err}");
    assert!(err.to_string().contains("colour.png"), "{err}");
    // A colour image where the depth should be.
    std::fs::write(&colour, &bytes).unwrap();
    std::fs::copy(&colour, dir.join("depth.png")).unwrap();
    let err = camera::file::load(&dir).unwrap_err();
    assert!(
        err.to_string().contains("depth.png") && err.to_string().contains("16-bit"),
        "{err}"
    );
    // Missing and malformed camera.json.
    std::fs::write(dir.join("camera.json"), "{\"intrinsics\": 3}").unwrap();
    let err = camera::file::load(&dir).unwrap_err();
    assert!(
        matches!(err, CameraError::Json { .. }) && err.to_string().contains("camera.json"),
        "{err}"
    );
    std::fs::remove_file(dir.join("camera.json")).unwrap();
    let err = camera::file::load(&dir).unwrap_err();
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
    // (The contrast's value is checked against the frame itself in
    // `a_one_pixel_landmark_is_a_10_to_20_percent_dip…`.)
    assert!(q.area_px >= 1, "{q:?}");
    // The simulated depth noise is 0.5 mm and the 12° tilt adds a little.
    assert!(q.depth_spread_mm > 0.1 && q.depth_spread_mm < 1.5, "{q:?}");
}

/// README's "10–20 % dip in brightness", measured from the rendered frame
/// itself (the darkest pixel at each landmark against the median of a ring of
/// background around it), not from the detector; and the detector's contrast
/// agrees with that dip.
#[test]
fn a_one_pixel_landmark_is_a_10_to_20_percent_dip_and_the_detector_measures_it() {
    let cell = Cell::paper();
    let frame = render(&cell, &SimCameraConfig::noiseless(), 0);
    let grey = |x: i64, y: i64| {
        let p = frame.colour.get_pixel(x as u32, y as u32).0;
        (f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2])) / 3.0
    };
    let detection = detect(&frame, &cell.layout, &DetectorConfig::default()).unwrap();
    let mut dips = Vec::new();
    for l in &cell.layout.landmarks {
        let (u, v, _) = cell.image_of_page_point(l.x, l.y).unwrap();
        let (cu, cv) = (u.round() as i64, v.round() as i64);
        let darkest = (-1..=1)
            .flat_map(|dy| (-1..=1).map(move |dx| (dx, dy)))
            .map(|(dx, dy)| grey(cu + dx, cv + dy))
            .fold(f64::INFINITY, f64::min);
        let mut ring: Vec<f64> = (-8i64..=8)
            .flat_map(|dy| (-8i64..=8).map(move |dx| (dx, dy)))
            .filter(|&(dx, dy)| (5 * 5..=8 * 8).contains(&(dx * dx + dy * dy)))
            .map(|(dx, dy)| grey(cu + dx, cv + dy))
            .collect();
        ring.sort_by(f64::total_cmp);
        let background = ring[ring.len() / 2];
        let dip = 1.0 - darkest / background;
        let contrast = detection
            .get(l.id)
            .expect("every id observed")
            .quality
            .contrast;
        dips.push((l.id, dip, contrast));
    }
    println!("landmark, dip measured in the frame, detector contrast: {dips:?}");
    for &(id, dip, contrast) in &dips {
        // 8-bit pixels on a ≈ 200-level background: a level is 0.5 %, so
        // the measured dip is good to about ±1 % (the bounds' margin).
        assert!((0.09..=0.21).contains(&dip), "landmark {id}: dip {dip:.3}");
        // The detector fits a spot; its amplitude is the same dip within
        // the quantisation and the fit's smoothing.
        assert!(
            (contrast - dip).abs() <= 0.35 * dip,
            "landmark {id}: detector contrast {contrast:.3}, dip {dip:.3}"
        );
    }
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

// ---- a real screen: issue 18 -------------------------------------------------
//
// The frames below are rendered with the LCD's structure (RGB stripes and the
// black matrix at 267 ppi, the blur in front of the sensor with a sharp core
// that passes the stripes, so they alias into colour moiré), a glare
// spot, sensor noise of 1.5 grey levels per channel, the tablet turned up to
// ±40° and the hand tilted. Expected scatter, so that the tolerances mean
// something: a spot of volume A (the landmark's light, ≈ 0.44 px² × the
// screen's 200 grey levels ≈ 75–90 grey·px² here) and width s in white noise
// σ_n has a centre error of σ_n·√(8π)·s²/A per axis (Cramér–Rao; the spot fit
// reaches it, see `vision::spot`). One frame's equal-weight grey has σ_n =
// 1.5/√3 = 0.87: at blur 1.0 (s² ≈ 1.1) that is 0.06 px per axis, 0.09 px
// radial RMS, against the issue's 0.15 px. A coded capture's centre comes from
// every frame (about half with the landmark, half without: σ_n ≈ 0.87 ×
// √(4/24) = 0.36 for 8 pages × 3 frames): at blur 1.5 (s² ≈ 2.4) 0.05 px per
// axis, 0.075 px radial, against the issue's 0.1 px.

/// The 7×5 grid of one-CSS-px landmarks (100 CSS px apart, ≈ 60 camera px).
fn seven_by_five() -> Layout {
    Layout::even_grid(7, 5, (400.0, 1000.0), (200.0, 600.0), GridOrder::Snake)
}

/// The paper's cell with the tablet turned `turn_deg` on the table, the hand
/// tilted `tilt_deg` about its x axis, the capture pose over the layout's
/// centre at 200 mm (so that a grid turned 40° stays in view).
fn turned_cell(layout: Layout, turn_deg: f64, tilt_deg: f64) -> Cell {
    let p = SixDof {
        gt: turn_deg,
        ..SixDof::PAPER_OPTIMUM
    };
    Cell::centred(
        &p,
        DensoPose::new(320.0, -70.0, 290.0, 180.0 + tilt_deg, 0.0, 180.0),
        Intrinsics::PAPER_SR300,
        Screen::SURFACE_PRO_7,
        layout,
        (Cell::PAPER_CAMERA_Z, Cell::PAPER_PEN_Z, 200.0),
    )
}

/// A real screen seen with blur `sigma`, a lamp's glare between the first two
/// landmarks (40 grey levels, radius 25 px: over the landmarks nearby but not
/// saturating).
fn real_screen(cell: &Cell, sigma: f64) -> SimCameraConfig {
    let a = truth(cell, cell.layout.landmarks[0].id);
    let b = truth(cell, cell.layout.landmarks[1].id);
    SimCameraConfig {
        blur_sigma_px: sigma,
        glare: vec![Glare {
            u: (a.0 + b.0) / 2.0,
            v: (a.1 + b.1) / 2.0,
            radius_px: 25.0,
            level: 40.0,
        }],
        ..SimCameraConfig::default()
    }
}

/// The detector told the camera's blur.
fn detector_for(sigma: f64) -> DetectorConfig {
    DetectorConfig {
        spot_sigma_px: sigma.max(0.8),
        ..DetectorConfig::default()
    }
}

/// Every case of the acceptance: (grid name, layout), turn, tilt.
fn acceptance_cells() -> Vec<(String, Cell)> {
    let mut cells = Vec::new();
    for (name, layout) in [("3×3", Layout::paper()), ("7×5", seven_by_five())] {
        for (turn, tilt) in [(-40.0, 0.0), (0.0, 0.0), (25.0, 10.0), (40.0, -6.0)] {
            cells.push((
                format!("{name}, turned {turn}°, tilted {tilt}°"),
                turned_cell(layout.clone(), turn, tilt),
            ));
        }
    }
    cells
}

#[test]
fn issue_18_single_frames_of_a_real_screen_find_every_landmark_within_0_15_px() {
    // See: issue 18. Before it, the detector took the luma (77/150/29), in
    // which the moiré stays, and a threshold of 5 sigmas of that: on these
    // frames it locked on the moiré and the bezel or missed the landmarks.
    for sigma in [0.6, 1.0] {
        let mut errs = Vec::new();
        for (name, cell) in acceptance_cells() {
            let frame = render(&cell, &real_screen(&cell, sigma), 31);
            let detection = detect(&frame, &cell.layout, &detector_for(sigma))
                .unwrap_or_else(|e| panic!("{name}, blur {sigma}: {e}"));
            assert_eq!(detection.method, Method::SingleFrame);
            for (id, centre, _) in errors(&cell, &detection) {
                assert!(
                    centre < 0.5,
                    "{name}, blur {sigma}: landmark {id} {centre} px off"
                );
                errs.push(centre);
            }
        }
        let rms = rms(errs.iter().copied());
        println!(
            "single frame, blur {sigma}: centre RMS {rms:.4} px over {} landmarks",
            errs.len()
        );
        assert!(rms <= 0.15, "blur {sigma}: RMS {rms}");
    }
}

/// Frames per page of a coded capture at the camera's blur: the default 3;
/// 5 for a camera as soft as 1.5 px. A spot's centre error grows with its
/// area over its volume (s²/A, see above): at 1.5 px the bound with 3 frames
/// per page is itself about 0.1 px, so a soft camera shows each page longer
/// (`tablet::capture::CaptureConfig::frames_per_page`).
fn frames_per_page(sigma: f64) -> u32 {
    if sigma > 1.2 { 5 } else { 3 }
}

#[test]
fn issue_18_coded_captures_identify_every_landmark_within_0_1_px() {
    // See: issue 18.
    for sigma in [0.6, 1.0, 1.5] {
        let mut errs = Vec::new();
        for (name, cell) in acceptance_cells() {
            let scene = Scene::new(&cell, &real_screen(&cell, sigma), &[]);
            let plan = Plan::for_layout(&cell.layout);
            let pages = coded_pages(&scene, &plan, frames_per_page(sigma), 1000);
            let detection = detect_pages(&pages, &cell.layout, &detector_for(sigma))
                .unwrap_or_else(|e| panic!("{name}, blur {sigma}: {e}"));
            assert_eq!(detection.method, Method::Coded);
            assert!(
                detection.unassigned.is_empty(),
                "{name}: strays {:?}",
                detection.unassigned
            );
            for (id, centre, depth) in errors(&cell, &detection) {
                assert!(
                    centre < 0.3,
                    "{name}, blur {sigma}: landmark {id} {centre} px off"
                );
                // 24 frames' depth averaged: far below one frame's 0.5 mm.
                assert!(
                    depth.abs() < 0.3,
                    "{name}: landmark {id} depth {depth} mm off"
                );
                errs.push(centre);
            }
        }
        let rms = rms(errs.iter().copied());
        println!(
            "coded, blur {sigma}: centre RMS {rms:.4} px over {} landmarks",
            errs.len()
        );
        assert!(rms <= 0.1, "blur {sigma}: RMS {rms}");
    }
}

/// A coded capture of `cell` in which `speck` is on the screen for the pages
/// in `during` only (something came and went while the arm stood still).
fn capture_with_transient(
    cell: &Cell,
    config: &SimCameraConfig,
    speck: Speck,
    during: &[usize],
) -> Pages {
    let plan = Plan::for_layout(&cell.layout);
    let clean = Scene::new(cell, config, &[]);
    let specked = Scene::new(
        cell,
        &SimCameraConfig {
            specks: vec![speck],
            ..config.clone()
        },
        &[],
    );
    let a = coded_pages(&clean, &plan, 3, 50);
    let b = coded_pages(&specked, &plan, 3, 50);
    let mut pages = a.clone();
    for &p in during {
        pages.pages[p] = b.pages[p].clone();
    }
    pages
}

#[test]
fn a_speck_that_comes_and_goes_is_a_stray_and_ignored() {
    let cell = Cell::paper();
    let config = SimCameraConfig::default();
    let (u, v) = truth(&cell, 4);
    // Between landmarks 4 and 5, during "every landmark" and two bit pages.
    let speck = Speck {
        u: u - 60.0,
        v: v + 3.0,
        radius_px: 0.8,
        darkness: 0.5,
    };
    let pages = capture_with_transient(&cell, &config, speck, &[1, 2, 3]);
    let analysis = analyse_pages(&pages, &cell.layout, &DetectorConfig::default());
    let detection = analysis.detection().unwrap();
    for (id, centre, _) in errors(&cell, &detection) {
        assert!(centre < 0.3, "landmark {id}: {centre} px");
    }
    assert_eq!(analysis.strays.len(), 1, "{:?}", analysis.strays);
    let stray = &analysis.blobs[analysis.strays[0].blob];
    assert!(
        (stray.u - speck.u).hypot(stray.v - speck.v) < 1.0,
        "{stray:?}"
    );
    assert!(
        matches!(
            analysis.strays[0].reason,
            StrayReason::NoCode | StrayReason::Unreadable { .. }
        ),
        "{:?}",
        analysis.strays[0]
    );
    // The same speck there all the time cancels: no stray at all.
    let still = capture_with_transient(&cell, &config, speck, &(0..8).collect::<Vec<_>>());
    let still = analyse_pages(&still, &cell.layout, &DetectorConfig::default());
    assert!(still.detection().is_ok() && still.strays.is_empty());
}

#[test]
fn a_speck_beside_a_landmark_cancels_in_the_difference() {
    // The single frame cannot tell it from the landmark (see
    // `a_speck_beside_a_landmark_makes_it_ambiguous`); the coded capture never
    // sees it.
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
    let scene = Scene::new(&cell, &config, &[]);
    let pages = coded_pages(&scene, &Plan::for_layout(&cell.layout), 3, 7);
    let detection = detect_pages(&pages, &cell.layout, &DetectorConfig::default()).unwrap();
    let o = detection.get(2).unwrap();
    assert!((o.u - u).hypot(o.v - v) < 0.3, "{o:?}");
}

#[test]
fn a_coded_capture_names_a_covered_and_a_missing_landmark() {
    let cell = Cell::paper();
    // The pen lies over landmark 7; the page never draws landmark 3.
    let mut drawn = cell.clone();
    drawn.layout.landmarks.retain(|l| l.id != 3);
    let config = pen_over(&cell, 7);
    let without = Scene::new(&drawn, &config, &[]);
    let plan = Plan::for_layout(&cell.layout);
    // Render every page from the scene without landmark 3 but with the page
    // plan of the full layout: landmark k of `drawn` is k (< 3) or k + 1.
    let mut pages = Pages::new(&plan, cell.intrinsics, 0.125);
    let mut n = 0;
    for page in 0..plan.pages.len() {
        let on: Vec<f32> = (0..cell.layout.len())
            .filter(|&k| k != 3)
            .map(|k| f32::from(u8::from(plan.drawn(page, k))))
            .collect();
        for _ in 0..3 {
            let f = without.frame(&on, n);
            n += 1;
            pages.add(page, &f.colour, &f.depth).unwrap();
        }
    }
    let err = detect_pages(&pages, &cell.layout, &DetectorConfig::default()).unwrap_err();
    let mut p = problems(err);
    p.sort_by_key(|p| p.id);
    assert_eq!(p.len(), 2, "{p:?}");
    assert_eq!(p[0].id, 3);
    let Problem::Missing { predicted } = p[0].problem else {
        panic!("{p:?}");
    };
    let t = truth(&cell, 3);
    assert!((predicted.0 - t.0).hypot(predicted.1 - t.1) < 1.0);
    assert_eq!(p[1].id, 7);
    assert!(matches!(p[1].problem, Problem::Covered { .. }), "{p:?}");
}

#[test]
fn a_capture_in_which_the_camera_moved_is_refused() {
    let cell = Cell::paper();
    let mut moved = cell.clone();
    moved.capture_pose.x += 0.3;
    let config = SimCameraConfig::default();
    let plan = Plan::for_layout(&cell.layout);
    let mut pages = coded_pages(&Scene::new(&cell, &config, &[]), &plan, 3, 9);
    let late = coded_pages(&Scene::new(&moved, &config, &[]), &plan, 3, 90);
    let last = plan.pages.len() - 1;
    pages.pages[last] = late.pages[last].clone();
    let err = detect_pages(&pages, &cell.layout, &DetectorConfig::default()).unwrap_err();
    assert!(matches!(err, VisionError::SceneMoved { .. }), "{err}");
    assert!(err.to_string().contains("moved"), "{err}");
}

#[test]
fn the_emitter_speckle_cancels_in_the_difference() {
    let cell = Cell::paper();
    let config = SimCameraConfig {
        emitter: Some(Emitter::default()),
        blur_sigma_px: 1.0,
        ..SimCameraConfig::default()
    };
    let scene = Scene::new(&cell, &config, &[]);
    let pages = coded_pages(&scene, &Plan::for_layout(&cell.layout), 3, 11);
    let detection = detect_pages(&pages, &cell.layout, &detector_for(1.0)).unwrap();
    let errs: Vec<f64> = errors(&cell, &detection).iter().map(|e| e.1).collect();
    let rms = rms(errs.iter().copied());
    println!("emitter on, coded: centre RMS {rms:.4} px");
    assert!(rms <= 0.1, "{errs:?}");
}

#[test]
fn pages_from_another_layout_are_refused_by_name() {
    let cell = Cell::paper();
    let scene = Scene::new(&cell, &SimCameraConfig::default(), &[]);
    let pages = coded_pages(&scene, &Plan::for_layout(&cell.layout), 1, 1);
    let err = detect_pages(&pages, &seven_by_five(), &DetectorConfig::default()).unwrap_err();
    assert!(matches!(err, VisionError::InvalidPages(_)), "{err}");
    assert!(err.to_string().contains("pages"), "{err}");
}

#[test]
fn a_coded_capture_folder_detects_as_it_did_and_the_overlay_shows_the_difference() {
    let cell = Cell::paper();
    let scene = Scene::new(&cell, &SimCameraConfig::default(), &[]);
    let plan = Plan::for_layout(&cell.layout);
    let pages = coded_pages(&scene, &plan, 3, 21);
    let dir = scratch_dir("coded");
    camera::file::save(
        &pages_frame(&pages, std::time::SystemTime::UNIX_EPOCH),
        &dir,
    )
    .unwrap();
    save_pages(&dir, &pages).unwrap();
    let back = load_pages(&dir).unwrap().expect("the folder has pages");
    assert_eq!(back.pages, pages.pages);
    let config = DetectorConfig::default();
    let analysis = analyse_pages(&back, &cell.layout, &config);
    assert_eq!(
        analysis.detection().unwrap(),
        detect_pages(&pages, &cell.layout, &config).unwrap()
    );
    // The overlay is drawn on the difference image: white where nothing
    // changed (the screen's structure and light are gone), a dark spot at
    // each landmark under its green cross.
    let frame = camera::file::load(&dir).unwrap();
    let image = vision::overlay::overlay(&frame.colour, &analysis);
    let (u, v) = truth(&cell, 4);
    let quiet = image.get_pixel(u as u32 + 30, v as u32 + 30).0;
    assert!(quiet.iter().all(|&c| c > 230), "{quiet:?}");
    let centre = image.get_pixel(u.round() as u32, v.round() as u32).0;
    assert!(centre[0] < 128 && centre[0] == centre[1], "{centre:?}");
    // The cross is drawn at the fitted sub-pixel centre: its arm lies in the
    // row of the truth's or in one beside it.
    assert!(
        (-6..=6).any(|d: i32| (-1..=1).any(|e: i32| image
            .get_pixel((u.round() as i32 + d) as u32, (v.round() as i32 + e) as u32)
            .0
            == [0, 200, 0])),
        "a green cross at landmark 4"
    );
    // `tabletcal detect` reads the pages.
    let (code, text) = harness::cli(&["detect", dir.to_str().unwrap(), "--no-overlay"]);
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{text}");
    assert!(text.contains("coded capture"), "{text}");
    // A folder without pages.json is a single frame, as before.
    std::fs::remove_file(dir.join("pages.json")).unwrap();
    assert!(load_pages(&dir).unwrap().is_none());
    // A broken page file is named.
    save_pages(&dir, &pages).unwrap();
    std::fs::write(dir.join("page-03-bit-0.png"), b"not a png").unwrap();
    let err = load_pages(&dir).unwrap_err();
    assert!(err.to_string().contains("page-03-bit-0.png"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_page_roles_are_the_plan() {
    let plan = Plan::for_layout(&seven_by_five());
    // 35 landmarks: ⌈log₂ 35⌉ = 6 bit pages and the parity page.
    assert_eq!(plan.code_pages(), 7);
    assert_eq!(plan.pages.first().map(|p| p.role), Some(PageRole::Blank));
    assert_eq!(plan.pages.last().map(|p| p.role), Some(PageRole::Blank));
}

/// Relative darkness (local background − grey) / background of a grey
/// image, the background the median of each 32-px tile (the detector before
/// issue 18).
fn relative_darkness(grey: &[f64], w: usize, h: usize) -> Vec<f64> {
    let tile = 32;
    let mut out = vec![0.0; w * h];
    for ty in 0..h.div_ceil(tile) {
        for tx in 0..w.div_ceil(tile) {
            let mut values = Vec::new();
            for y in ty * tile..((ty + 1) * tile).min(h) {
                for x in tx * tile..((tx + 1) * tile).min(w) {
                    values.push(grey[y * w + x]);
                }
            }
            values.sort_by(f64::total_cmp);
            let bg = values[values.len() / 2].max(1.0);
            for y in ty * tile..((ty + 1) * tile).min(h) {
                for x in tx * tile..((tx + 1) * tile).min(w) {
                    out[y * w + x] = (bg - grey[y * w + x]) / bg;
                }
            }
        }
    }
    out
}

fn robust_sigma(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let m = v[v.len() / 2];
    let mut d: Vec<f64> = v.iter().map(|x| (x - m).abs()).collect();
    d.sort_by(f64::total_cmp);
    1.4826 * d[d.len() / 2]
}

#[test]
fn issue_18_in_the_luma_the_moire_hides_the_landmarks_the_new_detector_finds_them() {
    // See: issue 18. What the detector before it did: the luma (77/150/29),
    // darkness relative to the tile-median background, a threshold of 5
    // robust sigmas of that. On a real screen at blur 1.2 the moiré left in
    // the luma lifts that threshold above the landmarks' dip; in the same
    // frame's equal-weight grey (the stripes cancel) it is lower — though
    // the tile-median background's error under the vignetting keeps that
    // procedure near the dip even there, which is why the new detector has a
    // matched filter less a wider one and a threshold from the measured
    // noise. It finds every landmark in that frame.
    let cell = Cell::paper();
    let config = SimCameraConfig {
        blur_sigma_px: 1.2,
        ..SimCameraConfig::default()
    };
    let frame = render(&cell, &config, 3);
    // The landmarks' dip, from the same frame without noise and with and
    // without landmarks.
    let clean = Scene::new(
        &cell,
        &SimCameraConfig {
            noise_sigma: 0.0,
            ..config.clone()
        },
        &[],
    );
    let (with, without) = (clean.picture(&clean.all_drawn()), clean.picture(&[]));
    let (w, h) = (640usize, 480usize);
    let weights = |name: &str| match name {
        "luma" => [77.0 / 256.0, 150.0 / 256.0, 29.0 / 256.0],
        _ => [1.0 / 3.0; 3],
    };
    let mut thresholds = Vec::new();
    for name in ["luma", "equal"] {
        let wt = weights(name);
        let grey: Vec<f64> = frame
            .colour
            .as_raw()
            .chunks_exact(3)
            .map(|p| (0..3).map(|c| wt[c] * f64::from(p[c])).sum())
            .collect();
        let threshold = 5.0 * robust_sigma(&relative_darkness(&grey, w, h));
        let mut weakest = f64::INFINITY;
        for l in &cell.layout.landmarks {
            let (u, v) = truth(&cell, l.id);
            let (x, y) = (u.round() as usize, v.round() as usize);
            let mut dip: f64 = 0.0;
            for yy in y - 1..=y + 1 {
                for xx in x - 1..=x + 1 {
                    let i = 3 * (yy * w + xx);
                    let a: f64 = (0..3).map(|c| wt[c] * f64::from(without[i + c])).sum();
                    let b: f64 = (0..3).map(|c| wt[c] * f64::from(with[i + c])).sum();
                    dip = dip.max((a - b) / a);
                }
            }
            weakest = weakest.min(dip);
        }
        println!(
            "{name}: 5σ threshold {:.2} %, weakest landmark dip {:.2} %",
            100.0 * threshold,
            100.0 * weakest
        );
        if name == "luma" {
            assert!(
                weakest < threshold,
                "{name}: threshold {threshold}, dip {weakest}"
            );
        }
        thresholds.push(threshold);
    }
    assert!(
        thresholds[1] < thresholds[0],
        "equal weights {} vs luma {}",
        thresholds[1],
        thresholds[0]
    );
    let detection = detect(&frame, &cell.layout, &detector_for(1.2)).unwrap();
    for (id, centre, _) in errors(&cell, &detection) {
        assert!(centre < 0.3, "landmark {id}: {centre} px");
    }
}
