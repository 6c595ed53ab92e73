//! Stage 2: two planar affine corrections on top of a fixed stage-1 fit
//! (`docs/model.md`, Eqs. 21–25). A1 moves the camera's points onto the tablet's, A2
//! moves the corrected hand targets onto the compensated touches; the hand target
//! after both stages is A2(A1(x^bi) − x'). Pure functions.

use serde::{Deserialize, Serialize};

use super::model::{Kinematics, Model, Problem, Score};
use super::trig::sincos_deg;
use crate::geometry::affine_2d;

/// The stage-2 parameter names (X, Y mm; θ deg; S^x, S^y scale) for A1 then A2.
pub const STAGE2_PARAMS: [(&str, &str); 10] = [
    ("X1", "mm"),
    ("Y1", "mm"),
    ("th1", "deg"),
    ("Sx1", "1"),
    ("Sy1", "1"),
    ("X2", "mm"),
    ("Y2", "mm"),
    ("th2", "deg"),
    ("Sx2", "1"),
    ("Sy2", "1"),
];

/// One planar affine correction about a centre: A(p) = c + (X, Y) + R(θ)·S·(p − c).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Affine {
    /// Shift x, mm.
    pub x: f64,
    /// Shift y, mm.
    pub y: f64,
    /// Rotation, degrees.
    pub theta: f64,
    /// Scale along x.
    pub sx: f64,
    /// Scale along y.
    pub sy: f64,
}

impl Affine {
    /// The identity correction.
    pub const IDENTITY: Affine = Affine {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
        sx: 1.0,
        sy: 1.0,
    };

    /// From five numbers (X, Y, θ, S^x, S^y).
    pub fn from_slice(q: &[f64]) -> Self {
        Affine {
            x: q[0],
            y: q[1],
            theta: q[2],
            sx: q[3],
            sy: q[4],
        }
    }

    /// The prepared (matrix, shift) form about centre `c`.
    #[inline(always)]
    fn prepared(&self, c: [f64; 2]) -> ([[f64; 2]; 2], [f64; 2]) {
        let (s, co) = sincos_deg(self.theta);
        let m = [[co * self.sx, -s * self.sy], [s * self.sx, co * self.sy]];
        let t = [
            c[0] + self.x - m[0][0] * c[0] - m[0][1] * c[1],
            c[1] + self.y - m[1][0] * c[0] - m[1][1] * c[1],
        ];
        (m, t)
    }

    /// A(p) about the centre `c`.
    pub fn apply(&self, c: [f64; 2], p: [f64; 2]) -> [f64; 2] {
        let (m, t) = self.prepared(c);
        affine_2d(&m, &t, p)
    }
}

/// Stage 2's fixed inputs: the stage-1 points of every landmark.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stage2Problem {
    /// x^bi per landmark.
    pub camera: Vec<[f64; 2]>,
    /// x^bt per landmark.
    pub tablet: Vec<[f64; 2]>,
    /// x' (pen offset) per landmark.
    pub pen: Vec<[f64; 2]>,
    /// x^r' per landmark.
    pub hand: Vec<[f64; 2]>,
    /// The centre landmark's index.
    pub centre: usize,
    /// mm per tablet CSS px (for residuals in px).
    pub mm_per_css_px: f64,
}

/// Per-landmark stage-2 detail.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stage2Residual {
    /// |A1(x^bi) − x^bt|, mm.
    pub camera_tablet_mm: f64,
    /// |A2(A1(x^bi) − x') − x^r'|, mm.
    pub hand_mm: f64,
    /// A2(A1(x^bi) − x'): the hand position predicted to touch, mm.
    pub predicted_hand_xy: [f64; 2],
    /// `camera_tablet_mm` in tablet CSS px.
    pub camera_tablet_px: f64,
    /// `hand_mm` in tablet CSS px.
    pub hand_px: f64,
}

