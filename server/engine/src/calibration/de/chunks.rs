//! One generation of [`super::minimize_batch`], chunk by chunk: the trials'
//! donors drawn one chunk ahead and prefetched a few trials ahead, the
//! trials built one SIMD register at a time, evaluated in one call and the
//! winners staged (the parent's "cheap bookkeeping"). A part of `de` kept
//! apart for length: it uses the parent's private items.

use super::*;

/// What every chunk of one generation reads.
pub(super) struct Generation<'a> {
    pub(super) key: &'a ChaCha8Rng,
    pub(super) generation: u64,
    pub(super) pop: &'a [f64],
    /// Population size.
    pub(super) n: usize,
    /// The lower and the upper bounds, each contiguous (packed loads).
    pub(super) lo: &'a [f64],
    pub(super) hi: &'a [f64],
    pub(super) f: f64,
    pub(super) cr16: u32,
    pub(super) words_per_trial: usize,
    /// The prefetch instruction's token (SSE, on every x86-64 CPU).
    #[cfg(target_arch = "x86_64")]
    pub(super) sse: Option<pulp::core_arch::x86::Sse>,
}

/// The best (lowest, first on ties, by `total_cmp`) and the worst value of a
/// part of the new population: each chunk reports its own, so finding the
/// generation's best needs no serial pass over the population.
#[derive(Debug, Clone, Copy)]
pub(super) struct Extremes {
    pub(super) best: f64,
    pub(super) at: usize,
    pub(super) worst: f64,
}

impl Extremes {
    pub(super) const NONE: Extremes = Extremes {
        best: f64::INFINITY,
        at: usize::MAX,
        worst: f64::NEG_INFINITY,
    };

    #[inline(always)]
    pub(super) fn see(&mut self, v: f64, i: usize) {
        if v.total_cmp(&self.best).is_lt() || self.at == usize::MAX {
            self.best = v;
            self.at = i;
        }
        self.worst = self.worst.max(v);
    }

    /// Associative and commutative (ties go to the lower index), so the
    /// result does not depend on how rayon groups the chunks.
    pub(super) fn merge(self, o: Extremes) -> Extremes {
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
pub(super) struct Staged {
    /// Indices within the chunk.
    pub(super) idx: Vec<usize>,
    /// Their rows, one after another.
    pub(super) rows: Vec<f64>,
}

/// A chunk's random words and donors, drawn before the chunk is built: the
/// next chunk's are drawn while this one is built, so that its donor rows
/// can be prefetched and arrive while this one is evaluated.
#[derive(Debug, Clone)]
pub(super) struct Draws {
    /// The chunk's random words, little-endian bytes.
    pub(super) bytes: Vec<u8>,
    /// Per trial: the three donors and the index j_rand.
    pub(super) donors: [[usize; 4]; CHUNK],
}

impl Default for Draws {
    fn default() -> Self {
        Draws {
            bytes: Vec::new(),
            donors: [[0; 4]; CHUNK],
        }
    }
}

/// A thread's scratch: the trials of the chunk being built and two chunks'
/// draws, used in turn (chunk k's are `draws[k % 2]`: taking turns, not
/// swapping, since a chunk's donors are 2 KB held inline). Taken while a run
/// of chunks is processed and put back after it, boxed so that taking it
/// moves a pointer.
#[derive(Debug, Clone, Default)]
pub(super) struct Scratch {
    pub(super) trials: Vec<f64>,
    pub(super) draws: [Draws; 2],
}

/// Chunks per parallel task: a task runs consecutive chunks so that each
/// chunk's donor rows can be prefetched while the one before it is built
/// and evaluated (the population of the paper's setting is larger than a
/// core's L2, so donor rows come from L3).
pub(super) const RUN: usize = 8;

/// How many trials ahead the donor rows are prefetched: far enough for a
/// row to arrive from L3, near enough that the prefetched rows are likely
/// still in L1 (a whole chunk ahead, 24 KB of rows, was 2–3 % slower on one
/// AVX2 core).
pub(super) const PREFETCH_AHEAD: usize = 8;

/// A run of consecutive chunks as a pulp operation: compiled again inside
/// each target-feature context (AVX-512, AVX2, none), chosen at run time. The
/// arithmetic is lane-wise and IEEE-exact (no fused multiply–add), so every
/// instruction set gives the same bits.
pub(super) struct ChunkRun<'a, F> {
    pub(super) g: &'a Generation<'a>,
    /// Index of the run's first chunk.
    pub(super) first: usize,
    pub(super) vals: &'a mut [f64],
    pub(super) staged: &'a mut [Staged],
    pub(super) f: &'a F,
}

impl<F: Fn(&[f64], &mut [f64])> WithSimd for ChunkRun<'_, F> {
    type Output = Extremes;
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> Extremes {
        // The models' dimension as a constant: the per-component loops are
        // unrolled into whole registers. Same operations, same bits.
        // 12: the paper's models; 10: stage 2; 13: the depth-scale model.
        match self.g.lo.len() {
            12 => run_chunks::<12, S, F>(simd, self),
            10 => run_chunks::<10, S, F>(simd, self),
            13 => run_chunks::<13, S, F>(simd, self),
            _ => run_chunks::<0, S, F>(simd, self),
        }
    }
}

