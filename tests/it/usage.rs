//! Using a calibration against simulated cells: the run-time target
//! puts the real (simulated) pen where it should, pen re-calibration after a
//! tool swap, the drift check, export round trips, the CLI and the HTTP
//! endpoint. Simulated observations come straight from `sim::cell::Cell` with
//! seeded noise.

use std::ops::ControlFlow;

use harness::cli;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use tabletcal::calibration::{Calibration, FitSettings, Model, calibrate};
use tabletcal::dataset::{
    self, Dataset, ImagePoint, LandmarkRecord, LandmarkTouch, PagePoint, TouchDelta,
};
use tabletcal::devices::default_phi_deg;
use tabletcal::geometry::DensoPose;
use tabletcal::sim::cell::Cell;
use tabletcal::sim::synth::Noise;
use tabletcal::usage::drift::{self, DriftThresholds, Sighting};
use tabletcal::usage::{PenTouch, TargetMap, TargetRequest, TouchTarget, refit_pen};

/// Noise of the simulated cell: the simulator's default
/// (`sim::synth::Noise::DEFAULT`, the sizes README lists): blob centres
/// and depth, where the operator's pen lands around its aim (σ of a
/// Gaussian, CSS px), the tablet's touch readout and the controller's pose
/// readout.
const NOISE: Noise = Noise::DEFAULT;

/// Seeded noise.
struct Sim(ChaCha8Rng);

impl Sim {
    fn new(seed: u64) -> Self {
        Sim(ChaCha8Rng::seed_from_u64(seed))
    }

