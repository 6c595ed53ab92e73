//! Batch evaluation of the fitness, several candidates at once: the
//! optimiser's hot path (the paper's setting evaluates 10⁸ candidates per
//! stage). [`Batch`] evaluates the stage-1 F¹ of every model, [`Stage2Batch`]
//! the stage-2 F².
//!
//! Structure of arrays over individuals: the parameter vectors of one SIMD
//! register's worth of individuals (8 with AVX-512, 4 with AVX2) are
//! transposed into one register per parameter and every step of the scalar
//! objective's arithmetic runs lane-wise, including the 18 square roots per
//! individual. The instruction set is chosen at run time through pulp's safe
//! dispatch (`unsafe_code` stays forbidden here; the target-feature calls live
//! in pulp), and results do not depend on it: only IEEE-exact lane-wise
//! operations are used, never a fused multiply–add, so [`Batch::eval`]
//! matches the scalar-path [`Batch::eval_portable`] bit for bit (tested).
//!
//! Which sines and cosines:
//! - **Six-DoF** keeps the kernel's own branch-free reduction to ±90° and
//!   Taylor polynomials of degree 19/20 (truncation error below 3·10⁻¹⁶ on
//!   ±π/2): a batch value agrees with the scalar [`Problem::score`] to a few
//!   ulps, far inside the acceptance tolerances (10⁻³), and every six-DoF DE
//!   run keeps the trajectory it had before the other kernels existed. The
//!   final scores of a fit are still computed by the scalar path.
//! - **DH, the depth-scale model and stage 2** use [`super::trig::sincos_deg`]
//!   lane by lane (the same reduction to ±45°, the same polynomials, the
//!   quadrant chosen by selects), so their batch values equal the scalar
//!   objective's bit for bit (tested) and moving them onto the batch path
//!   changed no trajectory.

use pulp::{Arch, Simd, WithSimd};

use super::model::{Capture, Model, ModelKind, Problem};
use super::stage2::Stage2Problem;

mod f2;
pub use f2::Stage2Batch;

use super::simd::{arch, simd_name};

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
    lanes_of::<false>(deg)
}