/// Draws chunk `c`'s random words and picks its trials' donors (`m` trials).
#[inline(always)]
pub(super) fn draw(g: &Generation<'_>, c: usize, m: usize, d: usize, out: &mut Draws) {
    let words_per_trial = g.words_per_trial;
    let need = 4 * m * words_per_trial;
    if out.bytes.len() < need {
        out.bytes.resize(need, 0);
    }
    let bytes = &mut out.bytes[..need];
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
    let n = g.n;
    for (k, dn) in out.donors.iter_mut().enumerate().take(m) {
        let i = c * CHUNK + k;
        let w = k * words_per_trial;
        let r1 = skip(below(word(w), n - 1), &[i]);
        let r2 = skip(below(word(w + 1), n - 2), &[i.min(r1), i.max(r1)]);
        let r3 = skip(below(word(w + 2), n - 3), &sort3(i, r1, r2));
        let jrand = below(word(w + 3), d);
        *dn = [r1, r2, r3, jrand];
    }
}

/// Both cache lines of each donor row of `draws`, without waiting for them
/// (a software prefetch where the CPU has one; the loads of the first chunk
/// of a run are touched instead, see [`touch`]).
#[inline(always)]
pub(super) fn prefetch(g: &Generation<'_>, donors: &[usize; 4], d: usize) {
    #[cfg(target_arch = "x86_64")]
    if let Some(sse) = g.sse {
        for &r in &donors[..3] {
            let row = &g.pop[r * d..r * d + d];
            sse._mm_prefetch::<{ core::arch::x86_64::_MM_HINT_T0 }>(row.as_ptr().cast());
            sse._mm_prefetch::<{ core::arch::x86_64::_MM_HINT_T0 }>(row[d - 1..].as_ptr().cast());
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (g, donors, d);
}

/// Loads both cache lines of every donor row of a chunk in a loop of their
/// own: a few instructions per trial, so the out-of-order window holds many
/// outstanding reads at once (for a chunk whose rows were not prefetched).
/// Integer xors: no long floating-point dependency chain through the
/// touches (the loads are what matters, not their sum).
#[inline(always)]
pub(super) fn touch(pop: &[f64], donors: &[[usize; 4]], d: usize) {
    let mut t = [0u64; 4];
    for (k, dn) in donors.iter().enumerate() {
        for &r in &dn[..3] {
            t[k % 4] ^= pop[r * d].to_bits() ^ pop[r * d + d - 1].to_bits();
        }
    }
    std::hint::black_box(t);
}

/// Builds, evaluates and selects a run of chunks (`D`: the dimension when
/// known at compile time, 0 otherwise); returns their extremes.
#[inline(always)]
pub(super) fn run_chunks<const D: usize, S: Simd, F: Fn(&[f64], &mut [f64])>(
    simd: S,
    run: ChunkRun<'_, F>,
) -> Extremes {
    let g = run.g;
    let d = if D > 0 { D } else { g.lo.len() };
    // This thread's scratch: the same memory for every chunk the thread runs,
    // so it stays in L1 and is not zeroed each time (fresh buffers only if
    // the scratch is in use, e.g. by an objective that itself runs DE on
    // this thread).
    let mut scratch = SCRATCH.with(|s| s.take()).unwrap_or_default();
    if scratch.trials.len() < CHUNK * d {
        scratch.trials.resize(CHUNK * d, 0.0);
    }
    // Chunk k of the run: its index in the generation and its trials.
    let len = run.vals.len();
    let count = len.div_ceil(CHUNK);
    let chunk = |k: usize| (run.first + k, CHUNK.min(len - k * CHUNK));
    let (c0, m0) = chunk(0);
    draw(g, c0, m0, d, &mut scratch.draws[0]);
    touch(g.pop, &scratch.draws[0].donors[..m0], d);
    let mut ext = Extremes::NONE;
    for (k, (vchunk, staged)) in run
        .vals
        .chunks_mut(CHUNK)
        .zip(run.staged.iter_mut())
        .enumerate()
    {
        let (c, m) = chunk(k);
        let Scratch {
            trials,
            draws: [even, odd],
        } = &mut *scratch;
        let (current, next) = if k % 2 == 0 {
            (&*even, odd)
        } else {
            (&*odd, even)
        };
        let ahead = (k + 1 < count).then(|| chunk(k + 1));
        if let Some((c1, m1)) = ahead {
            draw(g, c1, m1, d, next);
        }
        let tchunk = &mut trials[..m * d];
        build::<D, S>(
            simd,
            g,
            c,
            d,
            current,
            ahead.map(|(_, m1)| (&*next, m1)),
            tchunk,
        );
        let mut tvals = [0.0; CHUNK];
        let tv = &mut tvals[..m];
        (run.f)(tchunk, tv);
        // Selection, in the same task: a winning trial (no worse than its
        // target; a NaN trial loses) is staged, to be written into the
        // population after the generation.
        staged.idx.clear();
        staged.rows.clear();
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
    }
    SCRATCH.with(|s| s.set(Some(scratch)));
    ext
}

/// Mutation and crossover of chunk `c`'s trials into `tchunk`, one SIMD
/// register of components at a time (the last one partial with AVX-512,
/// overlapping the one before with AVX2), branch-free but
/// for the bound rule (skipped for a register with every component inside
/// its bounds, by far the common case once the population has gathered).
/// While trial k is built, the donor rows of trial k + [`PREFETCH_AHEAD`]
/// are prefetched (of the next chunk, past this chunk's end).
#[inline(always)]
pub(super) fn build<const D: usize, S: Simd>(
    simd: S,
    g: &Generation<'_>,
    c: usize,
    d: usize,
    draws: &Draws,
    next: Option<(&Draws, usize)>,
    tchunk: &mut [f64],
) {
    let (lo, hi) = (&g.lo[..d], &g.hi[..d]);
    let pop = g.pop;
    let words_per_trial = g.words_per_trial;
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
    let m = tchunk.len() / d;
    for (k, trial) in tchunk.chunks_exact_mut(d).enumerate() {
        let ahead = k + PREFETCH_AHEAD;
        if ahead < m {
            prefetch(g, &draws.donors[ahead], d);
        } else if let Some((nd, m1)) = next {
            if ahead - m < m1 {
                prefetch(g, &nd.donors[ahead - m], d);
            }
        }
        let i = c * CHUNK + k;
        let [r1, r2, r3, jrand] = draws.donors[k];
        let row = |r: usize| &pop[r * d..r * d + d];
        let (x1, x2, x3, target) = (row(r1), row(r2), row(r3), row(i));
        // Trial k's crossover draws: 16-bit, little-endian after its four
        // index words.
        let draws = &draws.bytes[4 * (k * words_per_trial + 4)..][..2 * d];
        let mut j0 = 0;
        while j0 < d {
            // Without AVX-512's mask registers, the last register ends at
            // component d: where d is not a multiple of the lanes it overlaps
            // the one before (whose components it computes again, to the same
            // bits) instead of loading and storing part of a register, which
            // AVX2 does with slow masked moves (AVX-512 masks them cheaply,
            // and overlapping there was no faster).
            let start = if lanes < MAX_LANES && j0 + lanes > d && d >= lanes {
                d - lanes
            } else {
                j0
            };
            let at = start..(start + lanes).min(d);
            let t = load(&target[at.clone()]);
            let diff = simd.sub_f64s(load(&x2[at.clone()]), load(&x3[at.clone()]));
            let mut v = simd.add_f64s(load(&x1[at.clone()]), simd.mul_f64s(fv, diff));
            let (l, h) = (load(&lo[at.clone()]), load(&hi[at.clone()]));
            let below_lo = simd.less_than_f64s(v, l);
            let above_hi = simd.greater_than_f64s(v, h);
            if simd.first_true_m64s(simd.or_m64s(below_lo, above_hi)) < lanes {
                v = simd.select_f64s(below_lo, simd.mul_f64s(half, simd.add_f64s(l, t)), v);
                v = simd.select_f64s(above_hi, simd.mul_f64s(half, simd.add_f64s(h, t)), v);
            }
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
}
