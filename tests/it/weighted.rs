//! The planar six-DoF model fitted by weighted least squares
//! (`calibration::weighted`) against the paper's objective, on simulated
//! nine-landmark cells no test tunes: the error of each fit's targets on
//! fresh landmarks, measured against where the pen must go to touch them,
//! beside the true parameters' error on the same measurements.

use std::ops::ControlFlow;

use tabletcal::calibration::fit::rotation_block;
use tabletcal::calibration::model::Observation;
use tabletcal::calibration::{FitSettings, Model, ModelKind, Objective, calibrate};
use tabletcal::numeric::Gaussian;
use tabletcal::sim::cell::Cell;
use tabletcal::sim::synth::{self, Noise};

/// A fresh landmark: its observation and the hand x, y that puts the pen
/// tip on it exactly.
struct Fresh {
    observation: Observation,
    exact: [f64; 2],
}

/// `count` fresh landmarks over the layout's cells, touched at yaws drawn
/// from [−90°, 90°], with the default noise.
fn fresh(cell: &Cell, count: usize, seed: u64) -> Vec<Fresh> {
    let mut g = Gaussian::new(seed);
    let ([x0, x1], [y0, y1]) = synth::layout_area(cell);
    let k = cell.screen.mm_per_css_px();
    let mut out = Vec::new();
    let mut id = 0;
    while out.len() < count && id < 100 * count as u32 {
        let (x, y) = (x0 + (x1 - x0) * g.uniform(), y0 + (y1 - y0) * g.uniform());
        let phi = -90.0 + 180.0 * g.uniform();
        if let Some(l) = synth::landmark(cell, id, (x, y), phi, &Noise::DEFAULT, &mut g) {
            let t = cell.intrinsics.deproject(l.image.u, l.image.v, l.depth_mm);
            let exact = cell.hand_pose_touching(x, y, phi, 0.0);
            out.push(Fresh {
                observation: Observation {
                    id,
                    camera_point: [t.x, t.y, t.z],
                    page_mm: [k * x, k * y],
                    delta_mm: [k * l.touch.delta.dx, k * l.touch.delta.dy],
                    hand_xy: [l.touch.hand.x, l.touch.hand.y],
                    hand_rotation: rotation_block(&l.touch.hand),
                },
                exact: [exact.x, exact.y],
            });
        }
        id += 1;
    }
    out
}

/// Mean distance, over `fresh`, between the hand x, y `target` aims at from
/// each camera point and the exact one.
fn mean_error(fresh: &[Fresh], target: impl Fn(&Observation) -> [f64; 2]) -> f64 {
    let sum: f64 = fresh
        .iter()
        .map(|f| {
            let h = target(&f.observation);
            (h[0] - f.exact[0]).hypot(h[1] - f.exact[1])
        })
        .sum();
    sum / fresh.len() as f64
}