impl Stage2Problem {
    /// Stage 2's inputs from a stage-1 fit.
    pub fn new(problem: &Problem, model: &Model, stage1: &[f64]) -> Self {
        let k: Kinematics = model.kinematics(&problem.capture, stage1);
        let obs = &problem.observations;
        Stage2Problem {
            camera: obs
                .iter()
                .map(|o| k.camera_to_base(o.camera_point))
                .collect(),
            tablet: obs.iter().map(|o| k.page_to_base(o.page_mm)).collect(),
            pen: obs.iter().map(|o| k.pen_offset(&o.hand_rotation)).collect(),
            hand: obs
                .iter()
                .map(|o| k.compensated_hand(o.hand_xy, o.delta_mm))
                .collect(),
            centre: problem.centre,
            mm_per_css_px: problem.mm_per_css_px,
        }
    }

    /// A1's centre: the centre landmark's x^bi.
    pub fn centre1(&self) -> [f64; 2] {
        self.camera[self.centre]
    }

    /// A2's centre for a given A1: (A1(x^bi) − x') of the centre landmark.
    pub fn centre2(&self, a1: &Affine) -> [f64; 2] {
        let c1 = self.centre1();
        let pen = self.pen[self.centre];
        // A1 maps its own centre to centre + (X, Y).
        [c1[0] + a1.x - pen[0], c1[1] + a1.y - pen[1]]
    }

    /// The stage-2 fitness F² of q = (X1, Y1, θ1, S^x1, S^y1, X2, …, S^y2).
    #[inline]
    pub fn score(&self, q: &[f64]) -> Score {
        let a1 = Affine::from_slice(&q[0..5]);
        let a2 = Affine::from_slice(&q[5..10]);
        let (m1, t1) = a1.prepared(self.centre1());
        let (m2, t2) = a2.prepared(self.centre2(&a1));
        let (mut f1, mut f2) = (0.0, 0.0);
        for i in 0..self.camera.len() {
            let a = affine_2d(&m1, &t1, self.camera[i]);
            let b = self.tablet[i];
            f1 += ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            let h = affine_2d(&m2, &t2, [a[0] - self.pen[i][0], a[1] - self.pen[i][1]]);
            let r = self.hand[i];
            f2 += ((h[0] - r[0]).powi(2) + (h[1] - r[1]).powi(2)).sqrt();
        }
        let n = self.camera.len() as f64;
        Score {
            f1: f1 / n,
            f2: f2 / n,
            total: (f1 + f2) / n,
        }
    }

    /// The 2-D residual vectors behind F² (two per landmark): F² = Σ |r| / n.
    pub fn pair_residuals(&self, q: &[f64], out: &mut Vec<[f64; 2]>) {
        let a1 = Affine::from_slice(&q[0..5]);
        let a2 = Affine::from_slice(&q[5..10]);
        let (m1, t1) = a1.prepared(self.centre1());
        let (m2, t2) = a2.prepared(self.centre2(&a1));
        out.clear();
        for i in 0..self.camera.len() {
            let a = affine_2d(&m1, &t1, self.camera[i]);
            let b = self.tablet[i];
            out.push([a[0] - b[0], a[1] - b[1]]);
            let h = affine_2d(&m2, &t2, [a[0] - self.pen[i][0], a[1] - self.pen[i][1]]);
            let r = self.hand[i];
            out.push([h[0] - r[0], h[1] - r[1]]);
        }
    }

    /// Per-landmark stage-2 residuals of q.
    pub fn residuals(&self, q: &[f64]) -> Vec<Stage2Residual> {
        let a1 = Affine::from_slice(&q[0..5]);
        let a2 = Affine::from_slice(&q[5..10]);
        let c1 = self.centre1();
        let c2 = self.centre2(&a1);
        (0..self.camera.len())
            .map(|i| {
                let a = a1.apply(c1, self.camera[i]);
                let b = self.tablet[i];
                let h = a2.apply(c2, [a[0] - self.pen[i][0], a[1] - self.pen[i][1]]);
                let r = self.hand[i];
                let camera_tablet_mm = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
                let hand_mm = ((h[0] - r[0]).powi(2) + (h[1] - r[1]).powi(2)).sqrt();
                Stage2Residual {
                    camera_tablet_mm,
                    hand_mm,
                    predicted_hand_xy: h,
                    camera_tablet_px: camera_tablet_mm / self.mm_per_css_px,
                    hand_px: hand_mm / self.mm_per_css_px,
                }
            })
            .collect()
    }
}