    fn uniform(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Box–Muller.
    fn gauss(&mut self, sigma: f64) -> f64 {
        let u = self.uniform().max(1e-300);
        let v = self.uniform();
        sigma * (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    /// What the camera at the capture pose reports for a page point.
    fn sighting(&mut self, cell: &Cell, x: f64, y: f64) -> (f64, f64, f64) {
        let (u, v, z) = cell
            .image_of_page_point(x, y)
            .expect("in front of the camera");
        (
            u + self.gauss(NOISE.pixel),
            v + self.gauss(NOISE.pixel),
            z + self.gauss(NOISE.depth_mm),
        )
    }

    /// The controller's (noisy) readout of a hand pose.
    fn read_hand(&mut self, hand: &DensoPose) -> DensoPose {
        let mut h = *hand;
        h.x += self.gauss(NOISE.robot_mm);
        h.y += self.gauss(NOISE.robot_mm);
        h
    }

    /// An operator's touch aimed at page point (x, y): the pen lands a few px
    /// off; returns the hand readout and the tablet's Δ (contact − aim).
    fn manual_touch(&mut self, cell: &Cell, x: f64, y: f64, phi: f64) -> (DensoPose, [f64; 2]) {
        let (mx, my) = (self.gauss(NOISE.jog_css_px), self.gauss(NOISE.jog_css_px));
        let hand = cell.hand_pose_touching(x + mx, y + my, phi, 0.0);
        let delta = [
            mx + self.gauss(NOISE.touch_css_px),
            my + self.gauss(NOISE.touch_css_px),
        ];
        (self.read_hand(&hand), delta)
    }

    /// An autonomous touch: the robot goes to hand (x, y) at yaw φ and
    /// descends until the pen meets the screen; Δ is measured from page point
    /// `aim` (CSS px).
    fn robot_touch(
        &mut self,
        cell: &Cell,
        hand_xy: [f64; 2],
        phi: f64,
        aim: [f64; 2],
    ) -> (DensoPose, [f64; 2]) {
        let (hand, contact) = descend(cell, hand_xy, phi);
        let delta = [
            contact[0] - aim[0] + self.gauss(NOISE.touch_css_px),
            contact[1] - aim[1] + self.gauss(NOISE.touch_css_px),
        ];
        (self.read_hand(&hand), delta)
    }
}

/// The hand pose at (x, y, yaw φ) whose pen tip is on the screen, and the page
/// point (CSS px) it touches.
fn descend(cell: &Cell, [x, y]: [f64; 2], phi: f64) -> (DensoPose, [f64; 2]) {
    let height = |z: f64| {
        cell.base_to_page(&cell.pen_tip_in_base(&DensoPose::downward(x, y, z, phi)))
            .height
    };
    let (h0, h1) = (height(0.0), height(1.0));
    let z = -h0 / (h1 - h0);
    let hand = DensoPose::downward(x, y, z, phi);
    let s = cell.base_to_page(&cell.pen_tip_in_base(&hand));
    assert!(s.height.abs() < 1e-6);
    (hand, [s.x, s.y])
}

/// A paper-style session on `cell`: one image, nine manual touches at the
/// paper's yaws.
fn session(cell: &Cell, sim: &mut Sim) -> Dataset {
    let landmarks = cell
        .layout
        .landmarks
        .iter()
        .enumerate()
        .map(|(m, l)| {
            let (u, v, depth) = sim.sighting(cell, l.x, l.y);
            let (hand, delta) =
                sim.manual_touch(cell, l.x, l.y, default_phi_deg(m, cell.layout.len()));
            LandmarkRecord {
                id: l.id,
                page: PagePoint { x: l.x, y: l.y },
                image: ImagePoint { u, v },
                depth_mm: depth,
                blob: None,
                touch: LandmarkTouch {
                    hand,
                    delta: TouchDelta {
                        dx: delta[0],
                        dy: delta[1],
                    },
                },
            }
        })
        .collect();
    Dataset {
        format: dataset::FORMAT.into(),
        version: dataset::VERSION,
        screen: cell.screen,
        intrinsics: cell.intrinsics,
        capture_pose: cell.capture_pose,
        landmarks,
        bounds: None,
        meta: None,
    }
}

fn fit_calibration(ds: &Dataset, seed: u64) -> Calibration {
    let s = FitSettings::fast(Model::HTM, seed);
    calibrate(&ds.problem(), &ds.intrinsics, &s, &mut |_| {
        ControlFlow::Continue(())
    })
    .expect("the simulated session fits")
}

fn fit(ds: &Dataset, seed: u64) -> TargetMap {
    TargetMap::from_calibration(&fit_calibration(ds, seed)).unwrap()
}

/// Mean touching error (mm) of `map` on `cell`: for a 7×5 grid of page points
/// inside the landmarks, the exact image point is mapped to a hand target at
/// varying yaws, the robot descends there, and the contact is compared with
/// the point.
fn touching_error(cell: &Cell, map: &TargetMap) -> f64 {
    let k = cell.screen.mm_per_css_px();
    let (mut sum, mut n) = (0.0, 0);
    for i in 0..7 {
        for j in 0..5 {
            let x = 410.0 + 620.0 * i as f64 / 6.0;
            let y = 160.0 + 380.0 * j as f64 / 4.0;
            let phi = 90.0 - 30.0 * ((i + j) % 7) as f64;
            let (u, v, z) = cell.image_of_page_point(x, y).unwrap();
            let t = map.target(&TargetRequest::pixel(u, v, z, phi)).unwrap();
            let (_, c) = descend(cell, [t.x, t.y], phi);
            sum += k * (c[0] - x).hypot(c[1] - y);
            n += 1;
        }
    }
    sum / n as f64
}

/// `n` manual touches of the new pen on landmarks spread over the grid, yaws
/// spread over 180°.
fn pen_touches(cell: &Cell, n: usize, sim: &mut Sim) -> Vec<PenTouch> {
    let order = [0usize, 8, 4, 2, 6, 1, 7, 3, 5];
    (0..n)
        .map(|i| {
            let l = cell.layout.landmarks[order[i]];
            let phi = if n == 1 {
                0.0
            } else {
                90.0 - 180.0 * i as f64 / (n - 1) as f64
            };
            let (hand, delta) = sim.manual_touch(cell, l.x, l.y, phi);
            PenTouch {
                target: TouchTarget::Landmark(l.id),
                hand,
                delta_css: delta,
            }
        })
        .collect()
}

fn swapped_pen(cell: &Cell) -> Cell {
    let mut c = cell.clone();
    c.pen_tip = [3.5, -27.0, 140.0];
    c
}

#[test]
fn targets_put_the_simulated_pen_on_the_point() {
    let cell = Cell::paper();
    let map = fit(&session(&cell, &mut Sim::new(1)), 1);
    let e = touching_error(&cell, &map);
    println!("touching error of a full calibration on the paper cell: {e:.3} mm");
    assert!(e < 0.6, "{e}");
}

#[test]
fn pen_recalibration_from_three_touches_is_within_ten_percent_of_a_full_one() {
    // Prints how many touches give what accuracy; asserts the acceptance on
    // three. Means over 100 seeded sessions: single sessions scatter by ±50 %.
    let trials = 100u64;
    let counts = [2usize, 3, 4, 6, 9];
    let mut re = vec![0.0; counts.len()];
    let (mut full, mut before, mut stale) = (0.0, 0.0, 0.0);
    for trial in 0..trials {
        let mut sim = Sim::new(1000 + trial);
        let cell = Cell::paper();
        let old = fit(&session(&cell, &mut sim), trial);
        before += touching_error(&cell, &old);
        let swapped = swapped_pen(&cell);
        stale += touching_error(&swapped, &old);
        for (i, &n) in counts.iter().enumerate() {
            let touches = pen_touches(&swapped, n, &mut sim);
            let (_, after) = refit_pen(&old, &touches).unwrap();
            re[i] += touching_error(&swapped, &after);
        }
        full += touching_error(&swapped, &fit(&session(&swapped, &mut sim), trial));
    }
    let t = trials as f64;
    println!(
        "pen re-calibration on the simulated paper cell, {trials} trials (mean touching error on a 7×5 check grid):"
    );
    println!(
        "  calibration before the swap, old pen: {:.3} mm",
        before / t
    );
    for (n, e) in counts.iter().zip(&re) {
        println!("  {n} touches: {:.3} mm", e / t);
    }
    println!("  full re-calibration (9 landmarks): {:.3} mm", full / t);
    println!("  the old pen on the new tool: {:.3} mm", stale / t);
    assert!(stale / t > 5.0, "the swap must matter");
    // Measured with the simulator's default noise over these 100 sessions:
    // 2, 3, 4, 6 and 9 touches 1.21×, 1.07×, 1.02×, 0.96× and 0.93× the full
    // re-calibration's 0.177 mm; over sessions 5000–5099 1.11×, 0.96×,
    // 0.90×, 0.86× and 0.82× (the full re-calibration's mean moves most: a
    // few sessions fit badly). With 20 sessions the ratios moved by ±25 %.
    let ratio = |i: usize| re[i] / full;
    println!(
        "  ratios to the full re-calibration: {:?}",
        (0..counts.len())
            .map(|i| format!("{:.3}", ratio(i)))
            .collect::<Vec<_>>()
    );
    assert!(
        ratio(1) <= 1.10,
        "3 touches {:.3}× the full re-calibration",
        ratio(1)
    );
    assert!(
        ratio(3) <= 1.05,
        "6 touches {:.3}× the full re-calibration",
        ratio(3)
    );
    assert!(
        re[4] < re[1] && re[1] < re[0],
        "more touches must help: {re:?}"
    );
}

/// The drift check on `now` with a calibration made on the original cell:
/// a fresh image from the capture pose and the three planned touches.
fn drift_check(map: &TargetMap, now: &Cell, sim: &mut Sim) -> drift::DriftReport {
    let touches: Vec<PenTouch> = drift::plan(map, 3)
        .iter()
        .map(|p| {
            let l = now.layout.get(p.id).unwrap();
            let (hand, delta) = sim.robot_touch(now, p.hand_xy, p.yaw_deg, [l.x, l.y]);
            drift::planned_touch(p, hand, delta)
        })
        .collect();
    let image: Vec<Sighting> = now
        .layout
        .landmarks
        .iter()
        .map(|l| {
            let (u, v, depth) = sim.sighting(now, l.x, l.y);
            Sighting {
                id: l.id,
                u,
                v,
                depth,
            }
        })
        .collect();
    drift::check(map, &touches, &image, &DriftThresholds::default()).unwrap()
}

fn rotate_camera(cell: &Cell, axis: nalgebra::Unit<nalgebra::Vector3<f64>>, deg: f64) -> Cell {
    let mut c = cell.clone();
    let r = nalgebra::UnitQuaternion::from_axis_angle(&axis, deg.to_radians());
    let iso = c.hand_to_camera.to_isometry()
        * nalgebra::Isometry3::from_parts(nalgebra::Translation3::identity(), r);
    c.hand_to_camera = DensoPose::from_isometry(&iso);
    c
}

#[test]
fn drift_check_names_what_moved_and_stays_quiet_otherwise() {
    use nalgebra::Vector3;
    let mut worst_quiet = (0.0f64, 0.0f64, 0.0f64);
    let mut weakest = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
    for seed in 0..16u64 {
        let mut sim = Sim::new(500 + seed);
        let cell = Cell::paper();
        let map = fit(&session(&cell, &mut sim), seed);

        let quiet = drift_check(&map, &cell, &mut sim);
        let cam = quiet.camera.unwrap();
        worst_quiet.0 = worst_quiet
            .0
            .max(quiet.tablet_shift_mm[0].hypot(quiet.tablet_shift_mm[1]));
        worst_quiet.1 = worst_quiet
            .1
            .max(quiet.tool_change_mm[0].hypot(quiet.tool_change_mm[1]));
        worst_quiet.2 = worst_quiet.2.max(cam.tilt_deg.max(cam.roll_deg.abs()));
        assert!(quiet.holds, "seed {seed}: {:?}", quiet.verdict);

        // The tablet pushed by 1 mm in some direction. Its estimate has the
        // touches' noise (σ ≈ 0.15 mm per axis from three touches).
        let a = (37.0 + 45.0 * seed as f64).to_radians();
        let mut pushed = cell.clone();
        pushed.base_to_tablet.x += a.cos();
        pushed.base_to_tablet.y += a.sin();
        let r = drift_check(&map, &pushed, &mut sim);
        assert!(
            r.tablet_moved && !r.tool_changed && !r.camera.unwrap().moved,
            "seed {seed}: {:?}",
            r.verdict
        );
        let d = r.tablet_shift_mm;
        weakest.0 = weakest.0.min(d[0].hypot(d[1]));
        assert!(
            (d[0] - a.cos()).hypot(d[1] - a.sin()) < 0.5,
            "seed {seed}: {d:?}"
        );

        // The camera bumped by 0.5°: a tilt about its x or y axis, or a roll.
        for axis in [Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()] {
            let bumped = rotate_camera(&cell, axis, 0.5);
            let r = drift_check(&map, &bumped, &mut sim);
            let c = r.camera.unwrap();
            weakest.1 = weakest.1.min(c.tilt_deg.max(c.roll_deg.abs()));
            assert!(
                c.moved && !r.tablet_moved && !r.tool_changed,
                "seed {seed} {axis:?}: {:?}",
                r.verdict
            );
        }

        // The tool bent by 1 mm.
        let mut bent = cell.clone();
        bent.pen_tip[0] += 0.6;
        bent.pen_tip[1] -= 0.8;
        let r = drift_check(&map, &bent, &mut sim);
        assert!(
            r.tool_changed && !r.tablet_moved && !r.camera.unwrap().moved,
            "seed {seed}: {:?}",
            r.verdict
        );
        let t = r.tool_change_mm;
        weakest.2 = weakest.2.min(t[0].hypot(t[1]));
        assert!((t[0] - 0.6).hypot(t[1] + 0.8) < 0.45, "seed {seed}: {t:?}");
    }
    println!(
        "drift check, 16 sessions: without drift at most tablet {:.3} mm, tool {:.3} mm, camera {:.3}°; \
         with it at least tablet {:.3} mm (1 mm shift), camera {:.3}° (0.5° bump), tool {:.3} mm (1 mm bend); limits {:?}",
        worst_quiet.0,
        worst_quiet.1,
        worst_quiet.2,
        weakest.0,
        weakest.1,
        weakest.2,
        DriftThresholds::default()
    );
}

/// A fresh scratch folder for one test.
fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("tabletcal-usage-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn target_json(file: &std::path::Path, uv: &str, depth: &str, yaw: &str) -> serde_json::Value {
    let (code, out) = cli(&[
        "target",
        file.to_str().unwrap(),
        "--uv",
        uv,
        "--depth",
        depth,
        "--yaw",
        yaw,
        "--json",
    ]);
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{out}");
    serde_json::from_str(&out).unwrap()
}

/// A calibration of the simulated paper cell saved as `tabletcal calibrate` would.
fn saved_calibration(dir: &std::path::Path) -> (std::path::PathBuf, Calibration) {
    let c = fit_calibration(&session(&Cell::paper(), &mut Sim::new(7)), 7);
    let path = dir.join("calibration.json");
    std::fs::write(&path, serde_json::to_string_pretty(&c).unwrap()).unwrap();
    (path, c)
}

/// Check points inside the landmarks: (u, v, depth, yaw) of page points seen
/// by the simulated camera.
fn check_points() -> Vec<(f64, f64, f64, f64)> {
    let cell = Cell::paper();
    [
        (450.0, 180.0, 80.0),
        (720.0, 350.0, 0.0),
        (1000.0, 520.0, -75.0),
        (600.0, 500.0, 33.3),
    ]
    .iter()
    .map(|&(x, y, yaw)| {
        let (u, v, z) = cell.image_of_page_point(x, y).unwrap();
        (u, v, z, yaw)
    })
    .collect()
}

/// `tabletcal export CAL --out DIR --pen-z 150`, which must succeed; its output.
fn export(cal: &std::path::Path, out_dir: &std::path::Path) -> String {
    let (code, out) = cli(&[
        "export",
        cal.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
        "--pen-z",
        "150",
    ]);
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{out}");
    out
}

#[test]
fn exported_transforms_give_the_same_targets_through_the_cli() {
    let dir = scratch("export");
    let (cal, _) = saved_calibration(&dir);
    let out_dir = dir.join("out");
    let out = export(&cal, &out_dir);
    for f in [
        "transforms.json",
        "hand_to_camera.yaml",
        "hand_to_camera.txt",
        "pen_tool.txt",
    ] {
        assert!(
            out.contains(&format!("{}", out_dir.join(f).display())),
            "{out}"
        );
    }
    let exported = out_dir.join("transforms.json");
    for (u, v, z, yaw) in check_points() {
        let (uv, depth, yaw) = (format!("{u},{v}"), z.to_string(), yaw.to_string());
        let a = target_json(&cal, &uv, &depth, &yaw);
        let b = target_json(&exported, &uv, &depth, &yaw);
        for k in ["x", "y"] {
            let (a, b) = (a[k].as_f64().unwrap(), b[k].as_f64().unwrap());
            assert!((a - b).abs() < 1e-9, "{k}: {a} vs {b}");
        }
        assert_eq!(a["stages"], 2);
    }
    // The JSON names every transform with its direction and its units.
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&exported).unwrap()).unwrap();
    assert_eq!(j["units"]["length"], "mm");
    let hc = &j["transforms"]["hand→camera"];
    assert_eq!(
        (hc["parent"].as_str(), hc["child"].as_str()),
        (Some("hand"), Some("camera"))
    );
    assert_eq!(hc["not_observed"], serde_json::json!(["z"]));
    assert!(j["transforms"]["base→tablet"]["matrix"].is_array());
    assert_eq!(j["hand→pen_tip"]["z_mm"], 150.0);
    let tool = std::fs::read_to_string(out_dir.join("pen_tool.txt")).unwrap();
    assert!(
        tool.contains("Z = 150.0000") && tool.contains("RX = 0"),
        "{tool}"
    );
}

#[test]
fn the_ros_yaml_parses_as_ros_expects_and_round_trips() {
    use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
    use yaml_rust2::YamlLoader;
    let dir = scratch("yaml");
    let (cal, c) = saved_calibration(&dir);
    let out_dir = dir.join("out");
    let (code, _) = cli(&[
        "export",
        cal.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
        "--parent-frame",
        "J6",
        "--child-frame",
        "sr300_color_optical_frame",
    ]);
    assert_eq!(code, std::process::ExitCode::SUCCESS);
    let text = std::fs::read_to_string(out_dir.join("hand_to_camera.yaml")).unwrap();
    assert!(text.contains("ORDER x, y, z, w"), "{text}");
    assert!(text.contains("static_transform_publisher --x"), "{text}");
    let doc = &YamlLoader::load_from_str(&text).unwrap()[0];
    assert_eq!(doc["header"]["frame_id"].as_str(), Some("J6"));
    assert_eq!(
        doc["child_frame_id"].as_str(),
        Some("sr300_color_optical_frame")
    );
    let tr = &doc["transform"]["translation"];
    let ro = &doc["transform"]["rotation"];
    let f = |y: &yaml_rust2::Yaml| y.as_f64().unwrap_or_else(|| panic!("not a float: {y:?}"));
    let (x, y, z) = (f(&tr["x"]), f(&tr["y"]), f(&tr["z"]));
    let (qx, qy, qz, qw) = (f(&ro["x"]), f(&ro["y"]), f(&ro["z"]), f(&ro["w"]));
    assert!(((qx * qx + qy * qy + qz * qz + qw * qw) - 1.0).abs() < 1e-12);
    // Metres: the camera sits ~34 mm from the flange axis.
    assert!((0.02..0.05).contains(&x.hypot(y)), "({x}, {y})");
    // ROS's (x, y, z, w) read as nalgebra's Quaternion::new(w, i, j, k) is the
    // camera's rotation in the hand: rebuilt, it gives the same targets.
    let iso = Isometry3::from_parts(
        Translation3::new(1000.0 * x, 1000.0 * y, 1000.0 * z),
        UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz)),
    );
    let map = TargetMap::from_calibration(&c).unwrap();
    let rebuilt = TargetMap::from_parts(
        map.model,
        map.capture,
        map.intrinsics,
        iso,
        map.pen,
        map.base_to_tablet,
        map.touch_shift,
        map.stage2,
        map.landmarks.clone(),
        map.mm_per_css_px,
        map.touch_errors,
    )
    .unwrap();
    for (u, v, d, yaw) in check_points() {
        let a = map.target(&TargetRequest::pixel(u, v, d, yaw)).unwrap();
        let b = rebuilt.target(&TargetRequest::pixel(u, v, d, yaw)).unwrap();
        assert!(
            (a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9,
            "{a:?} vs {b:?}"
        );
    }
    // The 4×4 text is the same transform in mm.
    let m = std::fs::read_to_string(out_dir.join("hand_to_camera.txt")).unwrap();
    let rows: Vec<Vec<f64>> = m
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    let h = iso.to_homogeneous();
    for i in 0..4 {
        for j in 0..4 {
            assert!((rows[i][j] - h[(i, j)]).abs() < 1e-9, "[{i}][{j}]");
        }
    }
}

