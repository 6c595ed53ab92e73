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
//!   as much as evaluating it): a chunk draws all its random words with one
//!   `fill_bytes` (the same words as drawing them one by one) into a
//!   per-thread scratch buffer, picks every trial's donors without branches
//!   and touches their rows so the random reads overlap, then builds the
//!   trials one SIMD register of components at a time (selects for the bound
//!   rule and the crossover mask) and evaluates the chunk in one call (a SIMD
//!   batch objective sees whole groups, see [`minimize_batch`]). Selection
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

use pulp::{Arch, Simd, WithSimd};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::polish::nelder_mead;

/// Trials per random-number chunk (and per parallel task).
pub const CHUNK: usize = 64;

/// The widest SIMD register in f64 lanes (AVX-512).
const MAX_LANES: usize = 8;

thread_local! {
    /// A thread's chunk scratch (trials, random bytes), taken while a chunk
    /// runs and put back after it.
    static SCRATCH: std::cell::Cell<(Vec<f64>, Vec<u8>)> =
        const { std::cell::Cell::new((Vec::new(), Vec::new())) };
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

/// What every chunk of one generation reads.
struct Generation<'a> {
    key: &'a ChaCha8Rng,
    generation: u64,
    pop: &'a [f64],
    /// Population size.
    n: usize,
    /// The lower and the upper bounds, each contiguous (packed loads).
    lo: &'a [f64],
    hi: &'a [f64],
    f: f64,
    cr16: u32,
    words_per_trial: usize,
}

/// The best (lowest, first on ties, by `total_cmp`) and the worst value of a
/// part of the new population: each chunk reports its own, so finding the
/// generation's best needs no serial pass over the population.
#[derive(Debug, Clone, Copy)]
struct Extremes {
    best: f64,
    at: usize,
    worst: f64,
}

impl Extremes {
    const NONE: Extremes = Extremes {
        best: f64::INFINITY,
        at: usize::MAX,
        worst: f64::NEG_INFINITY,
    };

    #[inline(always)]
    fn see(&mut self, v: f64, i: usize) {
        if v.total_cmp(&self.best).is_lt() || self.at == usize::MAX {
            self.best = v;
            self.at = i;
        }
        self.worst = self.worst.max(v);
    }

    /// Associative and commutative (ties go to the lower index), so the
    /// result does not depend on how rayon groups the chunks.
    fn merge(self, o: Extremes) -> Extremes {
        let take = o.at != usize::MAX
            && (self.at == usize::MAX
                || o.best
                    .total_cmp(&self.best)
                    .then(o.at.cmp(&self.at))
                    .is_lt());
        Extremes {
            best: if take { o.best } else { self.best },
            at: if take { o.at } else { self.at },
            worst: self.worst.max(o.worst),
        }
    }
}

/// A chunk's winning trials of one generation, applied to the population
/// once every chunk is done (synchronous generations): only the rows that
/// change are written, so the other core's cached copies of all the others
/// stay valid, and no second population buffer cycles through the caches.
#[derive(Debug, Clone, Default)]
struct Staged {
    /// Indices within the chunk.
    idx: Vec<usize>,
    /// Their rows, one after another.
    rows: Vec<f64>,
}

/// One chunk as a pulp operation: compiled again inside each target-feature
/// context (AVX-512, AVX2, none), chosen at run time. The arithmetic is
/// lane-wise and IEEE-exact (no fused multiply–add), so every instruction set
/// gives the same bits.
struct Chunk<'a, F> {
    g: &'a Generation<'a>,
    c: usize,
    vals: &'a mut [f64],
    staged: &'a mut Staged,
    f: &'a F,
}

impl<F: Fn(&[f64], &mut [f64])> WithSimd for Chunk<'_, F> {
    type Output = Extremes;
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> Extremes {
        // The models' dimension as a constant: the per-component loops are
        // unrolled into whole registers. Same operations, same bits.
        if self.g.lo.len() == 12 {
            make_chunk::<12, S, F>(simd, self.g, self.c, self.vals, self.staged, self.f)
        } else {
            make_chunk::<0, S, F>(simd, self.g, self.c, self.vals, self.staged, self.f)
        }
    }
}

