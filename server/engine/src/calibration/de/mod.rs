//! Differential evolution, DE/rand/1/bin (Storn & Price), with a periodic
//! Nelder–Mead polish of the current best. Pure: a seed in, a result out.
//!
//! Choices the paper leaves open, documented here:
//! - **Generations are synchronous**: every trial of generation g is built from
//!   generation g − 1 (as in the paper's and scipy's "deferred" updating), so the
//!   trial population can be evaluated in parallel.
//! - **Determinism whatever the thread count**: the random numbers of trial i in
//!   generation g come from a ChaCha8 stream fixed by (seed, g, i): stream g + 1,
//!   a word offset fixed by i's chunk of [`CHUNK`] trials. Each chunk draws its
//!   numbers sequentially from its own generator; which thread runs a chunk does
//!   not change a single bit. (Drawing all numbers from one generator before the
//!   parallel step would also be deterministic but would make the sequential
//!   random-number generation the bottleneck of the paper's 10⁸-trial setting.)
//!   The initial population comes from stream 0.
//! - **Cheap bookkeeping** (in the paper's setting building a trial once cost
//!   as much as evaluating it): a parallel task runs `RUN` consecutive
//!   chunks. A chunk draws all its random words with one `fill_bytes` (the
//!   same words as drawing them one by one) into a per-thread scratch buffer
//!   and picks every trial's donors without branches, one chunk ahead: while
//!   trial k is built, the donor rows of the trial eight after it (in this
//!   chunk or the next) are prefetched (software prefetch, which does not
//!   wait), so they have arrived from L2 or L3 by the time it is built (the
//!   first chunk of a task touches its rows in a loop of their own so the
//!   reads overlap; prefetching a whole chunk ahead, 24 KB of rows, was
//!   2–3 % slower). The trials are built one SIMD register
//!   of components at a time (selects for the crossover mask; the bound rule
//!   only for a register with a component out of its bounds) and the chunk is
//!   evaluated in one call (a SIMD batch objective sees whole groups, see
//!   [`minimize_batch`]). Selection
//!   happens in the same task and only *stages* the winners; after the
//!   generation each chunk writes its winners' rows into the population. So
//!   no second population buffer cycles through the caches, only rows that
//!   change are written (the other core's cached copies of the rest stay
//!   valid), and each chunk reports its best and worst value: no serial pass
//!   over the population is left.
//! - **SIMD without `unsafe`**: each chunk runs inside pulp's runtime dispatch
//!   (AVX-512, AVX2 or none); only IEEE-exact lane-wise operations are used (no
//!   fused multiply–add), so every instruction set gives the same bits.
//! - **Bound handling**: a mutant component outside its bounds is replaced by
//!   the midpoint between the bound and the target's component (no extra random
//!   numbers, never sticks to the bound).
//! - **Crossover draws** are 16-bit: CR is applied as ⌊CR·65536⌉/65536.
//! - **Selection**: the trial replaces its target when it is no worse.
//! - **Polish**: every `polish_every` generations the best individual is refined
//!   by a local method (Nelder–Mead by default, any [`Polish`] via
//!   [`minimize_with_polish`]; the calibration uses IRLS–LM, see `polish.rs`) and replaced when that improves it; once
//!   more at the end. Polishing only at the end fails on many seeds of the
//!   stage-1 objective (the population settles in a local basin first).
//! - **Stopping**: after `generations`, or earlier when the population's fitness
//!   spread (max − min) is at most `tol` (`None`: always run every generation).

use std::ops::ControlFlow;

use pulp::{Simd, WithSimd};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::polish::nelder_mead;

mod chunks;
use chunks::*;

/// Trials per random-number chunk (and per parallel task).
pub const CHUNK: usize = 64;

/// The widest SIMD register in f64 lanes (AVX-512).
const MAX_LANES: usize = 8;

/// The population's alignment in f64s (one 64-byte cache line).
const ALIGN_F64S: usize = 8;