/// (sin, cos) of [`MAX_LANES`] angles by [`sincos_deg_exact_w`] (`EXACT`) or
/// [`sincos_deg_w`], with the widest SIMD this CPU has.
fn lanes_of<const EXACT: bool>(deg: [f64; MAX_LANES]) -> ([f64; MAX_LANES], [f64; MAX_LANES]) {
    struct Op<const EXACT: bool>([f64; MAX_LANES]);
    impl<const EXACT: bool> WithSimd for Op<EXACT> {
        type Output = ([f64; MAX_LANES], [f64; MAX_LANES]);
        #[inline(always)]
        fn with_simd<S: Simd>(self, simd: S) -> Self::Output {
            let (mut so, mut co) = ([0.0; MAX_LANES], [0.0; MAX_LANES]);
            for (i, chunk) in self.0.chunks_exact(S::F64_LANES).enumerate() {
                let mut a = [0.0; MAX_LANES];
                a[..S::F64_LANES].copy_from_slice(chunk);
                let (s, c) = if EXACT {
                    sincos_deg_exact_w(W::load(simd, &a))
                } else {
                    sincos_deg_w(W::load(simd, &a))
                };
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
    arch().dispatch(Op::<EXACT>(deg))
}

/// (sin, cos) of angles in degrees, lane-wise and bit for bit as
/// [`super::trig::sincos_deg`]: the same reduction to ±45° (k = round(deg/90)),
/// the same Horner forms, and the quadrant k mod 4 chosen by selects.
#[inline(always)]
fn sincos_deg_exact_w<S: Simd>(deg: W<S>) -> (W<S>, W<S>) {
    let simd = deg.0;
    let k = (deg * (1.0 / 90.0)).round();
    let y = (deg - k * 90.0) * (std::f64::consts::PI / 180.0);
    let y2 = y * y;
    let s = y
        * (y2
            * (y2
                * (y2
                    * (y2
                        * (y2
                            * (y2
                                * (y2 * (-1.0 / 1_307_674_368_000.0) + 1.0 / 6_227_020_800.0)
                                + -1.0 / 39_916_800.0)
                            + 1.0 / 362_880.0)
                        + -1.0 / 5040.0)
                    + 1.0 / 120.0)
                + -1.0 / 6.0)
            + 1.0);
    let c = y2
        * (y2
            * (y2
                * (y2
                    * (y2
                        * (y2
                            * (y2
                                * (y2 * (1.0 / 20_922_789_888_000.0)
                                    + -1.0 / 87_178_291_200.0)
                                + 1.0 / 479_001_600.0)
                            + -1.0 / 3_628_800.0)
                        + 1.0 / 40_320.0)
                    + -1.0 / 720.0)
                + 1.0 / 24.0)
            + -0.5)
        + 1.0;
    // q = k − 4·round(k/4) ∈ {−2, −1, 0, 1, 2} (exact): k mod 4 is 0 for q = 0,
    // 1 for q = 1, 2 for q = ±2 and 3 for q = −1.
    let q = k - (k * 0.25).round() * 4.0;
    let is = |v: f64| simd.equal_f64s(q.1, simd.splat_f64s(v));
    let odd = simd.or_m64s(is(1.0), is(-1.0));
    let two = simd.or_m64s(is(2.0), is(-2.0));
    // k mod 4 → (sin, cos): 0 → (s, c), 1 → (c, −s), 2 → (−s, −c), 3 → (−c, s).
    let sin = simd.select_f64s(odd, c.1, s.1);
    let cos = simd.select_f64s(odd, s.1, c.1);
    let sin_negative = simd.or_m64s(two, is(-1.0));
    let cos_negative = simd.or_m64s(two, is(1.0));
    let sin = simd.select_f64s(sin_negative, simd.neg_f64s(sin), sin);
    let cos = simd.select_f64s(cos_negative, simd.neg_f64s(cos), cos);
    (W(simd, sin), W(simd, cos))
}

/// (sin, cos) of [`MAX_LANES`] angles in degrees by the lane-wise form of
/// [`super::trig::sincos_deg`], with the widest SIMD this CPU has.
pub fn sincos_deg_exact_lanes(deg: [f64; MAX_LANES]) -> ([f64; MAX_LANES], [f64; MAX_LANES]) {
    lanes_of::<true>(deg)
}

/// One value in every lane: a landmark constant stored broadcast, so that the
/// kernel reads it as a plain vector operand (folded into the arithmetic)
/// instead of broadcasting it for every group of individuals (thirteen
/// broadcasts per landmark and group, on the same pipes as the arithmetic).
type Splat = [f64; MAX_LANES];

/// One landmark's constants, as in [`super::model::Observation`], splatted.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Landmark {
    t: [Splat; 3],
    page: [Splat; 2],
    delta: [Splat; 2],
    hand: [Splat; 2],
    rot: [[Splat; 2]; 2],
}

impl Landmark {
    fn of(o: &super::model::Observation) -> Landmark {
        let sp = |v: f64| [v; MAX_LANES];
        Landmark {
            t: o.camera_point.map(sp),
            page: o.page_mm.map(sp),
            delta: o.delta_mm.map(sp),
            hand: o.hand_xy.map(sp),
            rot: o.hand_rotation.map(|r| r.map(sp)),
        }
    }
}

/// [`super::model::Kinematics`] of one register of individuals.
#[derive(Clone, Copy)]
struct LaneKinematics<S: Simd> {
    camera: [[W<S>; 3]; 2],
    camera_origin: [W<S>; 2],
    tablet: [[W<S>; 2]; 2],
    tablet_origin: [W<S>; 2],
    pen: [W<S>; 2],
    /// The DH compatibility quirk's shift along base x (`None`: no shift).
    touch_shift: Option<W<S>>,
}

/// Which stage-1 kinematics a [`Batch`] evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum KernelKind {
    /// Six-DoF, with the kernel's own sines (see the module doc).
    Htm,
    /// Six-DoF with a depth scale, exact sines.
    HtmDepth,
    /// DH, exact sines; `compat`: the paper's touch-compensation quirk.
    Dh { compat: bool },
}

/// A problem prepared for batch evaluation of F¹.
#[derive(Debug, Clone)]
pub struct Batch {
    kernel: KernelKind,
    capture: Capture,
    landmarks: Vec<Landmark>,
    /// The instruction set found at construction (pulp's runtime detection).
    arch: Arch,
}

impl PartialEq for Batch {
    fn eq(&self, o: &Batch) -> bool {
        self.kernel == o.kernel && self.capture == o.capture && self.landmarks == o.landmarks
    }
}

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
    /// The batch form of `problem` for `model` (every model kind is
    /// covered), or `None` for a problem without landmarks.
    pub fn new(problem: &Problem, model: &Model) -> Option<Batch> {
        if problem.is_empty() {
            return None;
        }
        let kernel = match model.kind {
            ModelKind::Htm => KernelKind::Htm,
            ModelKind::HtmDepth => KernelKind::HtmDepth,
            ModelKind::Dh => KernelKind::Dh {
                compat: model.dh_compat,
            },
        };
        Some(Batch {
            kernel,
            capture: problem.capture,
            landmarks: problem.observations.iter().map(Landmark::of).collect(),
            arch: arch(),
        })
    }

    /// The instruction set [`Batch::eval`] uses on this CPU ([`simd_name`]).
    pub fn simd(&self) -> String {
        simd_name()
    }

    /// Number of parameters per individual.
    pub fn dim(&self) -> usize {
        match self.kernel {
            KernelKind::HtmDepth => 13,
            KernelKind::Htm | KernelKind::Dh { .. } => 12,
        }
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
        match self.kernel {
            KernelKind::Htm => for_groups::<12, S, _>(simd, xs, out, &HtmKernel(self)),
            KernelKind::HtmDepth => for_groups::<13, S, _>(simd, xs, out, &DepthKernel(self)),
            KernelKind::Dh { compat } => {
                for_groups::<12, S, _>(simd, xs, out, &DhKernel(self, compat))
            }
        }
    }

    /// F¹ of one register of individuals from their kinematics: the
    /// arithmetic of [`Problem::score`], lane-wise.
    #[inline(always)]
    fn fitness<S: Simd>(&self, simd: S, k: &LaneKinematics<S>) -> W<S> {
        let sp = |x: f64| W::splat(simd, x);
        let (cam, co) = (&k.camera, &k.camera_origin);
        let [[t00, t01], [t10, t11]] = k.tablet;
        let [xt, yt] = k.tablet_origin;
        let [xp, yp] = k.pen;
        let (mut f1, mut f2) = (sp(0.0), sp(0.0));
        let ld = |a: &Splat| W::load(simd, a);
        for m in &self.landmarks {
            let t = [ld(&m.t[0]), ld(&m.t[1]), ld(&m.t[2])];
            let page = [ld(&m.page[0]), ld(&m.page[1])];
            let delta = [ld(&m.delta[0]), ld(&m.delta[1])];
            let hand = [ld(&m.hand[0]), ld(&m.hand[1])];
            let rot = [
                [ld(&m.rot[0][0]), ld(&m.rot[0][1])],
                [ld(&m.rot[1][0]), ld(&m.rot[1][1])],
            ];
            let bi0 = cam[0][0] * t[0] + cam[0][1] * t[1] + cam[0][2] * t[2] + co[0];
            let bi1 = cam[1][0] * t[0] + cam[1][1] * t[1] + cam[1][2] * t[2] + co[1];
            let bt0 = t00 * page[0] + t01 * page[1] + xt;
            let bt1 = t10 * page[0] + t11 * page[1] + yt;
            let mut r0 = hand[0] - (t00 * delta[0] + t01 * delta[1]);
            let r1 = hand[1] - (t10 * delta[0] + t11 * delta[1]);
            if let Some(shift) = k.touch_shift {
                r0 = r0 - shift;
            }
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

/// The fitness of one register of individuals from their parameters (a
/// trait, not a closure: a closure would be compiled apart from the
/// target-feature context and its arithmetic would turn into calls).
trait Kernel<const D: usize> {
    fn lanes<S: Simd>(&self, simd: S, p: &[W<S>; D]) -> W<S>;
}

/// Six-DoF F¹ with the kernel's own sines.
struct HtmKernel<'a>(&'a Batch);

impl Kernel<12> for HtmKernel<'_> {
    #[inline(always)]
    fn lanes<S: Simd>(&self, simd: S, p: &[W<S>; 12]) -> W<S> {
        let k = htm_lanes::<S, 12, false>(simd, &self.0.capture, p);
        self.0.fitness(simd, &k)
    }
}

/// The depth-scale model's F¹ (exact sines).
struct DepthKernel<'a>(&'a Batch);