/// Builds, evaluates and selects chunk `c` of a generation (`D`: the
/// dimension when known at compile time, 0 otherwise); returns its extremes.
#[inline(always)]
fn make_chunk<const D: usize, S: Simd, F: Fn(&[f64], &mut [f64])>(
    simd: S,
    g: &Generation<'_>,
    c: usize,
    vchunk: &mut [f64],
    staged: &mut Staged,
    f: &F,
) -> Extremes {
    let d = if D > 0 { D } else { g.lo.len() };
    let (lo, hi) = (&g.lo[..d], &g.hi[..d]);
    let pop = g.pop;
    let n = g.n;
    let m = vchunk.len();
    // The chunk's trials and random bytes in this thread's scratch buffers:
    // the same memory for every chunk the thread runs, so it stays in L1 and
    // is not zeroed each time (fresh buffers only if the scratch is in use,
    // e.g. by an objective that itself runs DE on this thread).
    let mut scratch = SCRATCH.with(|s| s.take());
    let (tbuf, bbuf) = &mut scratch;
    let words_per_trial = g.words_per_trial;
    let need = 4 * m * words_per_trial;
    if tbuf.len() < m * d {
        tbuf.resize(m * d, 0.0);
    }
    if bbuf.len() < need {
        bbuf.resize(need, 0);
    }
    let tchunk = &mut tbuf[..m * d];
    let bytes = &mut bbuf[..need];
    let mut tvals = [0.0; CHUNK];
    let tv = &mut tvals[..m];
    let mut rng = g.key.clone();
    rng.set_stream(g.generation);
    rng.set_word_pos((c * CHUNK * words_per_trial) as u128);
    // The chunk's words in one call (the same stream, in the same order, as
    // word-by-word draws; far cheaper per word).
    rng.fill_bytes(bytes);
    let word = |w: usize| {
        let b = &bytes[4 * w..4 * w + 4];
        u32::from_le_bytes([b[0], b[1], b[2], b[3]])
    };
    // Pass 1: every trial's donors, touching both cache lines of each donor
    // row so that the chunk's (independent, random) memory reads overlap
    // instead of stalling one trial at a time (the population of the paper's
    // setting is larger than a core's L2).
    let mut donors = [[0usize; 4]; CHUNK];
    for (k, dn) in donors.iter_mut().enumerate().take(vchunk.len()) {
        let i = c * CHUNK + k;
        let w = k * words_per_trial;
        let r1 = skip(below(word(w), n - 1), &[i]);
        let r2 = skip(below(word(w + 1), n - 2), &[i.min(r1), i.max(r1)]);
        let r3 = skip(below(word(w + 2), n - 3), &sort3(i, r1, r2));
        let jrand = below(word(w + 3), d);
        *dn = [r1, r2, r3, jrand];
    }
    // The touches in a loop of their own: a few instructions per trial, so
    // the out-of-order window holds many more outstanding reads than when
    // they sit between the index computations.
    // Integer xors: no long floating-point dependency chain through the
    // touches (the loads are what matters, not their sum).
    let mut touch = [0u64; 4];
    for (k, dn) in donors[..vchunk.len()].iter().enumerate() {
        for &r in &dn[..3] {
            touch[k % 4] ^= pop[r * d].to_bits() ^ pop[r * d + d - 1].to_bits();
        }
    }
    std::hint::black_box(touch);
    // Pass 2: mutation and crossover, one SIMD register of components at a
    // time (the last one partial), branch-free: the bound rule and the
    // crossover choice are selects.
    let lanes = S::F64_LANES;
    let load = |x: &[f64]| {
        if x.len() == lanes {
            S::as_simd_f64s(x).0[0]
        } else {
            simd.partial_load_f64s(x)
        }
    };
    let (fv, half, cr) = (
        simd.splat_f64s(g.f),
        simd.splat_f64s(0.5),
        simd.splat_i64s(i64::from(g.cr16)),
    );
    for (k, trial) in tchunk.chunks_exact_mut(d).enumerate() {
        let i = c * CHUNK + k;
        let [r1, r2, r3, jrand] = donors[k];
        let row = |r: usize| &pop[r * d..r * d + d];
        let (x1, x2, x3, target) = (row(r1), row(r2), row(r3), row(i));
        // Trial k's crossover draws: 16-bit, little-endian after its four
        // index words.
        let draws = &bytes[4 * (k * words_per_trial + 4)..][..2 * d];
        let mut j0 = 0;
        while j0 < d {
            let at = j0..(j0 + lanes).min(d);
            let t = load(&target[at.clone()]);
            let (l, h) = (load(&lo[at.clone()]), load(&hi[at.clone()]));
            let diff = simd.sub_f64s(load(&x2[at.clone()]), load(&x3[at.clone()]));
            let mut v = simd.add_f64s(load(&x1[at.clone()]), simd.mul_f64s(fv, diff));
            let below_lo = simd.less_than_f64s(v, l);
            v = simd.select_f64s(below_lo, simd.mul_f64s(half, simd.add_f64s(l, t)), v);
            let above_hi = simd.greater_than_f64s(v, h);
            v = simd.select_f64s(above_hi, simd.mul_f64s(half, simd.add_f64s(h, t)), v);
            // The draws as signed lanes, −1 at jrand: one compare gives
            // "draw < CR or j = jrand" (also for CR = 0).
            let mut u = [0i64; MAX_LANES];
            for (x, j) in u.iter_mut().zip(at.clone()) {
                let draw = i64::from(u16::from_le_bytes([draws[2 * j], draws[2 * j + 1]]));
                *x = if j == jrand { -1 } else { draw };
            }
            let take = simd.less_than_i64s(S::as_simd_i64s(&u).0[0], cr);
            let out = simd.select_f64s(take, v, t);
            let dst = &mut trial[at];
            if dst.len() == lanes {
                S::as_mut_simd_f64s(dst).0[0] = out;
            } else {
                simd.partial_store_f64s(dst, out);
            }
            j0 += lanes;
        }
    }
    f(tchunk, tv);
    // Selection, in the same task: a winning trial (no worse than its target;
    // a NaN trial loses) is staged, to be written into the population after
    // the generation.
    staged.idx.clear();
    staged.rows.clear();
    let mut ext = Extremes::NONE;
    for (k, (trial, (&t, v))) in tchunk
        .chunks_exact(d)
        .zip(tv.iter().zip(vchunk.iter_mut()))
        .enumerate()
    {
        if t <= *v {
            *v = t;
            staged.idx.push(k);
            staged.rows.extend_from_slice(trial);
        }
        ext.see(*v, c * CHUNK + k);
    }
    SCRATCH.with(|s| s.set(scratch));
    ext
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
    let mut pop = vec![0.0; n * d];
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
    eval_all(&pop, &mut vals);
    let mut evaluations = n as u64;

    let cr16 = (s.cr * 65536.0).round() as u32;
    let words_per_trial = 4 + d.div_ceil(2);
    let arch = Arch::new();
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
        evaluations += polish_best(polish, bounds, &mut pop, &mut vals, best, s.polish_evals);
    }
    let mut stop = StopReason::Generations;
    let mut generation = 0;

    while generation < s.generations {
        generation += 1;
        let g = Generation {
            key: &key,
            generation: generation as u64,
            pop: &pop,
            n,
            lo: &lo,
            hi: &hi,
            f: s.f,
            cr16,
            words_per_trial,
        };
        let run = |c: usize, vals: &mut [f64], staged: &mut Staged| {
            arch.dispatch(Chunk {
                g: &g,
                c,
                vals,
                staged,
                f,
            })
        };
        let ext = if parallel {
            vals.par_chunks_mut(CHUNK)
                .zip(staged.par_iter_mut())
                .enumerate()
                .map(|(c, (v, st))| run(c, v, st))
                .reduce(|| Extremes::NONE, Extremes::merge)
        } else {
            vals.chunks_mut(CHUNK)
                .zip(staged.iter_mut())
                .enumerate()
                .fold(Extremes::NONE, |e, (c, (v, st))| e.merge(run(c, v, st)))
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
            evaluations += polish_best(polish, bounds, &mut pop, &mut vals, best, s.polish_evals);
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
        evaluations += polish_best(polish, bounds, &mut pop, &mut vals, best, budget);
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
