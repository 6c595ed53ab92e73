//! Speed of the 3-D model's fit (`calibrate --model htm3d`), printed (no
//! timed assertions): on the paper's cell, three captures of a 7×5 grid (35
//! landmarks) and nine touches, over 100 noise seeds,
//!
//! - the whole default fit (the planar six-DoF start on the first capture,
//!   then the maximum-likelihood fit, [`rigid::calibrate`]);
//! - the maximum-likelihood fit alone from that start ([`rigid::fit`]);
//! - the fit started from the touches alone (touches aimed at no landmark,
//!   [`rigid::calibrate_any`]);
//!
//! each with its median and 90th percentile, and how many seeds reached the
//! optimum: the same parameters (within 1 µm and 1 µrad) as the fit started
//! from the true parameters. Target: ≤ 5 ms median, 100 of 100.
//!
//! Then the 3-D quality report ([`quality3d::assess`], the fit given) on the
//! same datasets and on the same captures with 30 touches (the nine at four
//! hand yaws, the first 30), median and p90. Target: ≤ 200 ms for the
//! latter.
//!
//! `cargo bench -p tabletcal --bench rigid`

use std::time::{Duration, Instant};

use tabletcal::calibration::capture_set::CaptureSetPlan;
use tabletcal::calibration::quality::rigid as quality3d;
use tabletcal::calibration::rigid::{self, Problem3d, RigidFit, RigidParams};
use tabletcal::dataset::DatasetV2;
use tabletcal::sim::cell::Cell;
use tabletcal::sim::recording::{Recorder, RecordingNoise};

const SEEDS: u64 = 100;

/// Three captures (the capture pose and two more), as `tests/it/rigid.rs`.
fn recorder(cell: &Cell) -> Recorder {
    let plan = CaptureSetPlan {
        extra: 2,
        ..CaptureSetPlan::DEFAULT
    };
    Recorder::dense_grid_set(cell, &plan)
}

/// Largest difference of two fits' parameters: mm for positions, degrees
/// turned into µrad-comparable mm over a 1 m lever for angles.
fn distance(a: &RigidParams, b: &RigidParams) -> f64 {
    let pose = |p: &tabletcal::geometry::DensoPose| [p.x, p.y, p.z, p.rx, p.ry, p.rz];
    let (pa, pb) = (
        [pose(&a.hand_to_camera), pose(&a.base_to_tablet)].concat(),
        [pose(&b.hand_to_camera), pose(&b.base_to_tablet)].concat(),
    );
    let mut worst: f64 = 0.0;
    for (i, (x, y)) in pa.iter().zip(&pb).enumerate() {
        let d = if i % 6 < 3 {
            (x - y).abs()
        } else {
            // Degrees to mm at 1 m (1 µrad ↔ 1 µm); angles wrap.
            let mut e = (x - y).rem_euclid(360.0);
            if e > 180.0 {
                e = 360.0 - e;
            }
            e.to_radians() * 1000.0
        };
        worst = worst.max(d);
    }
    for (x, y) in a.pen_tip.iter().zip(&b.pen_tip) {
        worst = worst.max((x - y).abs());
    }
    worst
}

struct Row {
    name: &'static str,
    times: Vec<Duration>,
    optimum: usize,
    failed: usize,
}

impl Row {
    fn new(name: &'static str) -> Row {
        Row {
            name,
            times: Vec::new(),
            optimum: 0,
            failed: 0,
        }
    }

    fn add(&mut self, took: Duration, fit: Option<&RigidFit>, best: &RigidParams) {
        self.times.push(took);
        match fit {
            Some(f) if distance(&f.params, best) < 1e-3 => self.optimum += 1,
            Some(_) => {}
            None => self.failed += 1,
        }
    }

    /// Prints the median, p90 and, with `optimum`, how many seeds reached
    /// it.
    fn print(&mut self, optimum: bool) {
        self.times.sort();
        let at = |q: f64| self.times[((self.times.len() - 1) as f64 * q).round() as usize];
        let reached = if optimum {
            format!("optimum on {} of", self.optimum)
        } else {
            "over".to_string()
        };
        println!(
            "{:<58} median {:>7.2} ms, p90 {:>7.2} ms; {reached} {} seeds{}",
            self.name,
            at(0.5).as_secs_f64() * 1e3,
            at(0.9).as_secs_f64() * 1e3,
            self.times.len(),
            if self.failed > 0 {
                format!(" ({} failed)", self.failed)
            } else {
                String::new()
            }
        );
    }
}

fn main() {
    let cell = Cell::paper();
    let rec = recorder(&cell);
    let truth = RigidParams {
        hand_to_camera: cell.hand_to_camera,
        pen_tip: cell.pen_tip,
        base_to_tablet: cell.base_to_tablet,
    };
    let first: DatasetV2 = rec.record(&cell, &RecordingNoise::DEFAULT, 1).unwrap();
    println!(
        "3-D fit on the paper's cell: {} captures, {} camera points, {} touches; {SEEDS} noise seeds; {} threads",
        first.captures.len(),
        first
            .captures
            .iter()
            .map(|c| c.landmarks.len())
            .sum::<usize>(),
        first.touches.len(),
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    let mut whole = Row::new("calibrate (planar start + 3-D fit, the default)");
    let mut alone = Row::new("the 3-D fit alone, from the planar start");
    let mut touches = Row::new("calibrate_any, touches aimed at no landmark");
    let mut report9 = Row::new("quality report (3-D), nine touches");
    let mut report30 = Row::new("quality report (3-D), 30 touches");
    let mut rec30 = rec.clone();
    rec30.touches = (0..30)
        .map(|i| {
            let mut t = rec.touches[i % rec.touches.len()];
            t.orientation[2] += [0.0, 60.0, -60.0, 30.0][i / rec.touches.len()];
            t
        })
        .collect();
    for seed in 1..=SEEDS {
        let ds = rec.record(&cell, &RecordingNoise::DEFAULT, seed).unwrap();
        let problem = Problem3d::new(&ds);
        let best = rigid::fit(&problem, &truth)
            .expect("the fit from the truth")
            .params;

        let t = Instant::now();
        let r = rigid::calibrate(&ds, 1);
        whole.add(t.elapsed(), r.as_ref().ok().map(|(f, _)| f), &best);

        if let Ok((_, v)) = &r {
            let start = RigidParams::from_planar(v, &ds);
            let t = Instant::now();
            let f = rigid::fit(&problem, &start);
            alone.add(t.elapsed(), f.as_ref().ok(), &best);
        }

        let mut auto = ds.clone();
        for t in &mut auto.touches {
            t.landmark = None;
        }
        let t = Instant::now();
        let f = rigid::calibrate_any(&auto, 1);
        touches.add(t.elapsed(), f.as_ref().ok().map(|(f, _)| f), &best);

        for (row, ds) in [
            (&mut report9, ds.clone()),
            (
                &mut report30,
                rec30.record(&cell, &RecordingNoise::DEFAULT, seed).unwrap(),
            ),
        ] {
            let Ok((fit, _)) = rigid::calibrate(&ds, 1) else {
                row.failed += 1;
                continue;
            };
            let t = Instant::now();
            let q = quality3d::assess(&ds, &fit);
            row.times.push(t.elapsed());
            if q.is_err() {
                row.failed += 1;
            }
        }
    }
    whole.print(true);
    alone.print(true);
    touches.print(true);
    report9.print(false);
    report30.print(false);
}