impl Kernel<13> for DepthKernel<'_> {
    #[inline(always)]
    fn lanes<S: Simd>(&self, simd: S, p: &[W<S>; 13]) -> W<S> {
        let mut k = htm_lanes::<S, 13, true>(simd, &self.0.capture, p);
        for row in &mut k.camera {
            for v in row.iter_mut() {
                *v = *v * p[12];
            }
        }
        self.0.fitness(simd, &k)
    }
}

/// DH F¹ (exact sines); the flag: the paper's compatibility quirk.
struct DhKernel<'a>(&'a Batch, bool);

impl Kernel<12> for DhKernel<'_> {
    #[inline(always)]
    fn lanes<S: Simd>(&self, simd: S, p: &[W<S>; 12]) -> W<S> {
        let k = dh_lanes(simd, &self.0.capture, p, self.1);
        self.0.fitness(simd, &k)
    }
}

/// Evaluates `kernel` on every group of `S::F64_LANES` individuals of `xs`
/// (`D` parameters each, row-major) and writes the values into `out`; the
/// last group is padded with copies of its last individual.
#[inline(always)]
fn for_groups<const D: usize, S: Simd, K: Kernel<D>>(
    simd: S,
    xs: &[f64],
    out: &mut [f64],
    kernel: &K,
) {
    assert!(
        xs.len() >= out.len() * D,
        "batch: {} values for {} individuals",
        xs.len(),
        out.len()
    );
    let n = S::F64_LANES;
    let mut groups = out.chunks_exact_mut(n);
    let mut base = 0;
    for o in &mut groups {
        let rows = &xs[base * D..(base + n) * D];
        let p = gather::<D, S>(simd, |l, j| rows[l * D + j]);
        let mut v = [0.0; MAX_LANES];
        kernel.lanes(simd, &p).store(&mut v);
        o.copy_from_slice(&v[..n]);
        base += n;
    }
    let rest = groups.into_remainder();
    if !rest.is_empty() {
        let last = rest.len() - 1;
        let p = gather::<D, S>(simd, |l, j| xs[(base + l.min(last)) * D + j]);
        let mut v = [0.0; MAX_LANES];
        kernel.lanes(simd, &p).store(&mut v);
        rest.copy_from_slice(&v[..rest.len()]);
    }
}

