//! Speed figures of the calibration engine, printed (no timed assertions):
//! objective evaluations per second on 1 thread and on all threads, the default
//! two-stage fit on sato2023 over 100 seeds (wall time and the fraction that
//! reaches the optimum), and the paper's setting N = G = 10 000 (10⁸ evaluations).
//!
//! `cargo bench -p tabletcal --bench calibration` runs everything;
//! `-- quick` skips the paper's setting, `-- paper [G]` runs only it (with G
//! generations instead of 10 000 if given), `-- default`
//! runs only the default fit (three rounds); `-- tune` sweeps the default settings.

use std::ops::ControlFlow;
use std::time::{Duration, Instant};

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use rayon::prelude::*;
use tabletcal::calibration::batch::Batch;
use tabletcal::calibration::fit::FitCovariance;
use tabletcal::calibration::{FitSettings, Model, Problem, calibrate, de};
use tabletcal::dataset::Dataset;

fn paper() -> Dataset {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/sato2023.json");
    Dataset::load(std::path::Path::new(path)).expect("fixture")
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
}

fn evals_per_second(problem: &Problem, threads: usize, batched: bool) -> f64 {
    let b = tabletcal::calibration::bounds::PAPER_HTM;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let pop: Vec<[f64; 12]> = (0..10_000)
        .map(|_| {
            let mut x = [0.0; 12];
            for (v, b) in x.iter_mut().zip(&b) {
                *v = b[0] + (b[1] - b[0]) * (rng.next_u32() as f64 / u32::MAX as f64);
            }
            x
        })
        .collect();
    let model = Model::HTM;
    let rounds = 100;
    let p = pool(threads);
    let start = Instant::now();
    let mut sink = 0.0;
    let batch = Batch::new(problem, &model).expect("six-DoF has a batch path");
    let flat: Vec<f64> = pop.iter().flatten().copied().collect();
    let mut out = vec![0.0; pop.len()];
    for _ in 0..rounds {
        sink += p.install(|| {
            if batched {
                out.par_chunks_mut(de::CHUNK)
                    .zip(flat.par_chunks(de::CHUNK * 12))
                    .for_each(|(v, x)| batch.eval(x, v));
                out.iter().sum::<f64>()
            } else {
                pop.par_iter()
                    .map(|x| problem.score(&model, x).total)
                    .sum::<f64>()
            }
        });
    }
    let t = start.elapsed().as_secs_f64();
    assert!(sink.is_finite());
    (rounds * pop.len()) as f64 / t
}

struct Sweep {
    times: Vec<Duration>,
    /// Of each fit's time, the parameter covariance computed at its end.
    covariance: Vec<Duration>,
    reached: usize,
    evals: u64,
}