#[test]
fn target_cli_refuses_points_outside_the_calibrated_area_and_bad_files() {
    let dir = scratch("refuse");
    let (cal, _) = saved_calibration(&dir);
    let c = cal.to_str().unwrap();
    // The image corner is far outside the 3×3 grid.
    let (code, _) = cli(&["target", c, "--uv", "5,5", "--depth", "168"]);
    assert_eq!(code, std::process::ExitCode::from(2));
    let (code, out) = cli(&[
        "target",
        c,
        "--uv",
        "5,5",
        "--depth",
        "168",
        "--allow-extrapolation",
    ]);
    assert_eq!(code, std::process::ExitCode::SUCCESS);
    assert!(out.contains("WARNING: extrapolated"), "{out}");
    let (code, out) = cli(&[
        "target", c, "--uv", "338,244", "--depth", "169.2", "--yaw", "-45", "--hand-z", "120",
    ]);
    assert_eq!(code, std::process::ExitCode::SUCCESS);
    assert!(
        out.contains("RZ 225.000") && out.contains("Z 120.000"),
        "{out}"
    );
    let broken = dir.join("broken.json");
    std::fs::write(&broken, "{\"stage1\": {\"vector\": 3}}").unwrap();
    let (code, _) = cli(&[
        "target",
        broken.to_str().unwrap(),
        "--uv",
        "338,244",
        "--depth",
        "169",
    ]);
    assert_eq!(code, std::process::ExitCode::from(2));
    assert!(
        tabletcal::usage::load_map(&broken)
            .unwrap_err()
            .to_string()
            .contains("at ")
    );
}