/// Six-DoF kinematics (the first 12 parameters), with the exact sines of
/// [`sincos_deg_exact_w`] or (`EXACT` false) the six-DoF kernel's own.
#[inline(always)]
fn htm_lanes<S: Simd, const D: usize, const EXACT: bool>(
    simd: S,
    capture: &Capture,
    p: &[W<S>; D],
) -> LaneKinematics<S> {
    #[inline(always)]
    fn sincos<S: Simd, const EXACT: bool>(a: W<S>) -> (W<S>, W<S>) {
        if EXACT {
            sincos_deg_exact_w(a)
        } else {
            sincos_deg_w(a)
        }
    }
    let sincos = sincos::<S, EXACT>;
    let [xc, yc, ac, bc, gc, xp, yp, at, bt, gt, xt, yt] = std::array::from_fn(|i| p[i]);
    // Camera rotation Rz(gc)·Ry(bc + 180)·Rx(ac + 180), tablet rotation
    // Rz(gt)·Ry(bt)·Rx(at + 180): the + 180 negates sine and cosine.
    let (sz, cz) = sincos(gc);
    let (sy, cy) = sincos(bc);
    let (sx, cx) = sincos(ac);
    let rc = rzyx((sz, cz), (-sy, -cy), (-sx, -cx));
    let (sz, cz) = sincos(gt);
    let (sy, cy) = sincos(bt);
    let (sx, cx) = sincos(at);
    let (sx, cx) = (-sx, -cx);
    let h = &capture.rotation;
    LaneKinematics {
        camera: top_rows(simd, h, &rc),
        camera_origin: [
            xc * h[0][0] + yc * h[0][1] + capture.xy[0],
            xc * h[1][0] + yc * h[1][1] + capture.xy[1],
        ],
        tablet: [
            [cz * cy, cz * sy * sx - sz * cx],
            [sz * cy, sz * sy * sx + cz * cx],
        ],
        tablet_origin: [xt, yt],
        pen: [xp, yp],
        touch_shift: None,
    }
}

