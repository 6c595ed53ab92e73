//! The paper's two stage-1 models (six-DoF HTM and DH) as pure functions: the
//! prepared observations ([`Problem`]), the named parameters of each model, the
//! planar kinematics a parameter vector implies ([`Kinematics`]) and the stage-1
//! fitness F¹ = f1 + f2 with touch compensation (`docs/model.md`, Eqs. 3–20).
//!
//! Only the x and y components of base-frame points are compared, so a model
//! reduces to a handful of 2×3 and 2×2 matrices ([`Kinematics`]); every caller
//! (the optimiser, residual reports, the hand-target mapping, later the quality
//! and export code) goes through them, so there is one place where the geometry
//! lives.

use serde::{Deserialize, Serialize};

use super::trig::sincos_deg;
use crate::geometry::affine_2d;

/// Which stage-1 model to fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// The six-DoF homogeneous-transform model (paper §3.2, Table 5). The default:
    /// it fits the paper's data four times better than DH.
    #[default]
    Htm,
    /// The Denavit–Hartenberg variant (paper §3.3, Table 6).
    Dh,
    /// The six-DoF model with a 13th parameter, a depth scale factor `ds` that
    /// multiplies the deprojected camera point (the SR300's depth can be off by
    /// a few percent). Not in the paper; added for model selection.
    #[serde(rename = "htm-depth")]
    HtmDepth,
}

impl ModelKind {
    /// The model's short name as the CLI and the JSON use it.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Htm => "htm",
            ModelKind::Dh => "dh",
            ModelKind::HtmDepth => "htm-depth",
        }
    }
}

/// A stage-1 model: its kind and the DH compatibility switch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Model {
    /// Six-DoF or DH.
    pub kind: ModelKind,
    /// DH only: also subtract the tablet translation (a1t, 0) in the touch
    /// compensation, as the paper's own code evidently did (Table 8's F¹ = 7.10 is
    /// reproduced only so). Off by default: Eq. 20 as written (F¹ ≈ 7.47).
    pub dh_compat: bool,
}

/// A named model parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ParamInfo {
    /// Short name as in the paper's tables (e.g. `xc`, `t1t`).
    pub name: &'static str,
    /// `mm`, `deg` or `1` (a scale factor).
    pub unit: &'static str,
    /// What it is.
    pub doc: &'static str,
}

const fn p(name: &'static str, unit: &'static str, doc: &'static str) -> ParamInfo {
    ParamInfo { name, unit, doc }
}

/// The six-DoF parameters, in the order of the parameter vector (Table 5).
pub const HTM_PARAMS: [ParamInfo; 12] = [
    p("xc", "mm", "camera x in the hand frame"),
    p("yc", "mm", "camera y in the hand frame"),
    p("ac", "deg", "camera rotation about x, added to 180"),
    p("bc", "deg", "camera rotation about y, added to 180"),
    p("gc", "deg", "camera rotation about z"),
    p("xp", "mm", "pen tip x in the hand frame"),
    p("yp", "mm", "pen tip y in the hand frame"),
    p("at", "deg", "tablet rotation about x, added to 180"),
    p("bt", "deg", "tablet rotation about y"),
    p("gt", "deg", "tablet rotation about z"),
    p("xt", "mm", "tablet page origin x in the base frame"),
    p("yt", "mm", "tablet page origin y in the base frame"),
];

/// The extended six-DoF parameters: [`HTM_PARAMS`] then the depth scale `ds`.
pub const HTM_DEPTH_PARAMS: [ParamInfo; 13] = [
    HTM_PARAMS[0],
    HTM_PARAMS[1],
    HTM_PARAMS[2],
    HTM_PARAMS[3],
    HTM_PARAMS[4],
    HTM_PARAMS[5],
    HTM_PARAMS[6],
    HTM_PARAMS[7],
    HTM_PARAMS[8],
    HTM_PARAMS[9],
    HTM_PARAMS[10],
    HTM_PARAMS[11],
    p(
        "ds",
        "1",
        "depth scale factor: the camera point (u, v, depth) is scaled by it",
    ),
];

