//! Batch evaluation of the six-DoF stage-1 fitness F¹, several candidate cells
//! at once: the optimiser's hot path for the paper's 10⁸-evaluation setting.
//!
//! Structure of arrays over individuals: the parameter vectors of one SIMD
//! register's worth of individuals (8 with AVX-512, 4 with AVX2) are
//! transposed into one register per parameter and every step of
//! [`Problem::score`]'s arithmetic runs lane-wise, including the 18 square
//! roots per individual. The instruction set is chosen at run time through
//! pulp's safe dispatch (`unsafe_code` stays forbidden here; the
//! target-feature calls live in pulp), and results do not depend on it: only
//! IEEE-exact lane-wise operations are used, never a fused multiply–add, so
//! [`Batch::eval`] matches the scalar-path [`Batch::eval_portable`] bit for
//! bit (tested). Sines and cosines come from a branch-free reduction to ±90°
//! and Taylor polynomials of degree 19/20 (truncation error below 3·10⁻¹⁶ on
//! ±π/2), so a batch value agrees with the scalar [`Problem::score`] to a few
//! ulps, far inside the acceptance tolerances (10⁻³); the final scores of a
//! fit are still computed by the scalar path. Models the batch does not cover
//! (DH, any later kind) return `None` from [`Batch::new`] and the caller uses
//! the scalar objective.

use pulp::{Arch, Simd, WithSimd};

use super::model::{Capture, Model, ModelKind, Problem};

/// The most individuals evaluated together (one AVX-512 register of f64).
pub const MAX_LANES: usize = 8;

/// One SIMD register of f64 lanes for the instruction set `S` (pulp: 8 lanes
/// with AVX-512, 4 with AVX2, 1 on the baseline), with the arithmetic
/// operators. Only IEEE-exact lane-wise operations (+, −, ×, ÷, √, |·|): no
/// fused multiply–add, so every instruction set gives the same bits.
#[derive(Clone, Copy)]
struct W<S: Simd>(S, S::f64s);

impl<S: Simd> W<S> {
    #[inline(always)]
    fn splat(s: S, x: f64) -> W<S> {
        W(s, s.splat_f64s(x))
    }

    #[inline(always)]
    fn sqrt(self) -> W<S> {
        W(self.0, self.0.sqrt_f64s(self.1))
    }

    #[inline(always)]
    fn abs(self) -> W<S> {
        W(self.0, self.0.abs_f64s(self.1))
    }

    /// Rounded to the nearest integer (ties to even), for |x| < 2⁵¹: the
    /// 1.5·2⁵² add/subtract trick (the same on every instruction set).
    #[inline(always)]
    fn round(self) -> W<S> {
        const MAGIC: f64 = 6_755_399_441_055_744.0;
        (self + MAGIC) - MAGIC
    }

    /// The first `S::F64_LANES` values of `a`.
    #[inline(always)]
    fn load(s: S, a: &[f64; MAX_LANES]) -> W<S> {
        W(s, S::as_simd_f64s(a).0[0])
    }

    /// The lanes, into the first `S::F64_LANES` values of `a`.
    #[inline(always)]
    fn store(self, a: &mut [f64; MAX_LANES]) {
        S::as_mut_simd_f64s(a).0[0] = self.1;
    }
}

macro_rules! ops {
    ($($tr:ident $f:ident $op:ident),*) => {$(
        impl<S: Simd> std::ops::$tr for W<S> {
            type Output = W<S>;
            #[inline(always)]
            fn $f(self, o: W<S>) -> W<S> {
                W(self.0, self.0.$op(self.1, o.1))
            }
        }
        impl<S: Simd> std::ops::$tr<f64> for W<S> {
            type Output = W<S>;
            #[inline(always)]
            fn $f(self, o: f64) -> W<S> {
                W(self.0, self.0.$op(self.1, self.0.splat_f64s(o)))
            }
        }
    )*};
}
ops!(Add add add_f64s, Sub sub sub_f64s, Mul mul mul_f64s, Div div div_f64s);