#[test]
fn recalibrate_pen_and_drift_check_commands() {
    let dir = scratch("recal");
    let (cal, c) = saved_calibration(&dir);
    let map = TargetMap::from_calibration(&c).unwrap();
    let mut sim = Sim::new(77);
    let swapped = swapped_pen(&Cell::paper());
    let touches = pen_touches(&swapped, 3, &mut sim);
    let obs = tabletcal::usage::file::Observations {
        touches: touches.clone(),
        image: vec![],
    };
    let tpath = dir.join("touches.json");
    std::fs::write(&tpath, serde_json::to_string_pretty(&obs).unwrap()).unwrap();
    let new = dir.join("new.json");
    let (code, out) = cli(&[
        "recalibrate-pen",
        cal.to_str().unwrap(),
        tpath.to_str().unwrap(),
        "--out",
        new.to_str().unwrap(),
    ]);
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{out}");
    assert!(out.contains("new pen tip in the hand frame"), "{out}");
    let (fit, _) = refit_pen(&map, &touches).unwrap();
    let loaded = tabletcal::usage::load_map(&new).unwrap();
    assert!((loaded.pen[0] - fit.pen[0]).abs() < 1e-9 && (loaded.pen[1] - fit.pen[1]).abs() < 1e-9);
    assert!(touching_error(&swapped, &loaded) < 0.6);
    // Too few touches is bad input.
    let one = tabletcal::usage::file::Observations {
        touches: touches[..1].to_vec(),
        image: vec![],
    };
    std::fs::write(&tpath, serde_json::to_string(&one).unwrap()).unwrap();
    let (code, _) = cli(&[
        "recalibrate-pen",
        cal.to_str().unwrap(),
        tpath.to_str().unwrap(),
        "--out",
        new.to_str().unwrap(),
    ]);
    assert_eq!(code, std::process::ExitCode::from(2));

    // Drift check: plan, then evaluate on a tablet pushed by 1 mm.
    let (code, out) = cli(&["drift-check", cal.to_str().unwrap(), "--json"]);
    assert_eq!(code, std::process::ExitCode::SUCCESS);
    let plan: Vec<drift::PlannedTouch> = serde_json::from_str(&out).unwrap();
    let want = drift::plan(&map, 3);
    assert_eq!(plan.len(), 3);
    for (a, b) in plan.iter().zip(&want) {
        assert_eq!((a.id, a.yaw_deg), (b.id, b.yaw_deg));
        assert!(
            (a.hand_xy[0] - b.hand_xy[0]).abs() < 1e-9
                && (a.hand_xy[1] - b.hand_xy[1]).abs() < 1e-9
        );
    }
    let mut pushed = Cell::paper();
    pushed.base_to_tablet.y += 1.0;
    for (cell, want) in [
        (Cell::paper(), std::process::ExitCode::SUCCESS),
        (pushed, std::process::ExitCode::from(3)),
    ] {
        let touches: Vec<PenTouch> = plan
            .iter()
            .map(|p| {
                let l = cell.layout.get(p.id).unwrap();
                let (hand, delta) = sim.robot_touch(&cell, p.hand_xy, p.yaw_deg, [l.x, l.y]);
                drift::planned_touch(p, hand, delta)
            })
            .collect();
        let image = cell
            .layout
            .landmarks
            .iter()
            .map(|l| {
                let (u, v, depth) = sim.sighting(&cell, l.x, l.y);
                Sighting {
                    id: l.id,
                    u,
                    v,
                    depth,
                }
            })
            .collect::<Vec<_>>();
        let opath = dir.join("drift.json");
        let o = tabletcal::usage::file::Observations { touches, image };
        std::fs::write(&opath, serde_json::to_string(&o).unwrap()).unwrap();
        let (code, out) = cli(&[
            "drift-check",
            cal.to_str().unwrap(),
            "--observations",
            opath.to_str().unwrap(),
        ]);
        assert_eq!(code, want, "{out}");
        if want != std::process::ExitCode::SUCCESS {
            assert!(out.contains("tablet moved"), "{out}");
        } else {
            assert!(out.contains("calibration holds"), "{out}");
        }
    }
}