fn default_fits(
    ds: &Dataset,
    seeds: std::ops::RangeInclusive<u64>,
    tweak: &dyn Fn(&mut FitSettings),
) -> Sweep {
    let problem = ds.problem();
    let mut sweep = Sweep {
        times: Vec::new(),
        covariance: Vec::new(),
        reached: 0,
        evals: 0,
    };
    let one = pool(1);
    for seed in seeds {
        let mut s = FitSettings::fast(Model::HTM, seed);
        s.bounds = ds.stage1_bounds(Model::HTM.kind, false);
        s.stage2_bounds = ds.stage2_bounds();
        tweak(&mut s);
        let start = Instant::now();
        let c = one
            .install(|| {
                calibrate(&problem, &ds.intrinsics, &s, &mut |_| {
                    ControlFlow::Continue(())
                })
            })
            .unwrap();
        sweep.times.push(start.elapsed());
        let again = Instant::now();
        std::hint::black_box(FitCovariance::of(&problem, &c));
        sweep.covariance.push(again.elapsed());
        sweep.evals +=
            c.stage1.run.evaluations + c.stage2.as_ref().map_or(0, |s| s.run.evaluations);
        if c.stage1.score.total < 1.6745 && c.final_score().total <= 1.003 {
            sweep.reached += 1;
        }
    }
    sweep.times.sort();
    sweep.covariance.sort();
    sweep
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn report(label: &str, s: &Sweep) {
    let n = s.times.len();
    println!(
        "{label}: {}/{} seeds reach the optimum; wall time median {:.3} ms, p90 {:.3} ms, max {:.3} ms; mean {:.0} evaluations; of each fit, the parameter covariance (median) {:.3} ms",
        s.reached,
        n,
        ms(s.times[n / 2]),
        ms(s.times[n * 9 / 10]),
        ms(s.times[n - 1]),
        s.evals as f64 / n as f64,
        ms(s.covariance[n / 2])
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "quick");
    let ds = paper();
    let problem = ds.problem();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());

    if args.iter().any(|a| a == "tune") {
        for n in [8, 12, 16] {
            for every in [8, 16, 32] {
                for tol in [1e-4, 1e-6] {
                    let s = default_fits(&ds, 1..=300, &|s| {
                        s.stage1.population = n;
                        s.stage1.polish_every = every;
                        s.stage1.tol = Some(tol);
                        s.stage2.polish_every = every;
                        s.stage2.tol = Some(tol);
                    });
                    report(&format!("N {n} polish every {every} tol {tol:e}"), &s);
                }
            }
        }
        return;
    }

    if args.iter().any(|a| a == "default") {
        // The default fit alone, three times (the machine may be shared).
        for round in 1..=3 {
            let load = load_average();
            let s = default_fits(&ds, 1..=100, &|_| {});
            report(
                &format!(
                    "default two-stage fit, 1 thread, seeds 1-100, round {round} (load {load})"
                ),
                &s,
            );
        }
        return;
    }
    if let Some(i) = args.iter().position(|a| a == "paper") {
        // `-- paper G`: the paper's N = 10 000 with only G generations (a
        // quicker A/B comparison of the same hot path).
        let generations = args.get(i + 1).and_then(|g| g.parse().ok());
        paper_setting(&ds, &problem, cores, generations);
        return;
    }

    println!(
        "objective: six-DoF stage-1 F1 on sato2023 (9 landmarks); batch SIMD: {}",
        Batch::new(&problem, &Model::HTM)
            .expect("six-DoF has a batch path")
            .simd()
    );
    for (label, batched) in [("scalar", false), ("batch (SIMD over individuals)", true)] {
        println!(
            "  {label}, 1 thread:   {:.3e} evaluations/s",
            evals_per_second(&problem, 1, batched)
        );
        println!(
            "  {label}, {cores} threads:  {:.3e} evaluations/s",
            evals_per_second(&problem, cores, batched)
        );
    }

    let s = default_fits(&ds, 1..=100, &|_| {});
    report("default two-stage fit, 1 thread, seeds 1-100", &s);

    // DE alone, without the closed-form start, for comparison.
    let s = default_fits(&ds, 1..=100, &|s| {
        s.start_from_estimate = false;
    });
    report("same without the closed-form start (DE alone, N 12)", &s);
    let s = default_fits(&ds, 1..=100, &|s| {
        s.start_from_estimate = false;
        s.stage1.population = 48;
        s.stage1.polish_every = 4;
    });
    report("DE alone, N 48, polish every 4", &s);

    if quick {
        return;
    }
    paper_setting(&ds, &problem, cores, None);
}

/// CPU time of this process so far (user + system, all threads), from
/// /proc/self/stat; `None` where that is unavailable.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let after = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = after.split_whitespace().collect();
    // Fields 14 and 15 of proc(5), counted after the command name.
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn paper_setting(ds: &Dataset, problem: &Problem, cores: usize, generations: Option<usize>) {
    let mut s = de::DeSettings::paper(1);
    s.seed = 1;
    if let Some(g) = generations {
        s.generations = g;
    }
    let b = ds.stage1_bounds(Model::HTM.kind, false).unwrap();
    let model = Model::HTM;
    let batch = Batch::new(problem, &model).expect("six-DoF has a batch path");
    let f = |xs: &[f64], out: &mut [f64]| batch.eval(xs, out);
    let none = |x0: &[f64], f0: f64, _: &[f64], _: usize| (x0.to_vec(), f0, 0);
    let load = load_average();
    let cpu0 = cpu_seconds();
    let start = Instant::now();
    let out = pool(cores)
        .install(|| de::minimize_batch(&f, &b, &s, &[], &none, &mut |_| ControlFlow::Continue(())))
        .unwrap();
    let t = start.elapsed();
    let cpu = match (cpu0, cpu_seconds()) {
        (Some(a), Some(b)) => format!(
            "{:.2} s ({:.0} ns per evaluation)",
            b - a,
            (b - a) * 1e9 / out.evaluations as f64
        ),
        _ => "unknown".into(),
    };
    println!(
        "paper setting N = 10000, G = {}, stage 1, seed 1, {cores} threads, SIMD {}: {:.2} s wall for {} evaluations, F1 = {:.5}; CPU time {cpu} (load average before: {load}, after: {})",
        s.generations,
        batch.simd(),
        t.as_secs_f64(),
        out.evaluations,
        out.value,
        load_average()
    );
}