/// DH kinematics, as [`super::model::Model::kinematics`] does them.
#[inline(always)]
fn dh_lanes<S: Simd>(
    simd: S,
    capture: &Capture,
    p: &[W<S>; 12],
    compat: bool,
) -> LaneKinematics<S> {
    let [t1c, a1c, ac, bc, gc, t1t, a1t, at, bt, gt, xp, yp] = *p;
    // Rz(90 + t1c)·Rz(90 + gc) = Rz(180 + t1c + gc).
    let (sz, cz) = sincos_deg_exact_w(t1c + gc);
    let rc = rzyx((-sz, -cz), sincos_deg_exact_w(bc), sincos_deg_exact_w(ac));
    // Rx(180)·Rz(t1t + gt)·Ry(bt)·Rx(at): Rx(180) negates rows y and z.
    let rt = rzyx(
        sincos_deg_exact_w(t1t + gt),
        sincos_deg_exact_w(bt),
        sincos_deg_exact_w(at),
    );
    let h = &capture.rotation;
    LaneKinematics {
        camera: top_rows(simd, h, &rc),
        camera_origin: [a1c * h[0][0] + capture.xy[0], a1c * h[1][0] + capture.xy[1]],
        tablet: [[rt[0][0], rt[0][1]], [-rt[1][0], -rt[1][1]]],
        tablet_origin: [a1t, W::splat(simd, 0.0)],
        pen: [xp, yp],
        touch_shift: compat.then_some(a1t),
    }
}

/// Rows x, y of `h · r` (h: the capture rotation, scalars).
#[inline(always)]
fn top_rows<S: Simd>(simd: S, h: &[[f64; 3]; 3], r: &[[W<S>; 3]; 3]) -> [[W<S>; 3]; 2] {
    let mut m = [[W::splat(simd, 0.0); 3]; 2];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = r[0][j] * h[i][0] + r[1][j] * h[i][1] + r[2][j] * h[i][2];
        }
    }
    m
}