/// The DH parameters, in the order of the parameter vector (Table 6, corrected).
/// Only t1c + gc and t1t + gt are identifiable (flat directions, reported).
pub const DH_PARAMS: [ParamInfo; 12] = [
    p(
        "t1c",
        "deg",
        "camera joint angle θ1 (only t1c + gc matters)",
    ),
    p("a1c", "mm", "camera link length along the hand x axis"),
    p("ac", "deg", "camera rotation about x"),
    p("bc", "deg", "camera rotation about y"),
    p(
        "gc",
        "deg",
        "camera rotation about z (only t1c + gc matters)",
    ),
    p(
        "t1t",
        "deg",
        "tablet joint angle θ1 (only t1t + gt matters)",
    ),
    p("a1t", "mm", "tablet link length along the base x axis"),
    p("at", "deg", "tablet rotation about x"),
    p("bt", "deg", "tablet rotation about y"),
    p(
        "gt",
        "deg",
        "tablet rotation about z (only t1t + gt matters)",
    ),
    p("xp", "mm", "pen tip x in the hand frame"),
    p("yp", "mm", "pen tip y in the hand frame"),
];

impl Model {
    /// The six-DoF model.
    pub const HTM: Model = Model {
        kind: ModelKind::Htm,
        dh_compat: false,
    };

    /// The model's parameters in vector order.
    pub fn params(&self) -> &'static [ParamInfo] {
        match self.kind {
            ModelKind::Htm => &HTM_PARAMS,
            ModelKind::Dh => &DH_PARAMS,
            ModelKind::HtmDepth => &HTM_DEPTH_PARAMS,
        }
    }

    /// Number of parameters.
    pub fn dim(&self) -> usize {
        self.params().len()
    }

    /// Pairs of parameters that enter the model only through their sum
    /// (DH's γc with θ1c, γt with θ1t): along their difference nothing
    /// changes, so a local polish moves their sum
    /// ([`super::polish::irls_lm_summed`]).
    pub fn summed_with(&self) -> &'static [(usize, usize)] {
        match self.kind {
            ModelKind::Dh => &[(4, 0), (9, 5)],
            ModelKind::Htm | ModelKind::HtmDepth => &[],
        }
    }

    /// The planar kinematics that parameter vector `p` implies, with the hand at
    /// `capture` when the image was taken. `p` must have [`Model::dim`] entries.
    #[inline]
    pub fn kinematics(&self, capture: &Capture, p: &[f64]) -> Kinematics {
        match self.kind {
            ModelKind::Htm => htm_kinematics(capture, p),
            ModelKind::Dh => dh_kinematics(capture, p, self.dh_compat),
            ModelKind::HtmDepth => {
                // A depth scale s multiplies t_i, so it scales the camera block.
                let mut k = htm_kinematics(capture, p);
                for row in &mut k.camera {
                    for v in row.iter_mut() {
                        *v *= p[12];
                    }
                }
                k
            }
        }
    }
}

/// The capture pose as the models need it: the hand rotation (row-major) and the
/// hand's x, y in the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Capture {
    /// Base→hand rotation at the capture pose, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Hand position x, y at the capture pose, mm.
    pub xy: [f64; 2],
}

/// One landmark, prepared for the fitness: everything in mm in the frames the
/// model uses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// Landmark id (as in the dataset).
    pub id: u32,
    /// The camera-frame point t_i deprojected from (u, v, depth), mm (Eq. 3).
    pub camera_point: [f64; 3],
    /// The landmark on the page, mm (CSS px × k).
    pub page_mm: [f64; 2],
    /// The tablet's touch offset (touch − landmark), mm on the page.
    pub delta_mm: [f64; 2],
    /// Hand position x, y at the touch, mm.
    pub hand_xy: [f64; 2],
    /// The touch pose's hand rotation, top-left 2×2 block (row-major): the pen
    /// offset is this times (xp, yp) (the pen tip's z is not observable).
    pub hand_rotation: [[f64; 2]; 2],
}