#[tokio::test]
async fn the_target_endpoint_answers_operators_and_refuses_outside_the_area() {
    use harness::daemon::TestDaemon;
    use harness::within;
    use reqwest::StatusCode;
    use serde_json::json;
    use std::time::Duration;
    use tabletcal::daemon::Config;
    use tabletcal::http::{Access, Tokens};

    let c = fit_calibration(&session(&Cell::paper(), &mut Sim::new(9)), 9);
    let map = TargetMap::from_calibration(&c).unwrap();
    let d = TestDaemon::start(Config {
        access: Access::Tokens(Tokens::new("op-token", "tab-token")),
        ..Config::default()
    })
    .await
    .unwrap();
    let client = reqwest::Client::new();
    let t = Duration::from_secs(10);
    let post = |body: serde_json::Value, token: &'static str| {
        client
            .post(d.http("/api/target"))
            .bearer_auth(token)
            .json(&body)
            .send()
    };
    let (u, v, z) = Cell::paper().image_of_page_point(720.0, 350.0).unwrap();
    let inside = json!({"uv": [u, v], "depth": z, "yaw": 30.0, "hand_z": 120.0});

    // Nothing loaded yet.
    let res = within(t, "target before loading", post(inside.clone(), "op-token"))
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::CONFLICT);
    // Loading and aiming need the operator's token.
    let text = serde_json::to_string(&c).unwrap();
    let put = |token: &'static str, body: String| {
        client
            .put(d.http("/api/target/calibration"))
            .bearer_auth(token)
            .body(body)
            .send()
    };
    let res = within(
        t,
        "load with a tablet token",
        put("tab-token", text.clone()),
    )
    .await
    .unwrap();
    assert_eq!(res.status(), StatusCode::FORBIDDEN);
    let res = within(
        t,
        "load a broken file",
        put("op-token", "{\"stage1\": 1}".into()),
    )
    .await
    .unwrap();
    assert_eq!(res.status(), StatusCode::BAD_REQUEST);
    let err: serde_json::Value = res.json().await.unwrap();
    assert!(err["error"].as_str().unwrap().contains("stage1"), "{err}");
    let res = within(t, "load", put("op-token", text)).await.unwrap();
    assert_eq!(res.status(), StatusCode::OK, "{:?}", res.text().await);
    let res = within(
        t,
        "target with a tablet token",
        post(inside.clone(), "tab-token"),
    )
    .await
    .unwrap();
    assert_eq!(res.status(), StatusCode::FORBIDDEN);

    // Inside: the library's answer.
    let res = within(t, "target", post(inside, "op-token")).await.unwrap();
    assert_eq!(res.status(), StatusCode::OK);
    let got: serde_json::Value = res.json().await.unwrap();
    let mut req = TargetRequest::pixel(u, v, z, 30.0);
    req.hand_z = Some(120.0);
    let want = map.target(&req).unwrap();
    assert!((got["x"].as_f64().unwrap() - want.x).abs() < 1e-9, "{got}");
    assert!((got["y"].as_f64().unwrap() - want.y).abs() < 1e-9, "{got}");
    assert_eq!(got["pose"]["z"], 120.0);
    assert!(got["uncertainty"]["touch_error_mm"].as_f64().unwrap() > 0.0);
    // The propagated figures at this point, as the library gives them.
    let r95 = got["uncertainty"]["radius95_mm"].as_f64().unwrap();
    assert!(
        (r95 - want.uncertainty.radius95_mm.unwrap()).abs() < 1e-9,
        "{got}"
    );
    assert_eq!(got["uncertainty"]["sigma_mm"].as_array().unwrap().len(), 2);

    // Outside: refused with a clear error unless extrapolation is allowed.
    let outside = json!({"uv": [5.0, 5.0], "depth": 168.0});
    let res = within(t, "target outside", post(outside, "op-token"))
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::UNPROCESSABLE_ENTITY);
    let err: serde_json::Value = res.json().await.unwrap();
    assert_eq!(err["kind"], "outside_calibrated_area");
    assert!(
        err["error"]
            .as_str()
            .unwrap()
            .contains("outside the calibrated tablet area"),
        "{err}"
    );
    assert!(err["distance_mm"].as_f64().unwrap() > 10.0);
    let allowed = json!({"uv": [5.0, 5.0], "depth": 168.0, "allow_extrapolation": true});
    let res = within(t, "target extrapolated", post(allowed, "op-token"))
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::OK);
    let got: serde_json::Value = res.json().await.unwrap();
    assert_eq!(got["extrapolated"], true);
    // The planar model holds at its capture pose only: an image pose is
    // refused in words.
    let mut elsewhere = json!({"uv": [u, v], "depth": z});
    elsewhere["image_pose"] = json!([300.0, 0.0, 400.0, 180.0, 0.0, 180.0]);
    let res = within(t, "target from elsewhere", post(elsewhere, "op-token"))
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::BAD_REQUEST);
    let err: serde_json::Value = res.json().await.unwrap();
    assert!(
        err["error"]
            .as_str()
            .unwrap()
            .starts_with("image_pose: the loaded calibration is the paper's planar model"),
        "{err}"
    );
    // Malformed requests name what is wrong.
    let res = within(
        t,
        "bad request",
        post(json!({"uv": [1.0, 2.0]}), "op-token"),
    )
    .await
    .unwrap();
    assert_eq!(res.status(), StatusCode::BAD_REQUEST);
    let err: serde_json::Value = res.json().await.unwrap();
    assert!(err["error"].as_str().unwrap().contains("depth"), "{err}");
    // Finite but absurd numbers are refused, the field named (a yaw of
    // 1e308° used to come back as a pose with rz = −1e308).
    for (field, body) in [
        ("yaw", json!({"uv": [u, v], "depth": z, "yaw": 1e308})),
        ("depth", json!({"uv": [u, v], "depth": -168.0})),
        ("uv", json!({"uv": [u, 1e12], "depth": z})),
        ("hand_z", json!({"uv": [u, v], "depth": z, "hand_z": 1e9})),
        (
            "rotation",
            json!({"uv": [u, v], "depth": z, "rotation": [180.0, 0.0, 1e308]}),
        ),
        ("camera_point", json!({"camera_point": [0.0, 0.0, 1e300]})),
    ] {
        let res = within(t, "an absurd target", post(body, "op-token"))
            .await
            .unwrap();
        assert_eq!(res.status(), StatusCode::BAD_REQUEST, "{field}");
        let err: serde_json::Value = res.json().await.unwrap();
        let text = err["error"].as_str().unwrap();
        assert!(text.starts_with(&format!("{field} = ")), "{field}: {err}");
    }
}

