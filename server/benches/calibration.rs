//! Speed figures of the calibration engine, printed (no timed assertions):
//! which SIMD path runs, the batch kernels' cost per evaluation, the default
//! fits on sato2023 over 100 seeds (six-DoF and DH: wall time and the
//! fraction that reaches the optimum), the quality report and `--compare`
//! (warm refits, the default, with the cold refits in the same run), the
//! `calibrate --json` command per seed against the fit itself, and the
//! paper's setting N = G = 10 000 (10⁸ evaluations per stage).
//!
//! `cargo bench -p tabletcal --bench calibration` runs everything; the
//! machine may be shared, so every section prints the load average and the
//! timed sections report medians (or the fastest of a few rounds where one
//! run is long). `-- quick` skips the paper's setting; `-- kernels`,
//! `-- default`, `-- dh`, `-- quality`, `-- json` run one section;
//! `-- paper [G]` runs only the paper's stage 1 (with G generations instead
//! of 10 000 if given) and `-- paper-both` both stages as `calibrate --paper`
//! does; `-- tune` sweeps the default settings. `-- avx2` or `-- scalar`
//! beside any of them caps the batch kernels' instruction set
//! ([`simd::limit_simd`]): the AVX2 path's figures on an AVX-512 machine.

use std::ops::ControlFlow;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use tabletcal::calibration::batch::{Batch, Stage2Batch};
use tabletcal::calibration::fit::FitCovariance;
use tabletcal::calibration::quality::{self, Options, compare};
use tabletcal::calibration::simd::{self, SimdLimit};
use tabletcal::calibration::stage2::Stage2Problem;
use tabletcal::calibration::{Calibration, FitSettings, Model, ModelKind, Problem, calibrate, de};
use tabletcal::dataset::Dataset;

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/sato2023.json");

fn paper() -> Dataset {
    tabletcal::dataset::load(std::path::Path::new(FIXTURE)).expect("fixture")
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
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

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

fn dh() -> Model {
    Model {
        kind: ModelKind::Dh,
        dh_compat: false,
    }
}

fn depth() -> Model {
    Model {
        kind: ModelKind::HtmDepth,
        dh_compat: false,
    }
}

/// Random individuals in `bounds`, row-major.
fn population(bounds: &[[f64; 2]], n: usize) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    (0..n * bounds.len())
        .map(|k| {
            let b = bounds[k % bounds.len()];
            b[0] + (b[1] - b[0]) * (rng.next_u32() as f64 / u32::MAX as f64)
        })
        .collect()
}

/// Nanoseconds per evaluation of `eval` over `n` individuals, one thread,
/// the fastest of `rounds` passes (the least disturbed by other work).
fn ns_per_eval(n: usize, rounds: usize, eval: &mut dyn FnMut() -> f64) -> f64 {
    let mut best = f64::INFINITY;
    let mut sink = 0.0;
    for _ in 0..rounds {
        let t = Instant::now();
        sink += eval();
        best = best.min(t.elapsed().as_secs_f64());
    }
    assert!(sink.is_finite());
    best * 1e9 / n as f64
}

fn kernels(ds: &Dataset) {
    let problem = ds.problem();
    println!(
        "kernels: ns per evaluation, 1 thread, fastest of 20 passes over 4096 individuals (load {})",
        load_average()
    );
    let n = 4096;
    for (name, model) in [
        ("six-DoF F1", Model::HTM),
        ("DH F1", dh()),
        ("depth-scale F1", depth()),
    ] {
        let b = ds.stage1_bounds(model.kind, false).unwrap();
        let xs = population(&b, n);
        let d = b.len();
        let batch = Batch::new(&problem, &model).unwrap();
        let mut out = vec![0.0; n];
        let scalar = ns_per_eval(n, 20, &mut || {
            xs.chunks(d).map(|x| problem.score(&model, x).total).sum()
        });
        let simd = ns_per_eval(n, 20, &mut || {
            batch.eval(&xs, &mut out);
            out.iter().sum()
        });
        println!(
            "  {name:<15} scalar {scalar:6.1} ns, batch {simd:6.1} ns ({:.1}x)",
            scalar / simd
        );
    }
    let theta = [
        -2.045, 34.092, -0.495, 0.481, 0.73, -0.468, -22.27, 1.53, -11.943, -1.265, 193.342, 31.627,
    ];
    let s2 = Stage2Problem::new(&problem, &Model::HTM, &theta);
    let b2 = Stage2Batch::new(&s2).unwrap();
    let xs = population(&ds.stage2_bounds(), n);
    let mut out = vec![0.0; n];
    let scalar = ns_per_eval(n, 20, &mut || {
        xs.chunks(10).map(|q| s2.score(q).total).sum()
    });
    let simd = ns_per_eval(n, 20, &mut || {
        b2.eval(&xs, &mut out);
        out.iter().sum()
    });
    println!(
        "  {:<15} scalar {scalar:6.1} ns, batch {simd:6.1} ns ({:.1}x)",
        "stage-2 F2",
        scalar / simd
    );
}