/// The prepared observations of one dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Problem {
    /// The capture pose.
    pub capture: Capture,
    /// The landmarks in dataset order.
    pub observations: Vec<Observation>,
    /// mm per CSS px on the tablet (k of Eq. 9).
    pub mm_per_css_px: f64,
    /// Index of the centre landmark (stage 2's affine centre: the landmark
    /// nearest the layout's centroid; m = 4 on the paper's grid).
    pub centre: usize,
}

/// The planar kinematics of one parameter vector: the base-frame x, y of camera
/// points, page points and pen offsets are affine maps given by these matrices.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Kinematics {
    /// Rows x, y of base←camera rotation at the capture pose.
    pub camera: [[f64; 3]; 2],
    /// Base x, y of the camera origin at the capture pose, mm.
    pub camera_origin: [f64; 2],
    /// Rows x, y, columns x, y of the base←tablet rotation.
    pub tablet: [[f64; 2]; 2],
    /// Base x, y of the page origin, mm.
    pub tablet_origin: [f64; 2],
    /// Pen tip (xp, yp) in the hand frame, mm.
    pub pen: [f64; 2],
    /// Extra shift subtracted from compensated hand positions (the DH
    /// compatibility quirk; zero otherwise), mm.
    pub touch_shift: [f64; 2],
}

impl Kinematics {
    /// Base x, y of a camera-frame point seen at the capture pose (x^bi).
    #[inline(always)]
    pub fn camera_to_base(&self, t: [f64; 3]) -> [f64; 2] {
        let m = &self.camera;
        [
            m[0][0] * t[0] + m[0][1] * t[1] + m[0][2] * t[2] + self.camera_origin[0],
            m[1][0] * t[0] + m[1][1] * t[1] + m[1][2] * t[2] + self.camera_origin[1],
        ]
    }

    /// Base x, y of a page point given in mm (x^bt).
    #[inline(always)]
    pub fn page_to_base(&self, p: [f64; 2]) -> [f64; 2] {
        affine_2d(&self.tablet, &self.tablet_origin, p)
    }

    /// A page direction (mm) in the base frame, without translation.
    #[inline(always)]
    pub fn rotate_page(&self, d: [f64; 2]) -> [f64; 2] {
        let t = &self.tablet;
        [
            t[0][0] * d[0] + t[0][1] * d[1],
            t[1][0] * d[0] + t[1][1] * d[1],
        ]
    }

    /// The pen offset (x', y') for a hand rotation block (Eqs. 6–8 generalised).
    #[inline(always)]
    pub fn pen_offset(&self, hand_rotation: &[[f64; 2]; 2]) -> [f64; 2] {
        let r = hand_rotation;
        [
            r[0][0] * self.pen[0] + r[0][1] * self.pen[1],
            r[1][0] * self.pen[0] + r[1][1] * self.pen[1],
        ]
    }

    /// The touch-compensated hand position x^r' (Eq. 20).
    #[inline(always)]
    pub fn compensated_hand(&self, hand_xy: [f64; 2], delta_mm: [f64; 2]) -> [f64; 2] {
        let d = self.rotate_page(delta_mm);
        [
            hand_xy[0] - d[0] - self.touch_shift[0],
            hand_xy[1] - d[1] - self.touch_shift[1],
        ]
    }

    /// The hand position (stage 1) that puts the pen on a camera-frame point with
    /// the hand rotation block `hand_rotation`: x^bi − x'.
    #[inline(always)]
    pub fn hand_target(&self, t: [f64; 3], hand_rotation: &[[f64; 2]; 2]) -> [f64; 2] {
        let b = self.camera_to_base(t);
        let o = self.pen_offset(hand_rotation);
        [b[0] - o[0], b[1] - o[1]]
    }
}