/// Issue 9: the uncertainty returned with a target is the calibration's
/// covariance propagated to that point plus the touch-noise floor. Over many
/// simulated cells (each a little different from the paper's, the default
/// noise, the paper's layout and yaws) and points drawn uniformly inside the
/// landmarks' hull at random yaws, seen with the same pixel and depth noise,
/// the true error (returned hand x, y against the hand pose that puts the
/// pen exactly on the point) falls within the reported 95 % radius at about
/// the nominal rate, and within the per-axis 1σ at about 68 %.
#[test]
fn target_uncertainty_covers_the_true_error() {
    use tabletcal::calibration::quality::holdout::fit_best;
    use tabletcal::numeric::Gaussian;
    use tabletcal::sim::synth;
    use tabletcal::usage::Stages;
    let started = std::time::Instant::now();
    let noise = synth::Noise::DEFAULT;
    // [stage 1, stage 1+2]: (targets, within 95 % radius, axes within 1σ).
    let mut counts = [(0usize, 0usize, 0usize); 2];
    let (mut radius, mut err) = ([0.0; 2], [0.0; 2]);
    let cells = 60;
    for seed in 0..cells {
        let (cell, _) = harness::cells::varied_cell(7000 + seed);
        let ds = synth::dataset(&cell, &noise, 8000 + seed);
        let c = fit_best(
            &ds.problem(),
            &ds.intrinsics,
            &FitSettings::fast(Model::HTM, 1),
            4,
        )
        .unwrap();
        let map = TargetMap::from_calibration(&c).unwrap();
        let mut g = Gaussian::new(9000 + seed);
        let ([x0, x1], [y0, y1]) = synth::layout_hull_box(&cell);
        for _ in 0..40 {
            let (x, y) = (x0 + (x1 - x0) * g.uniform(), y0 + (y1 - y0) * g.uniform());
            let phi = -90.0 + 180.0 * g.uniform();
            let Some((u, v, z)) = cell.image_of_page_point(x, y) else {
                continue;
            };
            let (u, v, z) = (
                u + noise.pixel * g.normal(),
                v + noise.pixel * g.normal(),
                z + noise.depth_mm * g.normal(),
            );
            if !cell.intrinsics.contains(u, v) {
                continue;
            }
            let truth = cell.hand_pose_touching(x, y, phi, 0.0);
            for (s, stages) in [Stages::Stage1, Stages::Calibrated].into_iter().enumerate() {
                let mut req = TargetRequest::pixel(u, v, z, phi);
                req.stages = stages;
                // Points on the hull's edge may land just outside it with noise.
                req.allow_extrapolation = true;
                let t = map.target(&req).unwrap();
                let (ex, ey) = (t.x - truth.x, t.y - truth.y);
                let r95 = t
                    .uncertainty
                    .radius95_mm
                    .expect("a fresh fit has a covariance");
                let [sx, sy] = t.uncertainty.sigma_mm.unwrap();
                counts[s].0 += 1;
                counts[s].1 += usize::from(ex.hypot(ey) <= r95);
                counts[s].2 += usize::from(ex.abs() <= sx) + usize::from(ey.abs() <= sy);
                radius[s] += r95;
                err[s] += ex.hypot(ey);
            }
        }
    }
    for (s, name) in ["stage 1", "stage 1+2"].iter().enumerate() {
        let (n, in95, in1) = counts[s];
        let (c95, c1) = (in95 as f64 / n as f64, in1 as f64 / (2 * n) as f64);
        println!(
            "{name}: {cells} cells, {n} targets: {:.1} % within the 95 % radius (mean radius \
             {:.3} mm, mean error {:.3} mm), {:.1} % of axes within 1σ ({:.2} s)",
            100.0 * c95,
            radius[s] / n as f64,
            err[s] / n as f64,
            100.0 * c1,
            started.elapsed().as_secs_f64()
        );
        assert!((0.90..0.99).contains(&c95), "{name}: 95 % coverage {c95}");
        // Measured 76 % (stage 1) and 78 % (1+2): the propagated σ is on the
        // conservative side (the 95 % radius holds 97 %).
        assert!((0.58..0.82).contains(&c1), "{name}: 1σ coverage {c1}");
    }
}