struct Sweep {
    times: Vec<Duration>,
    /// Of each fit's time, the parameter covariance computed at its end.
    covariance: Vec<Duration>,
    reached: usize,
    evals: u64,
}

/// The default fit of `model` on seeds 1–100 (one thread); `optimum(c)` says
/// whether a fit reached the optimum.
fn default_fits(
    ds: &Dataset,
    model: Model,
    seeds: std::ops::RangeInclusive<u64>,
    tweak: &dyn Fn(&mut FitSettings),
    optimum: &dyn Fn(&Calibration) -> bool,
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
        let mut s = FitSettings::fast(model, seed);
        s.bounds = ds.stage1_bounds(model.kind, false);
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
        if optimum(&c) {
            sweep.reached += 1;
        }
    }
    sweep.times.sort();
    sweep.covariance.sort();
    sweep
}

/// The six-DoF optimum on sato2023 (F¹ 1.6739, F² ≤ 1.003).
fn htm_optimum(c: &Calibration) -> bool {
    c.stage1.score.total < 1.6745 && c.final_score().total <= 1.003
}

/// The DH optimum on sato2023 (Eq. 20 as written: F¹ 7.46748, F² 3.89069;
/// before the polish held parameters at their bounds, this test was the
/// looser F¹ < 7.472 and F² ≤ 4.183).
fn dh_optimum(c: &Calibration) -> bool {
    c.stage1.score.total < 7.4676 && c.final_score().total <= 3.8908
}

fn report(label: &str, s: &Sweep) -> f64 {
    let n = s.times.len();
    let med = ms(s.times[n / 2]);
    println!(
        "{label}: {}/{} seeds reach the optimum; wall time median {med:.3} ms, p90 {:.3} ms, max {:.3} ms; mean {:.0} evaluations; of each fit, the parameter covariance (median) {:.3} ms",
        s.reached,
        n,
        ms(s.times[n * 9 / 10]),
        ms(s.times[n - 1]),
        s.evals as f64 / n as f64,
        ms(s.covariance[n / 2])
    );
    med
}

fn default_section(ds: &Dataset, rounds: usize) {
    for round in 1..=rounds {
        let load = load_average();
        let s = default_fits(ds, Model::HTM, 1..=100, &|_| {}, &htm_optimum);
        report(
            &format!(
                "default two-stage fit, six-DoF, 1 thread, seeds 1-100, round {round} (load {load})"
            ),
            &s,
        );
    }
}

fn dh_section(ds: &Dataset, rounds: usize) {
    for round in 1..=rounds {
        let load = load_average();
        let six = default_fits(ds, Model::HTM, 1..=100, &|_| {}, &htm_optimum);
        let t6 = report(
            &format!("round {round} (load {load}): six-DoF default fit"),
            &six,
        );
        let d = default_fits(ds, dh(), 1..=100, &|_| {}, &dh_optimum);
        let td = report(
            &format!("round {round}: DH default fit (its block-fit start)"),
            &d,
        );
        // What the start is worth: DH from DE's random population alone.
        let cold = default_fits(
            ds,
            dh(),
            1..=100,
            &|s| s.start_from_estimate = false,
            &dh_optimum,
        );
        let tc = report(
            &format!("round {round}: DH without its start (DE alone)"),
            &cold,
        );
        println!(
            "  DH / six-DoF median: {:.2}x; DH without its start / six-DoF: {:.2}x",
            td / t6,
            tc / t6
        );
    }
}

