//! Using a calibration (issue 9) against simulated cells: the run-time target
//! puts the real (simulated) pen where it should, pen re-calibration after a
//! tool swap, the drift check, export round trips, the CLI and the HTTP
//! endpoint. Simulated observations come straight from `sim::cell::Cell` with
//! seeded noise.

use std::ops::ControlFlow;

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use tabletcal::calibration::{FitSettings, Model, calibrate};
use tabletcal::dataset::{self, Dataset, Delta, ImagePoint, LandmarkRecord, PagePoint, Touch};
use tabletcal::geometry::DensoPose;
use tabletcal::sim::cell::Cell;
use tabletcal::usage::drift::{self, Sighting, Thresholds};
use tabletcal::usage::{PenTouch, TargetMap, TargetRequest, TouchTarget, refit_pen};

/// Noise of the simulated cell: blob centres, depth, where the pen lands
/// relative to where it was sent (operator or robot), the tablet's touch
/// readout and the controller's pose readout.
struct Noise {
    pixel: f64,
    depth_mm: f64,
    miss_css: f64,
    touch_css: f64,
    hand_mm: f64,
}

const NOISE: Noise = Noise {
    pixel: 0.3,
    depth_mm: 0.5,
    miss_css: 4.0,
    touch_css: 1.0,
    hand_mm: 0.02,
};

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
        h.x += self.gauss(NOISE.hand_mm);
        h.y += self.gauss(NOISE.hand_mm);
        h
    }

    /// An operator's touch aimed at page point (x, y): the pen lands a few px
    /// off; returns the hand readout and the tablet's Δ (contact − aim).
    fn manual_touch(&mut self, cell: &Cell, x: f64, y: f64, phi: f64) -> (DensoPose, [f64; 2]) {
        let m = NOISE.miss_css;
        let (mx, my) = (
            m * (2.0 * self.uniform() - 1.0),
            m * (2.0 * self.uniform() - 1.0),
        );
        let hand = cell.hand_pose_touching(x + mx, y + my, phi, 0.0);
        let delta = [
            mx + self.gauss(NOISE.touch_css),
            my + self.gauss(NOISE.touch_css),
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
            contact[0] - aim[0] + self.gauss(NOISE.touch_css),
            contact[1] - aim[1] + self.gauss(NOISE.touch_css),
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
            let (hand, delta) = sim.manual_touch(cell, l.x, l.y, 90.0 - 22.5 * m as f64);
            LandmarkRecord {
                id: l.id,
                page: PagePoint { x: l.x, y: l.y },
                image: ImagePoint { u, v },
                depth_mm: depth,
                blob: None,
                touch: Touch {
                    hand,
                    delta: Delta {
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

fn fit(ds: &Dataset, seed: u64) -> TargetMap {
    let s = FitSettings::fast(Model::HTM, seed);
    let c = calibrate(&ds.problem(), &ds.intrinsics, &s, &mut |_| {
        ControlFlow::Continue(())
    })
    .expect("the simulated session fits");
    TargetMap::from_calibration(&c).unwrap()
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
    // three. Means over 20 seeded sessions: single sessions scatter by ±50 %.
    let trials = 20u64;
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
    let three = re[1] / t;
    assert!(
        three <= 1.10 * full / t,
        "3 touches {three} vs full {}",
        full / t
    );
    assert!(re[4] < re[0], "more touches must help: {re:?}");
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
    drift::check(map, &touches, &image, &Thresholds::default()).unwrap()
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
    for seed in 0..8u64 {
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
        assert!(
            (d[0] - a.cos()).hypot(d[1] - a.sin()) < 0.5,
            "seed {seed}: {d:?}"
        );

        // The camera bumped by 0.5°: a tilt about its x or y axis, or a roll.
        for axis in [Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()] {
            let bumped = rotate_camera(&cell, axis, 0.5);
            let r = drift_check(&map, &bumped, &mut sim);
            let c = r.camera.unwrap();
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
        assert!((t[0] - 0.6).hypot(t[1] + 0.8) < 0.45, "seed {seed}: {t:?}");
    }
    println!(
        "drift check without drift, worst of 8 sessions: tablet {:.3} mm, tool {:.3} mm, camera {:.3}° (limits {:?})",
        worst_quiet.0,
        worst_quiet.1,
        worst_quiet.2,
        Thresholds::default()
    );
}
