//! Batch evaluation of the six-DoF stage-1 fitness F¹, several candidate cells
//! at once: the optimiser's hot path for the paper's 10⁸-evaluation setting.
//!
//! Structure of arrays over individuals: [`LANES`] parameter vectors are
//! transposed into one [`V`] per parameter and every step of
//! [`Problem::score`]'s arithmetic runs lane-wise, so the compiler emits packed
//! SIMD (two SSE2 registers per `V` on baseline x86-64, one AVX register where
//! available) including the 18 square roots per individual. Sines and cosines
//! come from a branch-free reduction to ±90° and Taylor polynomials of degree
//! 19/20 (truncation error below 3·10⁻¹⁶ on ±π/2), so a batch value agrees with
//! the scalar [`Problem::score`] to a few ulps, far inside the acceptance
//! tolerances (10⁻³); the final scores of a fit are still computed by the scalar
//! path. Models the batch does not cover (DH, any later kind) return `None`
//! from [`Batch::new`] and the caller uses the scalar objective.

use std::ops::{Add, Div, Mul, Neg, Sub};

use wide::f64x4;

use super::model::{Capture, Model, ModelKind, Problem};

/// Individuals evaluated together.
pub const LANES: usize = 4;

/// One value per lane: a thin wrapper over `wide::f64x4` (packed SSE2 pairs
/// on baseline x86-64, one AVX register where enabled) so every operation below
/// is guaranteed SIMD. No fused multiply–add: results must not depend on the CPU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct V(pub f64x4);

impl V {
    /// Every lane `x`.
    #[inline(always)]
    pub fn splat(x: f64) -> V {
        V(f64x4::splat(x))
    }

    /// From the lanes.
    #[inline(always)]
    pub fn new(a: [f64; LANES]) -> V {
        V(f64x4::new(a))
    }

    /// The lanes.
    #[inline(always)]
    pub fn lanes(self) -> [f64; LANES] {
        self.0.to_array()
    }

    #[inline(always)]
    fn sqrt(self) -> V {
        V(self.0.sqrt())
    }

    #[inline(always)]
    fn abs(self) -> V {
        V(self.0.abs())
    }

    /// Rounded to the nearest integer (ties to even), for |x| < 2⁵¹: the
    /// 1.5·2⁵² add/subtract trick, packed (no SSE4.1 `round` needed).
    #[inline(always)]
    fn round(self) -> V {
        const MAGIC: f64 = 6_755_399_441_055_744.0;
        (self + MAGIC) - MAGIC
    }
}

impl Add for V {
    type Output = V;
    #[inline(always)]
    fn add(self, o: V) -> V {
        V(self.0 + o.0)
    }
}

impl Add<f64> for V {
    type Output = V;
    #[inline(always)]
    fn add(self, o: f64) -> V {
        V(self.0 + f64x4::splat(o))
    }
}

impl Sub for V {
    type Output = V;
    #[inline(always)]
    fn sub(self, o: V) -> V {
        V(self.0 - o.0)
    }
}

impl Sub<f64> for V {
    type Output = V;
    #[inline(always)]
    fn sub(self, o: f64) -> V {
        V(self.0 - f64x4::splat(o))
    }
}

impl Mul for V {
    type Output = V;
    #[inline(always)]
    fn mul(self, o: V) -> V {
        V(self.0 * o.0)
    }
}

impl Mul<f64> for V {
    type Output = V;
    #[inline(always)]
    fn mul(self, o: f64) -> V {
        V(self.0 * f64x4::splat(o))
    }
}

impl Div<f64> for V {
    type Output = V;
    #[inline(always)]
    fn div(self, o: f64) -> V {
        V(self.0 / f64x4::splat(o))
    }
}

impl Neg for V {
    type Output = V;
    #[inline(always)]
    fn neg(self) -> V {
        V(-self.0)
    }
}

/// Lane-wise (sin, cos) of angles in degrees, branch-free: reduce to
/// y ∈ [−90°, 90°] with deg = y + 180·k, then sin/cos of y by Taylor
/// polynomials, negated for odd k. Accurate to a few ulps for |deg| < 10⁹.
#[inline(always)]
pub fn sincos_deg_v(deg: V) -> (V, V) {
    let k = (deg * (1.0 / 180.0)).round();
    let y = (deg - k * 180.0) * (std::f64::consts::PI / 180.0);
    // (−1)^k: k − 2·round(k/2) is ±1 for odd k and 0 for even k.
    let sign = V::splat(1.0) - (k - (k * 0.5).round() * 2.0).abs() * 2.0;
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
    let mut s = V::splat(S[9]);
    for &c in S[..9].iter().rev() {
        s = s * y2 + c;
    }
    let mut c = V::splat(C[10]);
    for &k in C[..10].iter().rev() {
        c = c * y2 + k;
    }
    (s * y * sign, c * sign)
}

/// One landmark's constants, as in [`super::model::Observation`], stored
/// already broadcast to every lane (packed operands straight from memory).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Landmark {
    t: [V; 3],
    page: [V; 2],
    delta: [V; 2],
    hand: [V; 2],
    rot: [[V; 2]; 2],
}

/// A problem prepared for batch evaluation of F¹.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    capture: Capture,
    landmarks: Vec<Landmark>,
}