thread_local! {
    /// A thread's scratch ([`Scratch`]), taken while a run of chunks is
    /// processed and put back after it.
    static SCRATCH: std::cell::Cell<Option<Box<Scratch>>> = const { std::cell::Cell::new(None) };
}

/// Populations at least this large are evaluated in parallel (smaller ones are
/// faster on one thread than the cost of handing work to rayon).
pub const PARALLEL_FROM: usize = 256;

/// DE settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeSettings {
    /// Population size N (at least 4).
    pub population: usize,
    /// Maximum number of generations G.
    pub generations: usize,
    /// Crossover rate CR in [0, 1].
    pub cr: f64,
    /// Differential weight F.
    pub f: f64,
    /// The seed.
    pub seed: u64,
    /// Polish the best every this many generations (0: never during the run).
    pub polish_every: usize,
    /// Evaluations allowed per polish.
    pub polish_evals: usize,
    /// Polish the final best (with twice `polish_evals`, or 40·d² evaluations
    /// when `polish_evals` is 0).
    pub final_polish: bool,
    /// Stop when the population's fitness spread is at most this (None: never).
    pub tol: Option<f64>,
}

impl DeSettings {
    /// The paper's Table 4 setting: N = G = 10 000, CR = 0.9, F = 0.5, plain DE
    /// (no polish, every generation run).
    pub fn paper(seed: u64) -> Self {
        DeSettings {
            population: 10_000,
            generations: 10_000,
            cr: 0.9,
            f: 0.5,
            seed,
            polish_every: 0,
            polish_evals: 0,
            final_polish: false,
            tol: None,
        }
    }
}

/// Progress after a generation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DeProgress {
    /// Generations done.
    pub generation: usize,
    /// Generation limit.
    pub generations: usize,
    /// Objective evaluations so far.
    pub evaluations: u64,
    /// Best value so far.
    pub best: f64,
}

/// Why DE stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Ran every generation.
    Generations,
    /// The population's fitness spread fell below the tolerance.
    Converged,
    /// The progress callback asked to stop.
    Cancelled,
}

/// DE's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeOutcome {
    /// The best parameter vector.
    pub best: Vec<f64>,
    /// Its objective value.
    pub value: f64,
    /// Generations run.
    pub generations: usize,
    /// Objective evaluations (including polish).
    pub evaluations: u64,
    /// Why it stopped.
    pub stop: StopReason,
}

/// Errors in the settings or bounds.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DeError {
    /// N below 4 (DE/rand/1 needs three others).
    #[error("population {0} is too small (DE/rand/1 needs at least 4)")]
    Population(usize),
    /// A bound pair with min ≥ max or a non-finite value.
    #[error("bound {index} is [{lo}, {hi}]: need finite min < max")]
    Bounds {
        /// Parameter index.
        index: usize,
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
    /// CR outside [0, 1] or F not positive.
    #[error("CR must be in [0, 1] and F in (0, 2], got CR {cr}, F {f}")]
    Rates {
        /// Crossover rate.
        cr: f64,
        /// Differential weight.
        f: f64,
    },
}

#[inline(always)]
fn below(word: u32, n: usize) -> usize {
    ((word as u64 * n as u64) >> 32) as usize
}

/// An index in 0..n skipping the sorted `excluded` (k < n − excluded.len()).
/// An index in 0..n skipping the sorted `excluded` (k < n − excluded.len()),
/// without branches (the comparisons are random: a branch would mispredict).
#[inline(always)]
fn skip(mut k: usize, excluded: &[usize]) -> usize {
    for &e in excluded {
        k += (k >= e) as usize;
    }
    k
}

/// The three indices sorted, by a min/max network (no branches).
#[inline(always)]
fn sort3(a: usize, b: usize, c: usize) -> [usize; 3] {
    let (lo, hi) = (a.min(b), a.max(b));
    let (mid, top) = (hi.min(c), hi.max(c));
    [lo.min(mid), lo.max(mid), top]
}