impl<S: Simd> std::ops::Neg for W<S> {
    type Output = W<S>;
    #[inline(always)]
    fn neg(self) -> W<S> {
        W(self.0, self.0.neg_f64s(self.1))
    }
}

/// Lane-wise (sin, cos) of angles in degrees, branch-free: reduce to
/// y ∈ [−90°, 90°] with deg = y + 180·k, then sin/cos of y by Taylor
/// polynomials, negated for odd k. Accurate to a few ulps for |deg| < 10⁹.
#[inline(always)]
fn sincos_deg_w<S: Simd>(deg: W<S>) -> (W<S>, W<S>) {
    let s0 = deg.0;
    let k = (deg * (1.0 / 180.0)).round();
    let y = (deg - k * 180.0) * (std::f64::consts::PI / 180.0);
    // (−1)^k: k − 2·round(k/2) is ±1 for odd k and 0 for even k.
    let sign = W::splat(s0, 1.0) - (k - (k * 0.5).round() * 2.0).abs() * 2.0;
    let y2 = y * y;
    // Horner forms; coefficients (−1)^i / (2i+1)! and (−1)^i / (2i)!.
    const S: [f64; 10] = [
        1.0,
        -1.0 / 6.0,
        1.0 / 120.0,
        -1.0 / 5040.0,
        1.0 / 362_880.0,
        -1.0 / 39_916_800.0,
        1.0 / 6_227_020_800.0,
        -1.0 / 1_307_674_368_000.0,
        1.0 / 355_687_428_096_000.0,
        -1.0 / 121_645_100_408_832_000.0,
    ];
    const C: [f64; 11] = [
        1.0,
        -0.5,
        1.0 / 24.0,
        -1.0 / 720.0,
        1.0 / 40_320.0,
        -1.0 / 3_628_800.0,
        1.0 / 479_001_600.0,
        -1.0 / 87_178_291_200.0,
        1.0 / 20_922_789_888_000.0,
        -1.0 / 6_402_373_705_728_000.0,
        1.0 / 2_432_902_008_176_640_000.0,
    ];
    let mut s = W::splat(s0, S[9]);
    for &c in S[..9].iter().rev() {
        s = s * y2 + c;
    }
    let mut c = W::splat(s0, C[10]);
    for &k in C[..10].iter().rev() {
        c = c * y2 + k;
    }
    (s * y * sign, c * sign)
}

/// (sin, cos) of [`MAX_LANES`] angles in degrees by the batch kernel's
/// lane-wise method, with the widest SIMD this CPU has.
pub fn sincos_deg_lanes(deg: [f64; MAX_LANES]) -> ([f64; MAX_LANES], [f64; MAX_LANES]) {
    struct Op([f64; MAX_LANES]);
    impl WithSimd for Op {
        type Output = ([f64; MAX_LANES], [f64; MAX_LANES]);
        #[inline(always)]
        fn with_simd<S: Simd>(self, simd: S) -> Self::Output {
            let (mut so, mut co) = ([0.0; MAX_LANES], [0.0; MAX_LANES]);
            for (i, chunk) in self.0.chunks_exact(S::F64_LANES).enumerate() {
                let mut a = [0.0; MAX_LANES];
                a[..S::F64_LANES].copy_from_slice(chunk);
                let (s, c) = sincos_deg_w(W::load(simd, &a));
                let (mut sa, mut ca) = ([0.0; MAX_LANES], [0.0; MAX_LANES]);
                s.store(&mut sa);
                c.store(&mut ca);
                let at = i * S::F64_LANES..(i + 1) * S::F64_LANES;
                so[at.clone()].copy_from_slice(&sa[..S::F64_LANES]);
                co[at].copy_from_slice(&ca[..S::F64_LANES]);
            }
            (so, co)
        }
    }
    Arch::new().dispatch(Op(deg))
}

/// One landmark's constants, as in [`super::model::Observation`] (scalars:
/// broadcast into the lanes where used, a free memory operand on AVX-512).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Landmark {
    t: [f64; 3],
    page: [f64; 2],
    delta: [f64; 2],
    hand: [f64; 2],
    rot: [[f64; 2]; 2],
}