/// A cell whose depth camera reads 3 % long: the htm-depth model's fit is
/// used for aiming (its depth scale applied), its targets are the engine's,
/// and exports round-trip to 1e-9 (the JSON carries the scale; the YAML, the
/// 4×4 text and the tool data say that depths must be scaled).
#[test]
fn htm_depth_calibrations_aim_and_export_with_their_depth_scale() {
    use tabletcal::calibration::{HandOrientation, ModelKind};
    use tabletcal::usage::TransformsFile;
    let cell = Cell::paper();
    let mut ds = session(&cell, &mut Sim::new(21));
    for l in &mut ds.landmarks {
        l.depth_mm *= 1.03;
    }
    let model = Model {
        kind: ModelKind::HtmDepth,
        dh_compat: false,
    };
    let c = calibrate(
        &ds.problem(),
        &ds.intrinsics,
        &FitSettings::fast(model, 3),
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap();
    let map = TargetMap::from_calibration(&c).unwrap();
    assert!(
        (map.depth_scale - 1.0 / 1.03).abs() < 0.01,
        "{}",
        map.depth_scale
    );
    assert_eq!(map.depth_scale, c.stage1.vector[12]);
    // The map's targets are the engine's, and they hit the point.
    let k = cell.screen.mm_per_css_px();
    for (x, y, yaw) in [
        (450.0, 180.0, 80.0),
        (720.0, 350.0, 0.0),
        (1000.0, 520.0, -75.0),
    ] {
        let (u, v, z) = cell.image_of_page_point(x, y).unwrap();
        let z = z * 1.03;
        let o = HandOrientation::Yaw(yaw);
        let t = map.target(&TargetRequest::pixel(u, v, z, yaw)).unwrap();
        let want = c.hand_target(u, v, z, &o);
        assert!((t.x - want[0]).abs() < 1e-9 && (t.y - want[1]).abs() < 1e-9);
        let (_, contact) = descend(&cell, [t.x, t.y], yaw);
        let miss = k * (contact[0] - x).hypot(contact[1] - y);
        assert!(miss < 1.0, "({x}, {y}): missed by {miss} mm");
    }
    // JSON round trip through the CLI's export, to 1e-9.
    let dir = scratch("htm-depth");
    let cal = dir.join("calibration.json");
    std::fs::write(&cal, serde_json::to_string_pretty(&c).unwrap()).unwrap();
    let out_dir = dir.join("out");
    let out = export(&cal, &out_dir);
    assert!(out.contains("depths must be scaled"), "{out}");
    let exported = out_dir.join("transforms.json");
    let text = std::fs::read_to_string(&exported).unwrap();
    let j: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(j["model"], "htm-depth");
    assert_eq!(j["depth_scale"].as_f64(), Some(map.depth_scale));
    let back = TransformsFile::from_json(&text).unwrap().to_map().unwrap();
    for (u, v, z, yaw) in check_points() {
        let a = map.target(&TargetRequest::pixel(u, v, z, yaw)).unwrap();
        let b = back.target(&TargetRequest::pixel(u, v, z, yaw)).unwrap();
        assert!(
            (a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9,
            "{a:?} {b:?}"
        );
        assert_eq!(a.uncertainty, b.uncertainty);
        let (uv, depth, yaw) = (format!("{u},{v}"), z.to_string(), yaw.to_string());
        let via_cli = target_json(&exported, &uv, &depth, &yaw);
        assert!((via_cli["x"].as_f64().unwrap() - a.x).abs() < 1e-9);
    }
    for f in ["hand_to_camera.yaml", "hand_to_camera.txt", "pen_tool.txt"] {
        let t = std::fs::read_to_string(out_dir.join(f)).unwrap();
        assert!(t.contains("DEPTH SCALE"), "{f}: {t}");
    }
    // Older files: a transforms export without depth_scale reads as 1, a
    // calibration without a covariance gives no propagated figures.
    let mut old: serde_json::Value = serde_json::from_str(&text).unwrap();
    old.as_object_mut().unwrap().remove("depth_scale");
    old.as_object_mut().unwrap().remove("covariance");
    let old = TransformsFile::from_json(&old.to_string())
        .unwrap()
        .to_map()
        .unwrap();
    assert_eq!(old.depth_scale, 1.0);
    let (u, v, z, yaw) = check_points()[1];
    let t = old.target(&TargetRequest::pixel(u, v, z, yaw)).unwrap();
    assert!(t.uncertainty.radius95_mm.is_none());
    assert!(
        t.uncertainty.basis.contains("no covariance"),
        "{}",
        t.uncertainty.basis
    );
    let mut no_cov = c.clone();
    no_cov.covariance = None;
    let text = serde_json::to_string(&no_cov).unwrap();
    assert!(!text.contains("\"covariance\""));
    let m = tabletcal::usage::map_from_json(&text).unwrap();
    assert!(m.propagation.is_none());
}