/// The stage-1 (or stage-2) fitness split: f1 (camera vs tablet), f2 (hand vs
/// compensated touch) and their sum, mean distances in mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Score {
    /// mean |x^bi − x^bt|, mm.
    pub f1: f64,
    /// mean |x^bi' − x^r'|, mm.
    pub f2: f64,
    /// f1 + f2, mm.
    pub total: f64,
}

/// Per-landmark stage-1 detail.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Residual {
    /// Landmark id.
    pub id: u32,
    /// x^bi: where the camera says the landmark is, base mm.
    pub camera_xy: [f64; 2],
    /// x^bt: where the tablet model says it is, base mm.
    pub tablet_xy: [f64; 2],
    /// x^bi': the hand position predicted to touch it, base mm.
    pub predicted_hand_xy: [f64; 2],
    /// x^r': the recorded hand position corrected by the tablet's touch offset, mm.
    pub compensated_hand_xy: [f64; 2],
    /// |x^bi − x^bt|, mm (f1's term).
    pub camera_tablet_mm: f64,
    /// |x^bi' − x^r'|, mm (f2's term: the predicted touching error).
    pub hand_mm: f64,
    /// `camera_tablet_mm` in tablet CSS px.
    pub camera_tablet_px: f64,
    /// `hand_mm` in tablet CSS px.
    pub hand_px: f64,
}

#[inline(always)]
fn norm2(x: f64, y: f64) -> f64 {
    (x * x + y * y).sqrt()
}

impl Problem {
    /// Number of landmarks.
    pub fn len(&self) -> usize {
        self.observations.len()
    }

    /// True without landmarks.
    pub fn is_empty(&self) -> bool {
        self.observations.is_empty()
    }

    /// The stage-1 fitness of `params` (the optimiser's hot path).
    #[inline]
    pub fn score(&self, model: &Model, params: &[f64]) -> Score {
        let k = model.kinematics(&self.capture, params);
        let (mut f1, mut f2) = (0.0, 0.0);
        for o in &self.observations {
            let bi = k.camera_to_base(o.camera_point);
            let bt = k.page_to_base(o.page_mm);
            let r = k.compensated_hand(o.hand_xy, o.delta_mm);
            let pen = k.pen_offset(&o.hand_rotation);
            f1 += norm2(bi[0] - bt[0], bi[1] - bt[1]);
            f2 += norm2(bi[0] - pen[0] - r[0], bi[1] - pen[1] - r[1]);
        }
        let n = self.observations.len() as f64;
        Score {
            f1: f1 / n,
            f2: f2 / n,
            total: (f1 + f2) / n,
        }
    }

    /// The 2-D residual vectors behind F¹ (x^bi − x^bt, then x^bi' − x^r' for
    /// each landmark), for the least-distance polish: F¹ = Σ |r| / len().
    pub fn pair_residuals(&self, model: &Model, params: &[f64], out: &mut Vec<[f64; 2]>) {
        let k = model.kinematics(&self.capture, params);
        out.clear();
        for o in &self.observations {
            let bi = k.camera_to_base(o.camera_point);
            let bt = k.page_to_base(o.page_mm);
            let r = k.compensated_hand(o.hand_xy, o.delta_mm);
            let pen = k.pen_offset(&o.hand_rotation);
            out.push([bi[0] - bt[0], bi[1] - bt[1]]);
            out.push([bi[0] - pen[0] - r[0], bi[1] - pen[1] - r[1]]);
        }
    }