/// A problem prepared for batch evaluation of F¹.
#[derive(Debug, Clone)]
pub struct Batch {
    capture: Capture,
    landmarks: Vec<Landmark>,
    /// The instruction set found at construction (pulp's runtime detection).
    arch: Arch,
}

impl PartialEq for Batch {
    fn eq(&self, o: &Batch) -> bool {
        self.capture == o.capture && self.landmarks == o.landmarks
    }
}

/// Number of six-DoF parameters.
const DIM: usize = 12;

/// [`Batch::eval`] as a pulp operation, compiled again inside each
/// target-feature context.
struct Eval<'a> {
    batch: &'a Batch,
    xs: &'a [f64],
    out: &'a mut [f64],
}

impl WithSimd for Eval<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        self.batch.eval_simd(simd, self.xs, self.out);
    }
}

impl Batch {
    /// The batch form of `problem` for `model`, or `None` when the batch path
    /// does not cover the model (only the six-DoF model is covered).
    pub fn new(problem: &Problem, model: &Model) -> Option<Batch> {
        if model.kind != ModelKind::Htm || problem.is_empty() {
            return None;
        }
        Some(Batch {
            capture: problem.capture,
            landmarks: problem
                .observations
                .iter()
                .map(|o| Landmark {
                    t: o.camera_point,
                    page: o.page_mm,
                    delta: o.delta_mm,
                    hand: o.hand_xy,
                    rot: o.hand_rotation,
                })
                .collect(),
            arch: Arch::new(),
        })
    }

    /// The instruction set [`Batch::eval`] uses on this CPU, as pulp names
    /// it: `V4` (AVX-512), `V3` (AVX2 and FMA, though FMA is never used) or
    /// `Scalar`.
    pub fn simd(&self) -> String {
        let name = format!("{:?}", self.arch);
        name.split('(').next().unwrap_or_default().to_owned()
    }

    /// Number of parameters per individual.
    pub fn dim(&self) -> usize {
        DIM
    }

    /// F¹ of every individual in `xs` (row-major, `dim()` values each) into
    /// `out` (one value each; `out.len()` individuals are read), with the
    /// widest SIMD this CPU has (AVX-512, AVX2 or none, chosen at run time by
    /// pulp). Bit-identical to [`Batch::eval_portable`].
    pub fn eval(&self, xs: &[f64], out: &mut [f64]) {
        self.arch.dispatch(Eval {
            batch: self,
            xs,
            out,
        });
    }

    /// As [`Batch::eval`] without SIMD (pulp's scalar path, one individual at
    /// a time, baseline instructions only): the reference the dispatched
    /// kernel must match bit for bit.
    pub fn eval_portable(&self, xs: &[f64], out: &mut [f64]) {
        self.eval_simd(pulp::Scalar, xs, out);
    }

    #[inline(always)]
    fn eval_simd<S: Simd>(&self, simd: S, xs: &[f64], out: &mut [f64]) {
        assert!(
            xs.len() >= out.len() * DIM,
            "batch: {} values for {} individuals",
            xs.len(),
            out.len()
        );
        let lanes = S::F64_LANES;
        let mut groups = out.chunks_exact_mut(lanes);
        let mut base = 0;
        for o in &mut groups {
            let rows = &xs[base * DIM..(base + lanes) * DIM];
            let p = gather(simd, |l, j| rows[l * DIM + j]);
            let mut v = [0.0; MAX_LANES];
            self.lanes(simd, &p).store(&mut v);
            o.copy_from_slice(&v[..lanes]);
            base += lanes;
        }
        let rest = groups.into_remainder();
        if !rest.is_empty() {
            // Pad the last group with copies of its last individual.
            let last = rest.len() - 1;
            let p = gather(simd, |l, j| xs[(base + l.min(last)) * DIM + j]);
            let mut v = [0.0; MAX_LANES];
            self.lanes(simd, &p).store(&mut v);
            rest.copy_from_slice(&v[..rest.len()]);
        }
    }