/// The quality report (the fit given, as the console makes it) and
/// `--compare` (fits included, as the CLI runs it), warm and cold refits.
fn quality_section(ds: &Dataset, runs: usize) {
    let problem = ds.problem();
    println!(
        "quality report on sato2023, {} threads, median of {runs} runs (load {}):",
        rayon::current_num_threads(),
        load_average()
    );
    for (name, model) in [
        ("six-DoF", Model::HTM),
        ("DH", dh()),
        ("depth-scale", depth()),
    ] {
        let mut s = FitSettings::fast(model, 1);
        s.bounds = ds.stage1_bounds(model.kind, false);
        s.stage2_bounds = ds.stage2_bounds();
        let full = quality::holdout::fit_best(&problem, &ds.intrinsics, &s, 4).unwrap();
        let mut line = format!("  {name:<11}");
        for warm in [true, false] {
            let opts = Options {
                warm_start: warm,
                ..Options::default()
            };
            let mut times = Vec::new();
            let mut parts = (0.0, 0.0, 0);
            for _ in 0..runs {
                let t = Instant::now();
                let r = quality::assess_fitted(&problem, &ds.intrinsics, &s, &full, 0.0, &opts)
                    .unwrap();
                times.push(t.elapsed());
                parts = (
                    r.timings.hold_out,
                    r.timings.uncertainty,
                    r.hold_out.restarted(),
                );
            }
            line += &format!(
                "  {}: {:7.2} ms (refits {:.2} ms, {} of 9 restarted; the rest {:.2} ms)",
                if warm {
                    "warm (the default)"
                } else {
                    "cold (--cold-refits)"
                },
                ms(median(times)),
                parts.0 * 1e3,
                parts.2,
                parts.1 * 1e3
            );
        }
        println!("{line}");
    }
    let bounds_for = |kind: ModelKind| ds.stage1_bounds(kind, false);
    let mut base = FitSettings::fast(Model::HTM, 1);
    base.stage2_bounds = ds.stage2_bounds();
    let mut line = "  --compare (three models, fits included)".to_string();
    for warm in [true, false] {
        let opts = Options {
            warm_start: warm,
            ..Options::default()
        };
        let times: Vec<Duration> = (0..runs.min(5))
            .map(|_| {
                let t = Instant::now();
                compare::compare(
                    &problem,
                    &ds.intrinsics,
                    &base,
                    &compare::default_models(),
                    &bounds_for,
                    &opts,
                )
                .unwrap();
                t.elapsed()
            })
            .collect();
        line += &format!(
            "  {}: {:.1} ms",
            if warm { "warm" } else { "cold" },
            ms(median(times))
        );
    }
    println!("{line}");
}