/// Minimises `f` over the box `bounds` with DE/rand/1/bin. Parallel evaluation
/// uses the current rayon pool (install a local pool to choose the threads); the
/// result is bit-identical for any thread count. `progress` is called after
/// every generation and may stop the run with `ControlFlow::Break`.
pub fn minimize<F>(
    f: &F,
    bounds: &[[f64; 2]],
    s: &DeSettings,
    progress: &mut dyn FnMut(&DeProgress) -> ControlFlow<()>,
) -> Result<DeOutcome, DeError>
where
    F: Fn(&[f64]) -> f64 + Sync,
{
    let nm = |x0: &[f64], f0: f64, step: &[f64], max_evals: usize| {
        nelder_mead(f, x0, f0, step, bounds, max_evals)
    };
    minimize_with_polish(f, bounds, s, &[], &nm, progress)
}

/// A local polish: (start, its value, initial steps, evaluation budget) →
/// (point, value, evaluations used). The point must lie inside the bounds.
pub type Polish<'a> = dyn Fn(&[f64], f64, &[f64], usize) -> (Vec<f64>, f64, usize) + 'a;

/// As [`minimize`], with a caller-supplied local polish instead of Nelder–Mead
/// and `initial` individuals (clamped into the bounds) replacing the first
/// random ones of the initial population (for example a closed-form estimate).
/// With polishing on, the best initial individual is polished before the first
/// generation.
pub fn minimize_with_polish<F>(
    f: &F,
    bounds: &[[f64; 2]],
    s: &DeSettings,
    initial: &[Vec<f64>],
    polish: &Polish<'_>,
    progress: &mut dyn FnMut(&DeProgress) -> ControlFlow<()>,
) -> Result<DeOutcome, DeError>
where
    F: Fn(&[f64]) -> f64 + Sync,
{
    let d = bounds.len();
    let batch = |xs: &[f64], out: &mut [f64]| {
        for (v, x) in out.iter_mut().zip(xs.chunks(d)) {
            *v = f(x);
        }
    };
    minimize_batch(&batch, bounds, s, initial, polish, progress)
}