    /// F¹ of `S::F64_LANES` individuals given parameter-major.
    #[inline(always)]
    fn lanes<S: Simd>(&self, simd: S, p: &[W<S>; DIM]) -> W<S> {
        let sp = |x: f64| W::splat(simd, x);
        let [xc, yc, ac, bc, gc, xp, yp, at, bt, gt, xt, yt] = *p;
        // Camera rotation Rz(gc)·Ry(bc + 180)·Rx(ac + 180), tablet rotation
        // Rz(gt)·Ry(bt)·Rx(at + 180): the + 180 negates sine and cosine.
        let (sz, cz) = sincos_deg_w(gc);
        let (sy, cy) = sincos_deg_w(bc);
        let (sx, cx) = sincos_deg_w(ac);
        let rc = rzyx((sz, cz), (-sy, -cy), (-sx, -cx));
        let (sz, cz) = sincos_deg_w(gt);
        let (sy, cy) = sincos_deg_w(bt);
        let (sx, cx) = sincos_deg_w(at);
        let (sx, cx) = (-sx, -cx);
        let t00 = cz * cy;
        let t01 = cz * sy * sx - sz * cx;
        let t10 = sz * cy;
        let t11 = sz * sy * sx + cz * cx;
        let h = &self.capture.rotation;
        let mut cam = [[sp(0.0); 3]; 2];
        for (i, row) in cam.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = rc[0][j] * h[i][0] + rc[1][j] * h[i][1] + rc[2][j] * h[i][2];
            }
        }
        let co0 = xc * h[0][0] + yc * h[0][1] + self.capture.xy[0];
        let co1 = xc * h[1][0] + yc * h[1][1] + self.capture.xy[1];
        let (mut f1, mut f2) = (sp(0.0), sp(0.0));
        for m in &self.landmarks {
            let t = [sp(m.t[0]), sp(m.t[1]), sp(m.t[2])];
            let page = [sp(m.page[0]), sp(m.page[1])];
            let delta = [sp(m.delta[0]), sp(m.delta[1])];
            let hand = [sp(m.hand[0]), sp(m.hand[1])];
            let rot = [
                [sp(m.rot[0][0]), sp(m.rot[0][1])],
                [sp(m.rot[1][0]), sp(m.rot[1][1])],
            ];
            let bi0 = cam[0][0] * t[0] + cam[0][1] * t[1] + cam[0][2] * t[2] + co0;
            let bi1 = cam[1][0] * t[0] + cam[1][1] * t[1] + cam[1][2] * t[2] + co1;
            let bt0 = t00 * page[0] + t01 * page[1] + xt;
            let bt1 = t10 * page[0] + t11 * page[1] + yt;
            let r0 = hand[0] - (t00 * delta[0] + t01 * delta[1]);
            let r1 = hand[1] - (t10 * delta[0] + t11 * delta[1]);
            let pen0 = xp * rot[0][0] + yp * rot[0][1];
            let pen1 = xp * rot[1][0] + yp * rot[1][1];
            let (d0, d1) = (bi0 - bt0, bi1 - bt1);
            f1 = f1 + (d0 * d0 + d1 * d1).sqrt();
            let (e0, e1) = (bi0 - pen0 - r0, bi1 - pen1 - r1);
            f2 = f2 + (e0 * e0 + e1 * e1).sqrt();
        }
        let n = self.landmarks.len() as f64;
        (f1 + f2) / n
    }
}

/// Parameter-major registers of `S::F64_LANES` individuals (`at(l, j)`:
/// parameter j of individual l).
#[inline(always)]
fn gather<S: Simd>(simd: S, at: impl Fn(usize, usize) -> f64) -> [W<S>; DIM] {
    let mut p = [W::splat(simd, 0.0); DIM];
    for (j, v) in p.iter_mut().enumerate() {
        let mut a = [0.0; MAX_LANES];
        for (l, x) in a.iter_mut().enumerate().take(S::F64_LANES) {
            *x = at(l, j);
        }
        *v = W::load(simd, &a);
    }
    p
}