/// On one cell with noise seed `seed`: the fresh-landmark error of the
/// paper's objective, of the weighted fit, and of the true parameters, mm.
fn errors(cell: &Cell, seed: u64) -> [f64; 3] {
    let ds = synth::dataset(cell, &Noise::DEFAULT, seed);
    let problem = ds.problem();
    let fit = |objective: Objective| {
        let mut settings = FitSettings::fast(Model::HTM, 1);
        settings.bounds = ds.stage1_bounds(ModelKind::Htm, false);
        settings.run_stage2 = false;
        settings.objective = objective;
        calibrate(&problem, &ds.intrinsics, &settings, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap()
        .stage1
        .vector
    };
    let (paper, weighted) = (fit(Objective::Paper), fit(Objective::Weighted));
    let fresh = fresh(cell, 300, 1000 + seed);
    let aim = |params: &[f64]| {
        let k = Model::HTM.kinematics(&problem.capture, params);
        move |o: &Observation| k.hand_target(o.camera_point, &o.hand_rotation)
    };
    let camera = cell.base_to_camera(&cell.capture_pose);
    let truth = |o: &Observation| {
        let [t0, t1, t2] = o.camera_point;
        let seen = camera * nalgebra::Point3::new(t0, t1, t2);
        let b = o.hand_rotation;
        let p = cell.pen_tip;
        let pen = [
            b[0][0] * p[0] + b[0][1] * p[1],
            b[1][0] * p[0] + b[1][1] * p[1],
        ];
        [seen.x - pen[0], seen.y - pen[1]]
    };
    [
        mean_error(&fresh, aim(&paper)),
        mean_error(&fresh, aim(&weighted)),
        mean_error(&fresh, truth),
    ]
}

/// Issue 14: on 24 random nine-landmark cells (tablet turned up to ±40°,
/// camera and pen offsets and screen density varied), the weighted fit's
/// targets on fresh landmarks against the paper objective's, each as a
/// ratio to the true parameters' error on the same measurements (300 fresh
/// landmarks per cell). Measured: the paper's objective 1.560× (worst
/// 2.616×), the weighted one 1.321× (worst 1.781×); the bounds below leave
/// room for a CPU whose last bits differ, not for a change of method.
#[test]
fn the_weighted_objective_aims_closer_to_the_truth_than_the_papers_on_nine_landmark_cells() {
    let cells: Vec<(u64, Cell)> = (0..24)
        .map(|i| 3 * i + 300)
        .map(|seed| (seed, Cell::random(seed)))
        .collect();
    let mut ratios = Vec::new();
    for (seed, cell) in &cells {
        assert_eq!(cell.layout.len(), 9, "cell {seed}");
        let [paper, weighted, truth] = errors(cell, *seed);
        println!(
            "cell {seed}: paper's objective {:.3} mm ({:.3}×), weighted {:.3} mm ({:.3}×), truth {truth:.3} mm",
            paper,
            paper / truth,
            weighted,
            weighted / truth
        );
        ratios.push([paper / truth, weighted / truth]);
    }
    let mean = |k: usize| ratios.iter().map(|r| r[k]).sum::<f64>() / ratios.len() as f64;
    let worst = |k: usize| ratios.iter().map(|r| r[k]).fold(0.0, f64::max);
    println!(
        "24 nine-landmark cells: paper's objective {:.3}× (worst {:.3}×), weighted {:.3}× (worst {:.3}×) the true parameters' error",
        mean(0),
        worst(0),
        mean(1),
        worst(1)
    );
    let (paper, weighted) = (mean(0), mean(1));
    assert!(
        weighted < 0.9 * paper,
        "weighted {weighted:.3}× vs the paper's objective {paper:.3}×"
    );
    assert!(weighted < 1.4, "weighted {weighted:.3}×");
    assert!(
        worst(1) < worst(0),
        "worst cell: {:.3}× vs {:.3}×",
        worst(1),
        worst(0)
    );
}

/// `calibrate --objective weighted` says so in its header and keeps the
/// setting in its JSON; the 3-D model refuses the flag.
#[test]
fn calibrate_takes_the_weighted_objective_for_the_planar_models_only() {
    let fixture = harness::fixture("sato2023.json");
    let path = fixture.to_str().unwrap();
    let (code, out) = harness::cli(&["calibrate", path, "--seed", "1", "--objective", "weighted"]);
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{out}");
    assert!(
        out.lines().next().unwrap().contains("weighted objective"),
        "{out}"
    );
    let (code, out) = harness::cli(&[
        "calibrate",
        path,
        "--seed",
        "1",
        "--objective",
        "weighted",
        "--json",
    ]);
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{out}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["runs"][0]["settings"]["objective"], "weighted");
    // The 3-D model fits this dataset, and refuses the flag (exit 2, the
    // reason on stderr).
    let (code, out) = harness::cli(&["calibrate", path, "--model", "htm3d"]);
    assert_eq!(code, std::process::ExitCode::SUCCESS, "{out}");
    let (code, out) = harness::cli(&[
        "calibrate",
        path,
        "--model",
        "htm3d",
        "--objective",
        "weighted",
    ]);
    assert_eq!(code, std::process::ExitCode::from(2), "{out}");
}