/// Parameter-major registers of `S::F64_LANES` individuals (`at(l, j)`:
/// parameter j of individual l).
#[inline(always)]
fn gather<const D: usize, S: Simd>(simd: S, at: impl Fn(usize, usize) -> f64) -> [W<S>; D] {
    let mut p = [W::splat(simd, 0.0); D];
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
        let ds = Dataset::from_json(include_str!("../../../../../fixtures/sato2023.json")).unwrap();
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

    /// Every SIMD instruction set this CPU has, each as pulp dispatches to
    /// it, named: AVX-512 and AVX2 both on a CPU with AVX-512 (dispatch alone
    /// would only ever run the widest). Empty on a CPU with neither, or off
    /// x86-64: the bit-identity tests then have no SIMD path to compare and
    /// say so.
    fn simd_arches() -> Vec<(&'static str, Arch)> {
        #[allow(unused_mut)]
        let mut v = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if let Some(s) = pulp::x86::V4::try_new() {
                v.push(("AVX-512 (V4)", Arch::V4(s)));
            }
            if let Some(s) = pulp::x86::V3::try_new() {
                v.push(("AVX2 (V3)", Arch::V3(s)));
            }
        }
        if v.is_empty() {
            eprintln!("no SIMD instruction set on this CPU: only the baseline path ran");
        }
        v
    }

    /// `eval(arch, out)` with every SIMD path of [`simd_arches`] gives
    /// exactly `want`'s bits (`what` names the case in a failure).
    fn assert_every_simd_path(what: &str, want: &[f64], mut eval: impl FnMut(Arch, &mut [f64])) {
        for (name, arch) in simd_arches() {
            let mut fast = vec![0.0; want.len()];
            eval(arch, &mut fast);
            for (i, (a, b)) in fast.iter().zip(want).enumerate() {
                assert_eq!(
                    a.to_bits(),
                    b.to_bits(),
                    "{what} {name}, individual {i}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn every_simd_kernel_matches_the_baseline_bit_for_bit() {
        // Each SIMD path this CPU has (AVX-512 and AVX2 both where it has
        // AVX-512): without FMA contraction it must give exactly the
        // baseline's bits.
        let ds = Dataset::from_json(include_str!("../../../../../fixtures/sato2023.json")).unwrap();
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
        let mut base = vec![0.0; n];
        batch.eval_portable(&xs, &mut base);
        let mut batch = batch;
        assert_every_simd_path("six-DoF", &base, |arch, out| {
            batch.arch = arch;
            batch.eval(&xs, out);
        });
    }

    /// Random parameter vectors of `n` individuals in `bounds`, some far
    /// outside (angles to ±3000°), row-major.
    fn population(bounds: &[[f64; 2]], n: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let d = bounds.len();
        (0..n * d)
            .map(|k| {
                let b = bounds[k % d];
                let u = rng.next_u32() as f64 / u32::MAX as f64;
                let wide = if (k / d) % 7 == 3 { 100.0 } else { 1.0 };
                (b[0] + (b[1] - b[0]) * u) * wide
            })
            .collect()
    }

    #[test]
    fn exact_lane_sincos_is_the_scalar_one_bit_for_bit() {
        let mut x = -1000.0;
        while x <= 1000.0 {
            // Quadrant boundaries, ties of the rounding, and values between.
            let a = [
                x,
                x + 45.0,
                x + 90.0,
                -x,
                x * 0.5 + 0.25,
                x + 1e-9,
                x - 1e-9,
                x * 0.73,
            ];
            let (s, c) = sincos_deg_exact_lanes(a);
            for l in 0..MAX_LANES {
                let (rs, rc) = crate::calibration::sincos_deg(a[l]);
                assert_eq!(
                    (s[l].to_bits(), c[l].to_bits()),
                    (rs.to_bits(), rc.to_bits()),
                    "sincos({})",
                    a[l]
                );
            }
            x += 0.125 * 3.1;
        }
        for x in [
            0.0, -0.0, 90.0, -90.0, 180.0, -180.0, 270.0, 45.0, -45.0, 135.0,
        ] {
            let (s, c) = sincos_deg_exact_lanes([x; MAX_LANES]);
            let (rs, rc) = crate::calibration::sincos_deg(x);
            assert_eq!(
                (s[0].to_bits(), c[0].to_bits()),
                (rs.to_bits(), rc.to_bits()),
                "{x}"
            );
        }
    }

    #[test]
    fn dh_and_depth_scale_batches_are_the_scalar_objective_bit_for_bit() {
        let ds = Dataset::from_json(include_str!("../../../../../fixtures/sato2023.json")).unwrap();
        let problem = ds.problem();
        let models = [
            (
                Model {
                    kind: ModelKind::Dh,
                    dh_compat: false,
                },
                crate::calibration::bounds::PAPER_DH.to_vec(),
            ),
            (
                Model {
                    kind: ModelKind::Dh,
                    dh_compat: true,
                },
                crate::calibration::bounds::PAPER_DH.to_vec(),
            ),
            (
                Model {
                    kind: ModelKind::HtmDepth,
                    dh_compat: false,
                },
                crate::calibration::bounds::paper(ModelKind::HtmDepth),
            ),
        ];
        for (model, bounds) in models {
            let mut batch = Batch::new(&problem, &model).expect("every model is covered");
            let d = batch.dim();
            assert_eq!(d, model.dim());
            let n = 64 + 3;
            let xs = population(&bounds, n, 17);
            let mut base = vec![0.0; n];
            batch.eval_portable(&xs, &mut base);
            let want: Vec<f64> = (0..n)
                .map(|i| problem.score(&model, &xs[i * d..(i + 1) * d]).total)
                .collect();
            for i in 0..n {
                assert_eq!(
                    base[i].to_bits(),
                    want[i].to_bits(),
                    "{model:?} individual {i}"
                );
            }
            assert_every_simd_path(&format!("{model:?}"), &want, |arch, out| {
                batch.arch = arch;
                batch.eval(&xs, out);
            });
        }
    }

    #[test]
    fn stage2_batch_is_the_scalar_objective_bit_for_bit() {
        let ds = Dataset::from_json(include_str!("../../../../../fixtures/sato2023.json")).unwrap();
        let problem = ds.problem();
        let theta = [
            -2.045, 34.092, -0.495, 0.481, 0.73, -0.468, -22.27, 1.53, -11.943, -1.265, 193.342,
            31.627,
        ];
        let s2 = Stage2Problem::new(&problem, &Model::HTM, &theta);
        let mut batch = Stage2Batch::new(&s2).expect("landmarks");
        let n = 64 * 2 + 5;
        let xs = population(&crate::calibration::bounds::STAGE2, n, 23);
        let want: Vec<f64> = (0..n)
            .map(|i| s2.score(&xs[i * 10..(i + 1) * 10]).total)
            .collect();
        let mut base = vec![0.0; n];
        batch.eval_portable(&xs, &mut base);
        for i in 0..n {
            assert_eq!(base[i].to_bits(), want[i].to_bits(), "individual {i}");
        }
        assert_every_simd_path("stage 2", &want, |arch, out| {
            batch.arch = arch;
            batch.eval(&xs, out);
        });
    }

    #[test]
    fn a_problem_without_landmarks_has_no_batch() {
        let ds = Dataset::from_json(include_str!("../../../../../fixtures/sato2023.json")).unwrap();
        let mut p = ds.problem();
        p.observations.clear();
        assert!(Batch::new(&p, &Model::HTM).is_none());
    }
}