/// `tabletcal calibrate --json --threads 1` as a user runs it (the binary,
/// stdout into a pipe): the marginal cost of 40 more seeds, per seed, against
/// the fit's own median.
fn json_section(ds: &Dataset) {
    let fit = {
        let s = default_fits(ds, Model::HTM, 1..=41, &|_| {}, &htm_optimum);
        ms(s.times[s.times.len() / 2])
    };
    let run = |seeds: u64| {
        let list: Vec<String> = (1..=seeds).map(|s| s.to_string()).collect();
        let t = Instant::now();
        let out = Command::new(env!("CARGO_BIN_EXE_tabletcal"))
            .args(["calibrate", FIXTURE, "--json", "--threads", "1", "--seed"])
            .arg(list.join(","))
            .stdout(Stdio::piped())
            .output()
            .expect("the tabletcal binary runs");
        assert!(out.status.success());
        (t.elapsed(), out.stdout.len())
    };
    let (mut one, mut many) = (Vec::new(), Vec::new());
    let mut bytes = 0;
    for _ in 0..5 {
        one.push(run(1).0);
        let (t, b) = run(41);
        many.push(t);
        bytes = b;
    }
    let per_seed = (ms(median(many)) - ms(median(one))) / 40.0;
    println!(
        "calibrate --json --threads 1 (load {}): {per_seed:.3} ms per seed (marginal cost of 40 more seeds, median of 5 runs; {} KB of JSON for 41), the fit itself {fit:.3} ms median: {:.2}x",
        load_average(),
        bytes / 1024,
        per_seed / fit
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let has = |a: &str| args.iter().any(|x| x == a);
    let ds = paper();
    let problem = ds.problem();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if has("avx2") {
        simd::limit_simd(SimdLimit::Avx2);
    } else if has("scalar") {
        simd::limit_simd(SimdLimit::Scalar);
    }
    println!(
        "SIMD path: {} (pulp's runtime dispatch: V4 = AVX-512, V3 = AVX2, Scalar = neither); {cores} threads; load {}",
        simd::simd_name(),
        load_average()
    );

    if has("tune") {
        for n in [8, 12, 16] {
            for every in [8, 16, 32] {
                for tol in [1e-4, 1e-6] {
                    let s = default_fits(
                        &ds,
                        Model::HTM,
                        1..=300,
                        &|s| {
                            s.stage1.population = n;
                            s.stage1.polish_every = every;
                            s.stage1.tol = Some(tol);
                            s.stage2.polish_every = every;
                            s.stage2.tol = Some(tol);
                        },
                        &htm_optimum,
                    );
                    report(&format!("N {n} polish every {every} tol {tol:e}"), &s);
                }
            }
        }
        return;
    }
    if has("kernels") {
        kernels(&ds);
        return;
    }
    if has("default") {
        default_section(&ds, 3);
        return;
    }
    if has("dh") {
        dh_section(&ds, 3);
        return;
    }
    if has("quality") {
        quality_section(&ds, 21);
        return;
    }
    if has("json") {
        json_section(&ds);
        return;
    }
    if let Some(i) = args.iter().position(|a| a == "paper") {
        // `-- paper G`: the paper's N = 10 000 with only G generations (a
        // quicker A/B comparison of the same hot path).
        let generations = args.get(i + 1).and_then(|g| g.parse().ok());
        paper_stage1(&ds, &problem, cores, generations);
        return;
    }
    if has("paper-both") {
        paper_both(&ds, cores);
        return;
    }

    kernels(&ds);
    default_section(&ds, 1);
    // DE alone, without the closed-form start, for comparison.
    let s = default_fits(
        &ds,
        Model::HTM,
        1..=100,
        &|s| s.start_from_estimate = false,
        &htm_optimum,
    );
    report("same without the closed-form start (DE alone, N 12)", &s);
    dh_section(&ds, 1);
    quality_section(&ds, 11);
    json_section(&ds);
    if has("quick") {
        return;
    }
    for _ in 0..2 {
        paper_stage1(&ds, &problem, cores, None);
    }
    paper_both(&ds, cores);
}

fn paper_stage1(ds: &Dataset, problem: &Problem, cores: usize, generations: Option<usize>) {
    let mut s = de::DeSettings::paper(1);
    if let Some(g) = generations {
        s.generations = g;
    }
    let b = ds.stage1_bounds(Model::HTM.kind, false).unwrap();
    let batch = Batch::new(problem, &Model::HTM).expect("a batch for the paper's data");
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

/// Both stages with the paper's setting, as `calibrate --paper` runs them.
fn paper_both(ds: &Dataset, cores: usize) {
    let mut s = FitSettings::paper(Model::HTM, 1);
    s.bounds = ds.stage1_bounds(Model::HTM.kind, false);
    s.stage2_bounds = ds.stage2_bounds();
    let load = load_average();
    let cpu0 = cpu_seconds();
    let start = Instant::now();
    let c = pool(cores)
        .install(|| {
            calibrate(&ds.problem(), &ds.intrinsics, &s, &mut |_| {
                ControlFlow::Continue(())
            })
        })
        .unwrap();
    let t = start.elapsed();
    let cpu = match (cpu0, cpu_seconds()) {
        (Some(a), Some(b)) => format!("{:.2} s", b - a),
        _ => "unknown".into(),
    };
    println!(
        "calibrate --paper (both stages, N = G = 10000 each, seed 1, {cores} threads, SIMD {}): {:.2} s wall, CPU {cpu}; F1 = {:.5}, F2 = {:.5} (load average before: {load}, after: {})",
        simd::simd_name(),
        t.as_secs_f64(),
        c.stage1.score.total,
        c.final_score().total,
        load_average()
    );
}