/// As [`minimize_with_polish`], with an objective that evaluates many
/// individuals at once: `f(xs, out)` writes the value of each of the
/// `out.len()` parameter vectors stored row-major in `xs` (for example the SIMD
/// batch of [`super::batch`]). Called on whole chunks of [`CHUNK`] individuals
/// (fewer for the last), so a batch evaluator sees full SIMD groups.
pub fn minimize_batch<F>(
    f: &F,
    bounds: &[[f64; 2]],
    s: &DeSettings,
    initial: &[Vec<f64>],
    polish: &Polish<'_>,
    progress: &mut dyn FnMut(&DeProgress) -> ControlFlow<()>,
) -> Result<DeOutcome, DeError>
where
    F: Fn(&[f64], &mut [f64]) + Sync,
{
    let n = s.population;
    let d = bounds.len();
    if n < 4 {
        return Err(DeError::Population(n));
    }
    for (index, b) in bounds.iter().enumerate() {
        if !(b[0].is_finite() && b[1].is_finite() && b[0] < b[1]) {
            return Err(DeError::Bounds {
                index,
                lo: b[0],
                hi: b[1],
            });
        }
    }
    if !((0.0..=1.0).contains(&s.cr) && s.f > 0.0 && s.f <= 2.0) {
        return Err(DeError::Rates { cr: s.cr, f: s.f });
    }
    let parallel = n >= PARALLEL_FROM;
    let key = ChaCha8Rng::seed_from_u64(s.seed);

    // Initial population, uniform in the box, from stream 0.
    let mut rng = key.clone();
    // The population starts on a cache line (the allocator aligns to 16
    // bytes only: then every AVX-512 load of a row, and about half the AVX2
    // ones, straddled two cache lines; about 4 % of the paper setting's time
    // on one AVX2 core, in paired runs).
    let mut storage = vec![0.0; n * d + ALIGN_F64S - 1];
    let offset = storage
        .as_ptr()
        .align_offset(ALIGN_F64S * 8)
        .min(ALIGN_F64S - 1);
    let pop = &mut storage[offset..offset + n * d];
    for x in pop.chunks_mut(d) {
        for (v, b) in x.iter_mut().zip(bounds) {
            let u = (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
            *v = b[0] + u * (b[1] - b[0]);
        }
    }
    for (x, guess) in pop.chunks_mut(d).zip(initial) {
        for ((v, g), b) in x.iter_mut().zip(guess).zip(bounds) {
            if g.is_finite() {
                *v = g.clamp(b[0], b[1]);
            }
        }
    }
    let mut vals = vec![0.0; n];
    let eval_all = |xs: &[f64], out: &mut [f64]| {
        if parallel {
            out.par_chunks_mut(CHUNK)
                .zip(xs.par_chunks(CHUNK * d))
                .for_each(|(v, x)| f(x, v));
        } else {
            f(xs, out);
        }
    };
    eval_all(pop, &mut vals);
    let mut evaluations = n as u64;

    let cr16 = (s.cr * 65536.0).round() as u32;
    let words_per_trial = 4 + d.div_ceil(2);
    // Under the process-wide cap, as the batch kernels are.
    let arch = super::simd::arch();
    #[cfg(target_arch = "x86_64")]
    let sse = pulp::core_arch::x86::Sse::try_new();
    let lo: Vec<f64> = bounds.iter().map(|b| b[0]).collect();
    let hi: Vec<f64> = bounds.iter().map(|b| b[1]).collect();
    let mut staged = vec![Staged::default(); n.div_ceil(CHUNK)];
    let best_of = |vals: &[f64]| {
        (0..vals.len())
            .min_by(|&a, &b| vals[a].total_cmp(&vals[b]))
            .expect("population is not empty")
    };
    let mut best = best_of(&vals);
    if s.polish_every > 0 {
        evaluations += polish_best(polish, bounds, pop, &mut vals, best, s.polish_evals);
    }
    let mut stop = StopReason::Generations;
    let mut generation = 0;

    while generation < s.generations {
        generation += 1;
        let g = Generation {
            key: &key,
            generation: generation as u64,
            pop,
            n,
            lo: &lo,
            hi: &hi,
            f: s.f,
            cr16,
            words_per_trial,
            #[cfg(target_arch = "x86_64")]
            sse,
        };
        let run = |r: usize, vals: &mut [f64], staged: &mut [Staged]| {
            arch.dispatch(ChunkRun {
                g: &g,
                first: r * RUN,
                vals,
                staged,
                f,
            })
        };
        let ext = if parallel {
            vals.par_chunks_mut(RUN * CHUNK)
                .zip(staged.par_chunks_mut(RUN))
                .enumerate()
                .map(|(r, (v, st))| run(r, v, st))
                .reduce(|| Extremes::NONE, Extremes::merge)
        } else {
            vals.chunks_mut(RUN * CHUNK)
                .zip(staged.chunks_mut(RUN))
                .enumerate()
                .fold(Extremes::NONE, |e, (r, (v, st))| e.merge(run(r, v, st)))
        };
        // The generation's winners into the population (each chunk's own rows).
        let apply = |(rows, st): (&mut [f64], &Staged)| {
            for (&k, row) in st.idx.iter().zip(st.rows.chunks_exact(d)) {
                rows[k * d..(k + 1) * d].copy_from_slice(row);
            }
        };
        if parallel {
            pop.par_chunks_mut(CHUNK * d)
                .zip(staged.par_iter())
                .for_each(apply);
        } else {
            pop.chunks_mut(CHUNK * d).zip(staged.iter()).for_each(apply);
        }
        evaluations += n as u64;
        best = ext.at;
        if s.polish_every > 0 && generation % s.polish_every == 0 {
            evaluations += polish_best(polish, bounds, pop, &mut vals, best, s.polish_evals);
        }
        let info = DeProgress {
            generation,
            generations: s.generations,
            evaluations,
            best: vals[best],
        };
        if progress(&info).is_break() {
            stop = StopReason::Cancelled;
            break;
        }
        if let Some(tol) = s.tol {
            if ext.worst - vals[best] <= tol {
                stop = StopReason::Converged;
                break;
            }
        }
    }
    if s.final_polish && stop != StopReason::Cancelled {
        let budget = if s.polish_evals > 0 {
            2 * s.polish_evals
        } else {
            40 * d * d
        };
        evaluations += polish_best(polish, bounds, pop, &mut vals, best, budget);
    }
    Ok(DeOutcome {
        best: pop[best * d..(best + 1) * d].to_vec(),
        value: vals[best],
        generations: generation,
        evaluations,
        stop,
    })
}

/// Nelder–Mead on individual `best`, with initial steps from the population's
/// spread; replaces it when better. Returns the evaluations used.
fn polish_best(
    polish: &Polish<'_>,
    bounds: &[[f64; 2]],
    pop: &mut [f64],
    vals: &mut [f64],
    best: usize,
    max_evals: usize,
) -> u64 {
    let d = bounds.len();
    let n = vals.len();
    let step: Vec<f64> = (0..d)
        .map(|j| {
            let mean = (0..n).map(|i| pop[i * d + j]).sum::<f64>() / n as f64;
            let var = (0..n).map(|i| (pop[i * d + j] - mean).powi(2)).sum::<f64>() / n as f64;
            var.sqrt().max(1e-9 * (bounds[j][1] - bounds[j][0]))
        })
        .collect();
    let x0 = pop[best * d..(best + 1) * d].to_vec();
    let (x, v, used) = polish(&x0, vals[best], &step, max_evals);
    if v < vals[best] {
        vals[best] = v;
        pop[best * d..(best + 1) * d].copy_from_slice(&x);
    }
    used as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plain(seed: u64, n: usize, g: usize) -> DeSettings {
        DeSettings {
            population: n,
            generations: g,
            cr: 0.9,
            f: 0.5,
            seed,
            polish_every: 0,
            polish_evals: 0,
            final_polish: false,
            tol: Some(1e-14),
        }
    }

    fn run<F: Fn(&[f64]) -> f64 + Sync>(f: &F, b: &[[f64; 2]], s: &DeSettings) -> DeOutcome {
        minimize(f, b, s, &mut |_| ControlFlow::Continue(())).unwrap()
    }

    #[test]
    fn sphere() {
        let f = |x: &[f64]| x.iter().map(|v| (v - 0.3) * (v - 0.3)).sum::<f64>();
        let out = run(&f, &[[-5.0, 5.0]; 6], &plain(1, 40, 2000));
        assert!(out.value < 1e-12, "{out:?}");
        assert!(out.best.iter().all(|v| (v - 0.3).abs() < 1e-5));
    }

    #[test]
    fn rosenbrock() {
        let f = |x: &[f64]| {
            (0..x.len() - 1)
                .map(|i| 100.0 * (x[i + 1] - x[i] * x[i]).powi(2) + (1.0 - x[i]).powi(2))
                .sum::<f64>()
        };
        let mut s = plain(7, 40, 4000);
        s.polish_every = 50;
        s.polish_evals = 400;
        s.final_polish = true;
        let out = run(&f, &[[-2.0, 2.0]; 4], &s);
        assert!(out.value < 1e-8, "{out:?}");
        assert!(out.best.iter().all(|v| (v - 1.0).abs() < 1e-3), "{out:?}");
    }

    #[test]
    fn rastrigin() {
        let f = |x: &[f64]| {
            10.0 * x.len() as f64
                + x.iter()
                    .map(|v| v * v - 10.0 * (2.0 * std::f64::consts::PI * v).cos())
                    .sum::<f64>()
        };
        // A multimodal function: the global minimum 0 at the origin among ~10⁵
        // local minima; DE/rand/1/bin with CR 0.9 gets there on every seed tried.
        for seed in 1..=3 {
            let mut s = plain(seed, 60, 3000);
            s.cr = 0.2;
            let out = run(&f, &[[-5.12, 5.12]; 5], &s);
            assert!(out.value < 1e-8, "seed {seed}: {out:?}");
        }
    }

    #[test]
    fn same_seed_is_bit_identical_on_one_and_two_threads() {
        let f = |x: &[f64]| {
            x.iter()
                .enumerate()
                .map(|(i, v)| (i as f64 + 1.0) * v * v)
                .sum::<f64>()
        };
        let s = plain(42, 300, 40); // ≥ PARALLEL_FROM: evaluated in parallel
        let on = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| run(&f, &[[-3.0, 3.0]; 5], &s))
        };
        let (a, b) = (on(1), on(2));
        assert_eq!(a.value.to_bits(), b.value.to_bits());
        let bits = |o: &DeOutcome| o.best.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b));
        let c = on(2);
        assert_eq!(bits(&a), bits(&c));
        let mut other = s.clone();
        other.seed = 43;
        let d = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap()
            .install(|| run(&f, &[[-3.0, 3.0]; 5], &other));
        assert_ne!(bits(&a), bits(&d), "another seed gives another run");
    }

    /// The trials are built on the widest instruction set there is, under the
    /// process-wide cap (`simd::limit_simd`): AVX-512, AVX2 and the scalar
    /// path build the same trials, so a run is the same to the bit. Twelve
    /// parameters (the paper's models, compiled for that dimension: one and a
    /// half AVX-512 registers, three AVX2 ones), five (any dimension: part of
    /// an AVX-512 register, two overlapping AVX2 ones) and two (part of a
    /// register on both); narrow bounds, so the bound rule runs too.
    #[test]
    fn every_simd_path_builds_the_same_trials() {
        use super::super::simd::{CAP_MOVED, SimdLimit, limit_simd, simd_name};
        let f = |x: &[f64]| {
            x.iter()
                .enumerate()
                .map(|(i, v)| (i as f64 + 1.0) * (v - 0.7) * (v - 0.7))
                .sum::<f64>()
        };
        let _cap = CAP_MOVED.lock().unwrap_or_else(|e| e.into_inner());
        for d in [12, 5, 2] {
            let bounds = vec![[-1.0, 1.0]; d];
            let mut runs = Vec::new();
            for limit in [SimdLimit::Widest, SimdLimit::Avx2, SimdLimit::Scalar] {
                limit_simd(limit);
                let out = run(&f, &bounds, &plain(5, 300, 60));
                runs.push((simd_name(), out));
            }
            limit_simd(SimdLimit::Widest);
            let bits = |o: &DeOutcome| {
                let mut b: Vec<u64> = o.best.iter().map(|v| v.to_bits()).collect();
                b.push(o.value.to_bits());
                b.push(o.evaluations);
                b
            };
            let (first, want) = (&runs[0].0, bits(&runs[0].1));
            for (name, out) in &runs[1..] {
                assert_eq!(bits(out), want, "{d} parameters: {name} against {first}");
            }
            assert_eq!(runs[2].0, "Scalar");
        }
    }

    #[test]
    fn bad_settings_are_errors() {
        let f = |x: &[f64]| x[0];
        let e = minimize(&f, &[[1.0, 1.0]], &plain(1, 10, 1), &mut |_| {
            ControlFlow::Continue(())
        });
        assert!(matches!(e, Err(DeError::Bounds { index: 0, .. })));
        let e = minimize(&f, &[[0.0, 1.0]], &plain(1, 3, 1), &mut |_| {
            ControlFlow::Continue(())
        });
        assert_eq!(e, Err(DeError::Population(3)));
    }

    #[test]
    fn progress_can_cancel() {
        let f = |x: &[f64]| x[0] * x[0];
        let mut calls = 0;
        let out = minimize(&f, &[[-1.0, 1.0]; 2], &plain(1, 10, 100), &mut |p| {
            calls += 1;
            if p.generation == 3 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        })
        .unwrap();
        assert_eq!(
            (out.stop, out.generations, calls),
            (StopReason::Cancelled, 3, 3)
        );
    }
}