    /// Per-landmark residuals of `params`.
    pub fn residuals(&self, model: &Model, params: &[f64]) -> Vec<Residual> {
        let k = model.kinematics(&self.capture, params);
        self.observations
            .iter()
            .map(|o| {
                let bi = k.camera_to_base(o.camera_point);
                let bt = k.page_to_base(o.page_mm);
                let r = k.compensated_hand(o.hand_xy, o.delta_mm);
                let h = k.hand_target(o.camera_point, &o.hand_rotation);
                let camera_tablet_mm = norm2(bi[0] - bt[0], bi[1] - bt[1]);
                let hand_mm = norm2(h[0] - r[0], h[1] - r[1]);
                Residual {
                    id: o.id,
                    camera_xy: bi,
                    tablet_xy: bt,
                    predicted_hand_xy: h,
                    compensated_hand_xy: r,
                    camera_tablet_mm,
                    hand_mm,
                    camera_tablet_px: camera_tablet_mm / self.mm_per_css_px,
                    hand_px: hand_mm / self.mm_per_css_px,
                }
            })
            .collect()
    }
}

/// R = Rz(z)·Ry(y)·Rx(x) from the (sin, cos) of each angle.
#[inline(always)]
fn rzyx((sz, cz): (f64, f64), (sy, cy): (f64, f64), (sx, cx): (f64, f64)) -> [[f64; 3]; 3] {
    [
        [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
        [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
        [-sy, cy * sx, cy * cx],
    ]
}

/// Rows x, y of `a · b`.
#[inline(always)]
fn top_rows(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 2] {
    let mut m = [[0.0; 3]; 2];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    m
}

#[inline(always)]
fn neg((s, c): (f64, f64)) -> (f64, f64) {
    // sin(a + 180) = −sin a, cos(a + 180) = −cos a.
    (-s, -c)
}

#[inline(always)]
fn htm_kinematics(cap: &Capture, p: &[f64]) -> Kinematics {
    let [xc, yc, ac, bc, gc, xp, yp, at, bt, gt, xt, yt] = p[..12] else {
        unreachable!("slice of 12")
    };
    let rc = rzyx(sincos_deg(gc), neg(sincos_deg(bc)), neg(sincos_deg(ac)));
    let rt = rzyx(sincos_deg(gt), sincos_deg(bt), neg(sincos_deg(at)));
    let h = &cap.rotation;
    Kinematics {
        camera: top_rows(h, &rc),
        camera_origin: [
            h[0][0] * xc + h[0][1] * yc + cap.xy[0],
            h[1][0] * xc + h[1][1] * yc + cap.xy[1],
        ],
        tablet: [[rt[0][0], rt[0][1]], [rt[1][0], rt[1][1]]],
        tablet_origin: [xt, yt],
        pen: [xp, yp],
        touch_shift: [0.0, 0.0],
    }
}

#[inline(always)]
fn dh_kinematics(cap: &Capture, p: &[f64], compat: bool) -> Kinematics {
    let [t1c, a1c, ac, bc, gc, t1t, a1t, at, bt, gt, xp, yp] = p[..12] else {
        unreachable!("slice of 12")
    };
    // Rz(90 + t1c)·Rz(90 + gc) = Rz(180 + t1c + gc).
    let rc = rzyx(neg(sincos_deg(t1c + gc)), sincos_deg(bc), sincos_deg(ac));
    // Rx(180)·Rz(t1t + gt)·Ry(bt)·Rx(at): Rx(180) negates rows y and z.
    let rt = rzyx(sincos_deg(t1t + gt), sincos_deg(bt), sincos_deg(at));
    let h = &cap.rotation;
    Kinematics {
        camera: top_rows(h, &rc),
        camera_origin: [h[0][0] * a1c + cap.xy[0], h[1][0] * a1c + cap.xy[1]],
        tablet: [[rt[0][0], rt[0][1]], [-rt[1][0], -rt[1][1]]],
        tablet_origin: [a1t, 0.0],
        pen: [xp, yp],
        touch_shift: if compat { [a1t, 0.0] } else { [0.0, 0.0] },
    }
}