/// R = Rz·Ry·Rx from lane-wise (sin, cos) pairs.
#[inline(always)]
fn rzyx<S: Simd>(
    (sz, cz): (W<S>, W<S>),
    (sy, cy): (W<S>, W<S>),
    (sx, cx): (W<S>, W<S>),
) -> [[W<S>; 3]; 3] {
    [
        [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
        [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
        [-sy, cy * sx, cy * cx],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::bounds::PAPER_HTM;
    use crate::dataset::Dataset;
    use rand_chacha::ChaCha8Rng;
    use rand_chacha::rand_core::{Rng, SeedableRng};

    #[test]
    fn lane_sincos_matches_libm() {
        let mut worst: f64 = 0.0;
        let mut x = -725.0;
        while x <= 725.0 {
            let a = [
                x,
                x + 0.003,
                -x,
                x * 0.5,
                x * 0.25,
                x + 0.5,
                -x - 0.7,
                x * 0.9,
            ];
            let (s, c) = sincos_deg_lanes(a);
            for l in 0..MAX_LANES {
                let (rs, rc) = a[l].to_radians().sin_cos();
                worst = worst.max((s[l] - rs).abs()).max((c[l] - rc).abs());
            }
            x += 0.0137;
        }
        assert!(worst < 2e-15, "worst error {worst:e}");
    }

    #[test]
    fn batch_agrees_with_the_scalar_objective() {
        let ds = Dataset::from_json(include_str!("../../../fixtures/sato2023.json")).unwrap();
        let problem = ds.problem();
        let batch = Batch::new(&problem, &Model::HTM).expect("six-DoF is covered");
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        // 4 full groups and a remainder of 3; angles well beyond ±180° too.
        let n = 19;
        let mut xs = Vec::new();
        for i in 0..n {
            for (j, b) in PAPER_HTM.iter().enumerate() {
                let u = rng.next_u32() as f64 / u32::MAX as f64;
                let wide = if i % 5 == 4 && matches!(j, 2 | 3 | 4 | 7 | 8 | 9) {
                    400.0
                } else {
                    1.0
                };
                xs.push(b[0] * wide + (b[1] - b[0]) * wide * u);
            }
        }
        let mut out = vec![0.0; n];
        batch.eval(&xs, &mut out);
        for (i, v) in out.iter().enumerate() {
            let want = problem.score(&Model::HTM, &xs[i * 12..(i + 1) * 12]).total;
            assert!(
                (v - want).abs() <= 1e-12 * want.max(1.0),
                "individual {i}: batch {v} scalar {want}"
            );
        }
    }

    #[test]
    fn dispatched_kernel_matches_the_baseline_bit_for_bit() {
        // The dispatched kernel runs AVX-512 or AVX2 code on CPUs that have it;
        // without FMA contraction it must give exactly the baseline's bits.
        let ds = Dataset::from_json(include_str!("../../../fixtures/sato2023.json")).unwrap();
        let batch = Batch::new(&ds.problem(), &Model::HTM).expect("six-DoF is covered");
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 64 * 8 + 5; // full groups and a remainder
        let xs: Vec<f64> = (0..n * 12)
            .map(|k| {
                let b = PAPER_HTM[k % 12];
                let u = rng.next_u32() as f64 / u32::MAX as f64;
                // Some individuals far outside the box (angles to ±3000°).
                let wide = if (k / 12) % 7 == 3 { 100.0 } else { 1.0 };
                (b[0] + (b[1] - b[0]) * u) * wide
            })
            .collect();
        let (mut fast, mut base) = (vec![0.0; n], vec![0.0; n]);
        batch.eval(&xs, &mut fast);
        batch.eval_portable(&xs, &mut base);
        for (i, (a, b)) in fast.iter().zip(&base).enumerate() {
            assert_eq!(a.to_bits(), b.to_bits(), "individual {i}: {a} vs {b}");
        }
    }

    #[test]
    fn models_the_batch_does_not_cover_fall_back() {
        let ds = Dataset::from_json(include_str!("../../../fixtures/sato2023.json")).unwrap();
        let dh = Model {
            kind: ModelKind::Dh,
            dh_compat: true,
        };
        assert!(Batch::new(&ds.problem(), &dh).is_none());
    }
}