/// Number of six-DoF parameters.
const DIM: usize = 12;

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
                .map(|o| {
                    let r = o.hand_rotation;
                    Landmark {
                        t: o.camera_point.map(V::splat),
                        page: o.page_mm.map(V::splat),
                        delta: o.delta_mm.map(V::splat),
                        hand: o.hand_xy.map(V::splat),
                        rot: [r[0].map(V::splat), r[1].map(V::splat)],
                    }
                })
                .collect(),
        })
    }

    /// Number of parameters per individual.
    pub fn dim(&self) -> usize {
        DIM
    }

    /// F¹ of every individual in `xs` (row-major, `dim()` values each) into
    /// `out` (one value each; `out.len()` individuals are read).
    pub fn eval(&self, xs: &[f64], out: &mut [f64]) {
        assert!(
            xs.len() >= out.len() * DIM,
            "batch: {} values for {} individuals",
            xs.len(),
            out.len()
        );
        let mut groups = out.chunks_exact_mut(LANES);
        let mut base = 0;
        for o in &mut groups {
            let p = gather(|l, j| xs[(base + l) * DIM + j]);
            o.copy_from_slice(&self.lanes(&p).lanes());
            base += LANES;
        }
        let rest = groups.into_remainder();
        if !rest.is_empty() {
            // Pad the last group with copies of its last individual.
            let last = rest.len() - 1;
            let p = gather(|l, j| xs[(base + l.min(last)) * DIM + j]);
            let v = self.lanes(&p);
            rest.copy_from_slice(&v.lanes()[..rest.len()]);
        }
    }

    /// F¹ of [`LANES`] individuals given parameter-major.
    #[inline(always)]
    fn lanes(&self, p: &[V; DIM]) -> V {
        let [xc, yc, ac, bc, gc, xp, yp, at, bt, gt, xt, yt] = *p;
        // Camera rotation Rz(gc)·Ry(bc + 180)·Rx(ac + 180), tablet rotation
        // Rz(gt)·Ry(bt)·Rx(at + 180): the + 180 negates sine and cosine.
        let (sz, cz) = sincos_deg_v(gc);
        let (sy, cy) = sincos_deg_v(bc);
        let (sx, cx) = sincos_deg_v(ac);
        let rc = rzyx((sz, cz), (-sy, -cy), (-sx, -cx));
        let (sz, cz) = sincos_deg_v(gt);
        let (sy, cy) = sincos_deg_v(bt);
        let (sx, cx) = sincos_deg_v(at);
        let (sx, cx) = (-sx, -cx);
        let t00 = cz * cy;
        let t01 = cz * sy * sx - sz * cx;
        let t10 = sz * cy;
        let t11 = sz * sy * sx + cz * cx;
        let h = &self.capture.rotation;
        let mut cam = [[V::splat(0.0); 3]; 2];
        for (i, row) in cam.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = rc[0][j] * h[i][0] + rc[1][j] * h[i][1] + rc[2][j] * h[i][2];
            }
        }
        let co0 = xc * h[0][0] + yc * h[0][1] + self.capture.xy[0];
        let co1 = xc * h[1][0] + yc * h[1][1] + self.capture.xy[1];
        let (mut f1, mut f2) = (V::splat(0.0), V::splat(0.0));
        for m in &self.landmarks {
            let t = m.t;
            let bi0 = cam[0][0] * t[0] + cam[0][1] * t[1] + cam[0][2] * t[2] + co0;
            let bi1 = cam[1][0] * t[0] + cam[1][1] * t[1] + cam[1][2] * t[2] + co1;
            let bt0 = t00 * m.page[0] + t01 * m.page[1] + xt;
            let bt1 = t10 * m.page[0] + t11 * m.page[1] + yt;
            let r0 = m.hand[0] - (t00 * m.delta[0] + t01 * m.delta[1]);
            let r1 = m.hand[1] - (t10 * m.delta[0] + t11 * m.delta[1]);
            let pen0 = xp * m.rot[0][0] + yp * m.rot[0][1];
            let pen1 = xp * m.rot[1][0] + yp * m.rot[1][1];
            let (d0, d1) = (bi0 - bt0, bi1 - bt1);
            f1 = f1 + (d0 * d0 + d1 * d1).sqrt();
            let (e0, e1) = (bi0 - pen0 - r0, bi1 - pen1 - r1);
            f2 = f2 + (e0 * e0 + e1 * e1).sqrt();
        }
        let n = self.landmarks.len() as f64;
        (f1 + f2) / n
    }
}

#[inline(always)]
fn gather(at: impl Fn(usize, usize) -> f64) -> [V; DIM] {
    std::array::from_fn(|j| V::new(std::array::from_fn(|l| at(l, j))))
}

/// R = Rz·Ry·Rx from lane-wise (sin, cos) pairs.
#[inline(always)]
fn rzyx((sz, cz): (V, V), (sy, cy): (V, V), (sx, cx): (V, V)) -> [[V; 3]; 3] {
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
            let a = [x, x + 0.003, -x, x * 0.5];
            let (s, c) = sincos_deg_v(V::new(a));
            let (s, c) = (s.lanes(), c.lanes());
            for l in 0..LANES {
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
    fn models_the_batch_does_not_cover_fall_back() {
        let ds = Dataset::from_json(include_str!("../../../fixtures/sato2023.json")).unwrap();
        let dh = Model {
            kind: ModelKind::Dh,
            dh_compat: true,
        };
        assert!(Batch::new(&ds.problem(), &dh).is_none());
    }
}
