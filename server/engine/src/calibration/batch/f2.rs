//! The stage-2 kernel of the batch evaluation: [`Stage2Batch`], F² of several
//! candidates at once, on the lanes and helpers of the parent module (a part
//! of `batch` kept apart for length: it uses the parent's private items).

use super::*;

/// One landmark's fixed stage-2 inputs (x^bi, x^bt, x', x^r'), splatted.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Stage2Point {
    camera: [Splat; 2],
    tablet: [Splat; 2],
    pen: [Splat; 2],
    hand: [Splat; 2],
}

/// A stage-2 problem prepared for batch evaluation of F²: the arithmetic of
/// [`Stage2Problem::score`] lane-wise, bit for bit.
#[derive(Debug, Clone)]
pub struct Stage2Batch {
    /// A1's centre (the centre landmark's x^bi).
    centre1: [f64; 2],
    /// The centre landmark's pen offset (for A2's centre).
    centre_pen: [f64; 2],
    points: Vec<Stage2Point>,
    /// The instruction set found at construction (tests set each in turn).
    pub(super) arch: Arch,
}

impl PartialEq for Stage2Batch {
    fn eq(&self, o: &Stage2Batch) -> bool {
        self.centre1 == o.centre1 && self.centre_pen == o.centre_pen && self.points == o.points
    }
}

/// Number of stage-2 parameters.
const STAGE2_DIM: usize = 10;

/// [`Stage2Batch::eval`] as a pulp operation.
struct Eval2<'a> {
    batch: &'a Stage2Batch,
    xs: &'a [f64],
    out: &'a mut [f64],
}

impl WithSimd for Eval2<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        self.batch.eval_simd(simd, self.xs, self.out);
    }
}

/// An affine correction's (matrix, shift) about a centre, lane-wise: the
/// arithmetic of `Affine::prepared`.
#[inline(always)]
fn prepared_lanes<S: Simd>(q: &[W<S>], c: [W<S>; 2]) -> ([[W<S>; 2]; 2], [W<S>; 2]) {
    let (x, y, theta, sx, sy) = (q[0], q[1], q[2], q[3], q[4]);
    let (s, co) = sincos_deg_exact_w(theta);
    let m = [[co * sx, -s * sy], [s * sx, co * sy]];
    let t = [
        c[0] + x - m[0][0] * c[0] - m[0][1] * c[1],
        c[1] + y - m[1][0] * c[0] - m[1][1] * c[1],
    ];
    (m, t)
}

impl Stage2Batch {
    /// The batch form of a stage-2 problem, or `None` without landmarks.
    pub fn new(problem: &Stage2Problem) -> Option<Stage2Batch> {
        if problem.camera.is_empty() {
            return None;
        }
        Some(Stage2Batch {
            centre1: problem.centre1(),
            centre_pen: problem.pen[problem.centre],
            points: (0..problem.camera.len())
                .map(|i| {
                    let sp = |v: [f64; 2]| v.map(|x| [x; MAX_LANES]);
                    Stage2Point {
                        camera: sp(problem.camera[i]),
                        tablet: sp(problem.tablet[i]),
                        pen: sp(problem.pen[i]),
                        hand: sp(problem.hand[i]),
                    }
                })
                .collect(),
            arch: arch(),
        })
    }

    /// F² of every individual in `xs` (row-major, 10 values each) into `out`
    /// (`out.len()` individuals are read), with the widest SIMD this CPU has;
    /// bit-identical to [`Stage2Problem::score`]'s total.
    pub fn eval(&self, xs: &[f64], out: &mut [f64]) {
        self.arch.dispatch(Eval2 {
            batch: self,
            xs,
            out,
        });
    }

    /// As [`Stage2Batch::eval`] without SIMD (the reference).
    pub fn eval_portable(&self, xs: &[f64], out: &mut [f64]) {
        self.eval_simd(pulp::Scalar, xs, out);
    }

    #[inline(always)]
    fn eval_simd<S: Simd>(&self, simd: S, xs: &[f64], out: &mut [f64]) {
        for_groups::<STAGE2_DIM, S, _>(simd, xs, out, self);
    }
}

impl Kernel<STAGE2_DIM> for Stage2Batch {
    #[inline(always)]
    fn lanes<S: Simd>(&self, simd: S, q: &[W<S>; STAGE2_DIM]) -> W<S> {
        let sp = |x: f64| W::splat(simd, x);
        let c1 = [sp(self.centre1[0]), sp(self.centre1[1])];
        let (m1, t1) = prepared_lanes(&q[0..5], c1);
        // A1 maps its own centre to centre + (X, Y): A2's centre.
        let c2 = [
            c1[0] + q[0] - self.centre_pen[0],
            c1[1] + q[1] - self.centre_pen[1],
        ];
        let (m2, t2) = prepared_lanes(&q[5..10], c2);
        let (mut f1, mut f2) = (sp(0.0), sp(0.0));
        let ld = |a: &Splat| W::load(simd, a);
        for p in &self.points {
            let cam = [ld(&p.camera[0]), ld(&p.camera[1])];
            let a0 = m1[0][0] * cam[0] + m1[0][1] * cam[1] + t1[0];
            let a1 = m1[1][0] * cam[0] + m1[1][1] * cam[1] + t1[1];
            let (d0, d1) = (a0 - ld(&p.tablet[0]), a1 - ld(&p.tablet[1]));
            f1 = f1 + (d0 * d0 + d1 * d1).sqrt();
            let (u0, u1) = (a0 - ld(&p.pen[0]), a1 - ld(&p.pen[1]));
            let h0 = m2[0][0] * u0 + m2[0][1] * u1 + t2[0];
            let h1 = m2[1][0] * u0 + m2[1][1] * u1 + t2[1];
            let (e0, e1) = (h0 - ld(&p.hand[0]), h1 - ld(&p.hand[1]));
            f2 = f2 + (e0 * e0 + e1 * e1).sqrt();
        }
        let n = self.points.len() as f64;
        (f1 + f2) / n
    }
}
