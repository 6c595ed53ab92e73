//! The 3-D model, beside the paper's planar ones: the camera's full
//! pose on the hand (six DoF), the pen tip in the hand (x, y, z) and the
//! tablet's full pose in the base (six DoF), fitted to every capture and every
//! touch of a version-2 dataset by weighted least squares (maximum likelihood
//! under Gaussian noise) with noise levels estimated from the data and a Huber
//! weight against a bad sample. A calibration valid from any hand pose:
//! [`RigidParams::target`] aims from an image taken anywhere. Pure.
//!
//! Residuals, both in 3-D:
//! - a **camera point**: the landmark's page point on the tablet plane against
//!   the point back-projected from (u, v, depth) as seen from that capture's
//!   hand pose, in the camera frame, split into the component along the
//!   viewing ray (depth noise, σ = σ_depth·|ray|) and the two across it (pixel
//!   noise, σ = σ_px·depth/f);
//! - a **touch**: the pen tip at the touch's hand pose against the contact
//!   point on the screen plane, in the tablet frame, split into the two
//!   components in the screen (digitiser and arm) and the one along its normal
//!   (trigger height and arm).
//!
//! Each group's σ is re-estimated from the residuals (1.4826·MAD) between
//! Levenberg–Marquardt solves, so no group's noise leaks into another's
//! parameters; a sample whose whitened residual exceeds [`HUBER_K`] is
//! down-weighted (Huber), so one bad sample neither drags the fit nor inflates
//! the noise estimates.
//!
//! The search starts from the planar six-DoF fit of the first capture
//! ([`RigidParams::from_planar`]), with the tablet's tilt taken both ways (the
//! planar model cannot tell its sign).
//!
//! **Gauge.** When every hand pose (captures and touches) has the same z axis
//! (all look straight down, a four-axis arm), moving the camera and the pen
//! along the hand's axis and the tablet along the base's z together changes no
//! residual: the camera's z on the hand is then held at 0 and the fit says so
//! ([`RigidFit::gauge`]). What a target needs, the pen's height relative to the
//! camera and the tablet's relative to both, is still fitted.
//!
//! Long because the problem, its parameterisation and the fit share the
//! private state and weight types (`State`, `Weights`) and their invariants.

use nalgebra::{
    DMatrix, DVector, Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use serde::{Deserialize, Serialize};

use super::robust::robust_sigma;
use super::touch_start;
use crate::dataset::v2::DatasetV2;
use crate::geometry::{DensoPose, Intrinsics};

/// Hand poses whose z axes all lie within this angle of the first one's leave
/// the height gauge open, degrees.
pub const GAUGE_TILT_DEG: f64 = 0.5;

pub use super::robust::HUBER_K;

/// Rounds of (LM solve, re-estimate the noise and the weights).
const ROUNDS: usize = 5;

/// Most Levenberg–Marquardt iterations per solve.
const MAX_ITERATIONS: usize = 100;

/// The 3-D model's parameters: the three rigid relations of the cell.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidParams {
    /// The camera (optical frame: x right, y down, z forward) in the hand
    /// frame, hand→camera, as a DENSO-style pose (mm, degrees).
    pub hand_to_camera: DensoPose,
    /// The pen tip in the hand frame, mm.
    pub pen_tip: [f64; 3],
    /// The tablet page's frame in the base frame (origin at the page's
    /// top-left, x right, y down, z into the screen), base→tablet.
    pub base_to_tablet: DensoPose,
}

/// The noise levels of the four residual groups, as estimated from the data
/// (1σ per axis).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseLevels {
    /// Blob centre, px (the camera point's error across the viewing ray).
    pub pixel: f64,
    /// Depth, mm (the camera point's error along the viewing ray).
    pub depth_mm: f64,
    /// A touch's error in the screen plane (digitiser and arm), mm.
    pub touch_plane_mm: f64,
    /// A touch's error along the screen's normal (trigger height and arm), mm.
    pub touch_normal_mm: f64,
}

impl NoiseLevels {
    /// Where the estimate starts: about what a RealSense, a tablet and an
    /// arm give.
    pub const START: NoiseLevels = NoiseLevels {
        pixel: 0.3,
        depth_mm: 0.5,
        touch_plane_mm: 0.1,
        touch_normal_mm: 0.1,
    };
}

/// A sample the robust weight set aside (whitened residual beyond
/// [`HUBER_K`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Downweighted {
    /// The dataset path of the sample, e.g. `captures[1].landmarks[4]` or
    /// `touches[3]`.
    pub at: String,
    /// Its whitened residual (σ units).
    pub sigmas: f64,
    /// The weight it kept (0–1).
    pub weight: f64,
}

/// Root-mean-square residuals of the fit, mm (3-D distances).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Residuals3d {
    /// Camera points: back-projected point to its page point.
    pub camera_rms_mm: f64,
    /// Touches: pen tip to the contact point on the screen.
    pub touch_rms_mm: f64,
    /// Touches in the screen plane only.
    pub touch_plane_rms_mm: f64,
}

/// A fit of the 3-D model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigidFit {
    /// The fitted parameters.
    pub params: RigidParams,
    /// The noise levels estimated from the data.
    pub noise: NoiseLevels,
    /// When the height gauge was open and how it was fixed (see the module
    /// doc); `None` when the poses pin every parameter.
    pub gauge: Option<String>,
    /// RMS residuals.
    pub residuals: Residuals3d,
    /// Samples the robust weight set aside.
    pub downweighted: Vec<Downweighted>,
    /// Camera points and touches used.
    pub counts: [usize; 2],
    /// Levenberg–Marquardt iterations over all rounds.
    pub iterations: usize,
    /// The weighted cost at the end (Σ w·(r/σ)²).
    pub cost: f64,
}

/// Why the 3-D model cannot be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigidError {
    /// The planar start could not be fitted.
    #[error("the planar start: {0}")]
    Start(String),
    /// The solve did not give finite numbers.
    #[error("the 3-D fit diverged (non-finite parameters)")]
    Diverged,
}

/// One camera point: which capture, the hand there, the page point (mm on the
/// tablet plane) and the back-projected camera-frame point.
#[derive(Debug, Clone, Copy)]
struct CameraObs {
    hand: Isometry3<f64>,
    page_mm: Point3<f64>,
    point: Point3<f64>,
    /// Unit viewing ray and two unit vectors across it.
    frame: [Vector3<f64>; 3],
    /// |ray| with the ray's z = 1 (depth noise to along-ray distance).
    ray_len: f64,
    /// depth / f (pixel noise to across-ray distance), mm per px.
    mm_per_px: f64,
}

/// One touch: the hand at contact and the contact point (mm on the plane).
#[derive(Debug, Clone, Copy)]
struct TouchObs {
    hand: Isometry3<f64>,
    contact_mm: Point3<f64>,
}

/// The observations of a dataset, prepared for the residuals.
#[derive(Debug, Clone)]
pub struct Problem3d {
    cameras: Vec<CameraObs>,
    camera_at: Vec<String>,
    touches: Vec<TouchObs>,
    /// True when every hand pose has the same z axis (the gauge is open).
    pub gauge_open: bool,
}

/// The model's state during the solve.
#[derive(Debug, Clone, Copy, PartialEq)]
struct State {
    camera: Isometry3<f64>,
    pen: Vector3<f64>,
    tablet: Isometry3<f64>,
}

/// Parameter count: camera (3 translation, 3 rotation), pen (3), tablet (3, 3).
pub const N_PARAMS: usize = 15;

/// The parameters in the solve's (and [`Problem3d::covariance`]'s) order.
pub const PARAMETER_NAMES: [&str; N_PARAMS] = [
    "camera x",
    "camera y",
    "camera z",
    "camera rotation about x",
    "camera rotation about y",
    "camera rotation about z",
    "pen x",
    "pen y",
    "pen z",
    "tablet x",
    "tablet y",
    "tablet z",
    "tablet rotation about x",
    "tablet rotation about y",
    "tablet rotation about z",
];
/// Index of the camera's z on the hand (the gauge).
pub const CAMERA_Z: usize = 2;

impl State {
    fn of(p: &RigidParams) -> State {
        State {
            camera: p.hand_to_camera.to_isometry(),
            pen: Vector3::from(p.pen_tip),
            tablet: p.base_to_tablet.to_isometry(),
        }
    }

    fn params(&self) -> RigidParams {
        let v = self.pen;
        RigidParams {
            hand_to_camera: DensoPose::from_isometry(&self.camera),
            pen_tip: [v.x, v.y, v.z],
            base_to_tablet: DensoPose::from_isometry(&self.tablet),
        }
    }

    /// The state moved by `d` (translations added, rotations applied on the
    /// left as rotation vectors, radians).
    fn moved(&self, d: &[f64]) -> State {
        let step = |iso: &Isometry3<f64>, t: &[f64], r: &[f64]| {
            let rot =
                UnitQuaternion::from_scaled_axis(Vector3::new(r[0], r[1], r[2])) * iso.rotation;
            Isometry3::from_parts(
                Translation3::from(iso.translation.vector + Vector3::new(t[0], t[1], t[2])),
                rot,
            )
        };
        State {
            camera: step(&self.camera, &d[0..3], &d[3..6]),
            pen: self.pen + Vector3::new(d[6], d[7], d[8]),
            tablet: step(&self.tablet, &d[9..12], &d[12..15]),
        }
    }

    fn is_finite(&self) -> bool {
        let h = self.camera.to_homogeneous();
        let t = self.tablet.to_homogeneous();
        h.iter()
            .chain(t.iter())
            .chain(self.pen.iter())
            .all(|v| v.is_finite())
    }
}

impl Problem3d {
    /// The observations of `ds`: every landmark of every capture, every touch.
    pub fn new(ds: &DatasetV2) -> Problem3d {
        let k = ds.screen.mm_per_css_px();
        let f = 0.5 * (ds.intrinsics.fx + ds.intrinsics.fy);
        let mut cameras = Vec::new();
        let mut camera_at = Vec::new();
        for (c, capture) in ds.captures.iter().enumerate() {
            let hand = capture.hand.to_isometry();
            for (j, l) in capture.landmarks.iter().enumerate() {
                let point = ds.intrinsics.deproject(l.image.u, l.image.v, l.depth_mm);
                let ray = point.coords / l.depth_mm;
                let n = ray.normalize();
                let a = Vector3::y().cross(&n).normalize();
                let b = n.cross(&a);
                cameras.push(CameraObs {
                    hand,
                    page_mm: Point3::new(k * l.page.x, k * l.page.y, 0.0),
                    point,
                    frame: [n, a, b],
                    ray_len: ray.norm(),
                    mm_per_px: l.depth_mm / f,
                });
                camera_at.push(format!("captures[{c}].landmarks[{j}]"));
            }
        }
        let touches: Vec<TouchObs> = ds
            .touches
            .iter()
            .map(|t| TouchObs {
                hand: t.hand.to_isometry(),
                contact_mm: Point3::new(k * t.contact.x, k * t.contact.y, 0.0),
            })
            .collect();
        let axes: Vec<Vector3<f64>> = cameras
            .iter()
            .map(|c| c.hand)
            .chain(touches.iter().map(|t| t.hand))
            .map(|h| h.rotation * Vector3::z())
            .collect();
        let gauge_open = axes
            .iter()
            .all(|a| a.angle(&axes[0]).to_degrees() <= GAUGE_TILT_DEG);
        Problem3d {
            cameras,
            camera_at,
            touches,
            gauge_open,
        }
    }

    /// Camera residual in the camera frame, split along/across the ray, mm.
    fn camera_residual(o: &CameraObs, s: &State) -> [f64; 3] {
        let base_to_camera = o.hand * s.camera;
        let seen = base_to_camera.inverse_transform_point(&(s.tablet * o.page_mm));
        let e = o.point - seen;
        [e.dot(&o.frame[0]), e.dot(&o.frame[1]), e.dot(&o.frame[2])]
    }

    /// Touch residual in the tablet frame (x, y in the screen, z its normal),
    /// mm.
    fn touch_residual(o: &TouchObs, s: &State) -> [f64; 3] {
        let tip = o.hand * Point3::from(s.pen);
        let e = s.tablet.inverse_transform_point(&tip) - o.contact_mm;
        [e.x, e.y, e.z]
    }

    /// The whitened, weighted residual vector.
    fn residuals(&self, s: &State, noise: &NoiseLevels, w: &Weights, out: &mut Vec<f64>) {
        out.clear();
        for (o, wi) in self.cameras.iter().zip(&w.camera) {
            let [along, a, b] = Self::camera_residual(o, s);
            let (sa, sx) = (noise.depth_mm * o.ray_len, noise.pixel * o.mm_per_px);
            let r = wi.sqrt();
            out.extend([r * along / sa, r * a / sx, r * b / sx]);
        }
        for (o, wi) in self.touches.iter().zip(&w.touch) {
            let [x, y, z] = Self::touch_residual(o, s);
            let r = wi.sqrt();
            out.extend([
                r * x / noise.touch_plane_mm,
                r * y / noise.touch_plane_mm,
                r * z / noise.touch_normal_mm,
            ]);
        }
    }

    /// Levenberg–Marquardt on the whitened residuals, `free` parameters
    /// only. Returns the state, its cost and the iterations used.
    fn solve(
        &self,
        start: State,
        noise: &NoiseLevels,
        w: &Weights,
        free: &[usize],
    ) -> (State, f64, usize) {
        let mut s = start;
        let mut r = Vec::new();
        self.residuals(&s, noise, w, &mut r);
        let mut cost: f64 = r.iter().map(|v| v * v).sum();
        let mut lambda = 1e-3;
        let n = free.len();
        let mut iterations = 0;
        let mut rh = Vec::with_capacity(r.len());
        for _ in 0..MAX_ITERATIONS {
            iterations += 1;
            let j = self.jacobian(&s, &r, noise, w, free, &mut rh);
            let rv = DVector::from_column_slice(&r);
            let jtj = j.transpose() * &j;
            let g = j.transpose() * rv;
            let mut improved = false;
            for _ in 0..12 {
                let mut a = jtj.clone();
                for i in 0..n {
                    a[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
                }
                let Some(chol) = a.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let step = chol.solve(&(-&g));
                let mut d = [0.0; N_PARAMS];
                for (col, &p) in free.iter().enumerate() {
                    d[p] = step[col];
                }
                let trial = s.moved(&d);
                self.residuals(&trial, noise, w, &mut rh);
                let c: f64 = rh.iter().map(|v| v * v).sum();
                if c.is_finite() && c <= cost {
                    let gain = cost - c;
                    s = trial;
                    std::mem::swap(&mut r, &mut rh);
                    let done = gain <= 1e-12 * cost.max(1e-300) || step.norm() < 1e-12;
                    cost = c;
                    lambda = (lambda / 3.0).max(1e-12);
                    improved = !done;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        (s, cost, iterations)
    }

    /// The forward-difference Jacobian of the whitened residuals `r` at `s`
    /// by the `free` parameters (`scratch`: a buffer for the moved
    /// residuals).
    fn jacobian(
        &self,
        s: &State,
        r: &[f64],
        noise: &NoiseLevels,
        w: &Weights,
        free: &[usize],
        scratch: &mut Vec<f64>,
    ) -> DMatrix<f64> {
        let mut j = DMatrix::<f64>::zeros(r.len(), free.len());
        for (col, &p) in free.iter().enumerate() {
            let h = 1e-6;
            let mut d = [0.0; N_PARAMS];
            d[p] = h;
            self.residuals(&s.moved(&d), noise, w, scratch);
            for (row, (a, b)) in scratch.iter().zip(r).enumerate() {
                j[(row, col)] = (a - b) / h;
            }
        }
        j
    }

    /// The parameters' covariance at `fit` (Gauss–Newton: (JᵀJ)⁻¹ of the
    /// whitened residuals with the fit's robust weights, which carry the
    /// estimated noise), in the solve's coordinates, [`PARAMETER_NAMES`]
    /// order: translations mm, rotations as rotation vectors applied on the
    /// left, radians. The gauge's row and column are zero when the fit held
    /// it. `None` when JᵀJ is singular (the data leave a direction unseen).
    pub fn covariance(&self, fit: &RigidFit) -> Option<DMatrix<f64>> {
        self.normal(fit).map(|n| n.covariance)
    }

    /// [`Problem3d::covariance`] and the touches' leverage from one
    /// Jacobian and one inverse. `None` when JᵀJ is singular.
    pub fn normal(&self, fit: &RigidFit) -> Option<Normal> {
        let s = State::of(&fit.params);
        let weights = Weights::huber(&self.whitened_norms(&s, &fit.noise));
        let free: Vec<usize> = (0..N_PARAMS)
            .filter(|&i| !(fit.gauge.is_some() && i == CAMERA_Z))
            .collect();
        let mut r = Vec::new();
        self.residuals(&s, &fit.noise, &weights, &mut r);
        let j = self.jacobian(&s, &r, &fit.noise, &weights, &free, &mut Vec::new());
        let inv = (j.transpose() * &j).try_inverse()?;
        let mut covariance = DMatrix::<f64>::zeros(N_PARAMS, N_PARAMS);
        for (a, &pa) in free.iter().enumerate() {
            for (b, &pb) in free.iter().enumerate() {
                covariance[(pa, pb)] = inv[(a, b)];
            }
        }
        if !covariance.iter().all(|v| v.is_finite()) {
            return None;
        }
        // The touches' in-plane rows: x and y of each touch's three.
        let first = 3 * self.cameras.len();
        let rows: Vec<usize> = (0..self.touches.len())
            .flat_map(|t| [first + 3 * t, first + 3 * t + 1])
            .collect();
        let h: f64 = rows
            .iter()
            .map(|&row| {
                let g = j.row(row);
                (g * &inv * g.transpose())[(0, 0)]
            })
            .sum();
        let touch_plane_leverage =
            Some(h / rows.len().max(1) as f64).filter(|h| !rows.is_empty() && h.is_finite());
        Some(Normal {
            covariance,
            touch_plane_leverage,
        })
    }

    /// In-plane errors at `params` in its tablet's page frame, mm (x, y):
    /// for each camera point, where the camera chain puts the landmark minus
    /// where the page drew it; for each touch, where the pen chain puts the
    /// tip minus the contact the tablet measured. A target aimed at a seen
    /// landmark lands off by the camera point's error minus the touch's at
    /// the hand pose it is touched from.
    pub fn plane_errors(&self, params: &RigidParams) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
        let s = State::of(params);
        let cam = self
            .cameras
            .iter()
            .map(|o| {
                let seen = s
                    .tablet
                    .inverse_transform_point(&(o.hand * s.camera * o.point));
                [seen.x - o.page_mm.x, seen.y - o.page_mm.y]
            })
            .collect();
        let touch = self
            .touches
            .iter()
            .map(|o| {
                let [x, y, _] = Self::touch_residual(o, &s);
                [x, y]
            })
            .collect();
        (cam, touch)
    }

    /// Camera points and touches.
    pub fn counts(&self) -> [usize; 2] {
        [self.cameras.len(), self.touches.len()]
    }

    /// Per-sample whitened norms at `s` (camera points, then touches).
    fn whitened_norms(&self, s: &State, noise: &NoiseLevels) -> (Vec<f64>, Vec<f64>) {
        let cam = self
            .cameras
            .iter()
            .map(|o| {
                let [along, a, b] = Self::camera_residual(o, s);
                let (sa, sx) = (noise.depth_mm * o.ray_len, noise.pixel * o.mm_per_px);
                ((along / sa).powi(2) + (a / sx).powi(2) + (b / sx).powi(2)).sqrt()
            })
            .collect();
        let touch = self
            .touches
            .iter()
            .map(|o| {
                let [x, y, z] = Self::touch_residual(o, s);
                ((x / noise.touch_plane_mm).powi(2)
                    + (y / noise.touch_plane_mm).powi(2)
                    + (z / noise.touch_normal_mm).powi(2))
                .sqrt()
            })
            .collect();
        (cam, touch)
    }

    /// The noise levels the residuals at `s` show (1.4826·MAD per group,
    /// the down-weighted samples left out).
    fn estimate_noise(&self, s: &State, w: &Weights) -> NoiseLevels {
        let mut along = Vec::new();
        let mut across = Vec::new();
        for (o, &wi) in self.cameras.iter().zip(&w.camera) {
            if wi < 1.0 {
                continue;
            }
            let [a, x, y] = Self::camera_residual(o, s);
            along.push(a / o.ray_len);
            across.push(x / o.mm_per_px);
            across.push(y / o.mm_per_px);
        }
        let mut plane = Vec::new();
        let mut normal = Vec::new();
        for (o, &wi) in self.touches.iter().zip(&w.touch) {
            if wi < 1.0 {
                continue;
            }
            let [x, y, z] = Self::touch_residual(o, s);
            plane.extend([x, y]);
            normal.push(z);
        }
        NoiseLevels {
            pixel: robust_sigma(&mut across),
            depth_mm: robust_sigma(&mut along),
            touch_plane_mm: robust_sigma(&mut plane),
            touch_normal_mm: robust_sigma(&mut normal),
        }
    }
}

/// Per-sample weights (Huber), camera points then touches.
#[derive(Debug, Clone)]
struct Weights {
    camera: Vec<f64>,
    touch: Vec<f64>,
}

impl Weights {
    fn ones(p: &Problem3d) -> Weights {
        Weights {
            camera: vec![1.0; p.cameras.len()],
            touch: vec![1.0; p.touches.len()],
        }
    }

    fn huber(norms: &(Vec<f64>, Vec<f64>)) -> Weights {
        let w = |z: &f64| if *z <= HUBER_K { 1.0 } else { HUBER_K / z };
        Weights {
            camera: norms.0.iter().map(w).collect(),
            touch: norms.1.iter().map(w).collect(),
        }
    }
}

impl RigidParams {
    /// The 3-D start from a planar six-DoF fit of the first capture (the
    /// HTM model's vector: xc, yc, αc, βc, γc, xp, yp, αt, βt, γt, xt, yt),
    /// completed by what the planar model drops: the camera's z on the hand
    /// (0), the tablet's height (from the first capture's depths) and the
    /// pen's z (from the touches, linear least squares).
    pub fn from_planar(v: &[f64; 12], ds: &DatasetV2) -> RigidParams {
        let [xc, yc, ac, bc, gc, xp, yp, at, bt, gt, xt, yt] = *v;
        let mut p = RigidParams {
            hand_to_camera: DensoPose::new(xc, yc, 0.0, ac + 180.0, bc + 180.0, gc),
            pen_tip: [xp, yp, 0.0],
            base_to_tablet: DensoPose::new(xt, yt, 0.0, at + 180.0, bt, gt),
        };
        let k = ds.screen.mm_per_css_px();
        // Tablet height: the mean base-z gap between the seen points and the
        // plane through the page points at z = 0.
        let tablet = p.base_to_tablet.to_isometry();
        let camera = p.hand_to_camera.to_isometry();
        let first = &ds.captures[0];
        let hand = first.hand.to_isometry();
        let gaps: Vec<f64> = first
            .landmarks
            .iter()
            .map(|l| {
                let seen =
                    hand * camera * ds.intrinsics.deproject(l.image.u, l.image.v, l.depth_mm);
                seen.z - (tablet * Point3::new(k * l.page.x, k * l.page.y, 0.0)).z
            })
            .collect();
        p.base_to_tablet.z = gaps.iter().sum::<f64>() / gaps.len().max(1) as f64;
        // Pen z: each touch puts the tip on the plane at its contact.
        let tablet = p.base_to_tablet.to_isometry();
        let (mut num, mut den) = (0.0, 0.0);
        for t in &ds.touches {
            let h = t.hand.to_isometry();
            let normal = tablet.rotation * Vector3::z();
            let contact = tablet * Point3::new(k * t.contact.x, k * t.contact.y, 0.0);
            let a = normal.dot(&(h.rotation * Vector3::z()));
            let b = normal.dot(&(contact - h * Point3::new(xp, yp, 0.0)));
            num += a * b;
            den += a * a;
        }
        if den > 0.0 {
            p.pen_tip[2] = num / den;
        }
        p
    }

    /// The base-frame point seen at pixel (u, v) with depth `depth` mm in an
    /// image taken with the hand at `image_pose`.
    pub fn seen_point(
        &self,
        intrinsics: &Intrinsics,
        image_pose: &DensoPose,
        [u, v]: [f64; 2],
        depth: f64,
    ) -> Point3<f64> {
        image_pose.to_isometry()
            * self.hand_to_camera.to_isometry()
            * intrinsics.deproject(u, v, depth)
    }

    /// The hand pose with DENSO orientation `[rx, ry, rz]` that puts the pen
    /// tip on the base-frame point `p`.
    pub fn hand_pose_for_tip(&self, p: &Point3<f64>, [rx, ry, rz]: [f64; 3]) -> DensoPose {
        let r: Rotation3<f64> = DensoPose::new(0.0, 0.0, 0.0, rx, ry, rz).rotation();
        let hand = p - r * Vector3::from(self.pen_tip);
        DensoPose::new(hand.x, hand.y, hand.z, rx, ry, rz)
    }

    /// The hand pose (orientation `[rx, ry, rz]`) that puts the pen tip on
    /// the point seen at (u, v) with `depth` from `image_pose`.
    pub fn target(
        &self,
        intrinsics: &Intrinsics,
        image_pose: &DensoPose,
        uv: [f64; 2],
        depth: f64,
        orientation: [f64; 3],
    ) -> DensoPose {
        self.hand_pose_for_tip(
            &self.seen_point(intrinsics, image_pose, uv, depth),
            orientation,
        )
    }

    /// How far the pen tip may land from a target's point, from the
    /// parameters' covariance `cov` ([`Problem3d::covariance`]) and the
    /// sighting's own noise (`noise`, as estimated): the camera-frame `point`
    /// seen from `image_pose`, touched with the hand at `orientation`. The
    /// tablet's parameters do not enter (the pen goes to the point seen); the
    /// fitted tablet gives the screen's plane to split the error by.
    pub fn target_uncertainty(
        &self,
        cov: &DMatrix<f64>,
        noise: &NoiseLevels,
        intrinsics: &Intrinsics,
        image_pose: &DensoPose,
        point: &Point3<f64>,
        [rx, ry, rz]: [f64; 3],
    ) -> TargetUncertainty {
        let s0 = State::of(self);
        let image = image_pose.to_isometry();
        let hand: Rotation3<f64> = DensoPose::new(0.0, 0.0, 0.0, rx, ry, rz).rotation();
        // Where the tip lands when the target is made with `s` and the pen
        // is where `self` has it: the seen point plus the pen's difference.
        let tip = |s: &State| (image * s.camera * point) + hand * (s0.pen - s.pen);
        let mut j = nalgebra::Matrix3xX::<f64>::zeros(N_PARAMS);
        for col in 0..N_PARAMS {
            let h = 1e-6;
            let mut d = [0.0; N_PARAMS];
            d[col] = h;
            let plus = tip(&s0.moved(&d));
            d[col] = -h;
            let minus = tip(&s0.moved(&d));
            j.set_column(col, &((plus - minus) / (2.0 * h)));
        }
        let params = &j * cov * j.transpose();
        // The sighting: depth noise along the ray, pixel noise across it.
        let n = point.coords.normalize();
        let f = 0.5 * (intrinsics.fx + intrinsics.fy);
        let along = noise.depth_mm * point.coords.norm() / point.z.abs().max(1e-9);
        let across = noise.pixel * point.z.abs() / f;
        let nn = n * n.transpose();
        let camera = nn * along.powi(2) + (nalgebra::Matrix3::identity() - nn) * across.powi(2);
        let r = (image * s0.camera).rotation.to_rotation_matrix();
        let sighting = r.matrix() * camera * r.matrix().transpose();
        let t = s0.tablet.rotation.to_rotation_matrix();
        let in_screen = |c: &nalgebra::Matrix3<f64>| t.matrix().transpose() * c * t.matrix();
        let (p, all) = (in_screen(&params), in_screen(&(params + sighting)));
        TargetUncertainty {
            parameters_mm: (p[(0, 0)] + p[(1, 1)]).max(0.0).sqrt(),
            with_sighting_mm: (all[(0, 0)] + all[(1, 1)]).max(0.0).sqrt(),
            normal_mm: all[(2, 2)].max(0.0).sqrt(),
        }
    }

    /// The base→camera transform with the hand at `hand`.
    pub fn base_to_camera(&self, hand: &DensoPose) -> Isometry3<f64> {
        hand.to_isometry() * self.hand_to_camera.to_isometry()
    }
}

/// What the normal matrix of a fit gives ([`Problem3d::normal`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Normal {
    /// The parameters' covariance ([`Problem3d::covariance`]).
    pub covariance: DMatrix<f64>,
    /// The mean leverage of the touches' in-plane residuals (the diagonal
    /// of J (JᵀJ)⁻¹ Jᵀ over those rows): the share of their noise the fit
    /// absorbs, so that the in-sample noise estimate is √(1 − h) of the true
    /// one. `None` without touches.
    pub touch_plane_leverage: Option<f64>,
}

/// How far the pen tip may land from a 3-D target's point (RMS, 1σ-like),
/// mm: in the screen's plane (what the tablet would measure) and along its
/// normal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TargetUncertainty {
    /// In the screen's plane, from the parameters' uncertainty alone.
    pub parameters_mm: f64,
    /// In the screen's plane, with the sighting's own noise (pixel and depth,
    /// as the fit estimated them) added.
    pub with_sighting_mm: f64,
    /// Along the screen's normal, both together.
    pub normal_mm: f64,
}

/// Fits the 3-D model to `problem` from `start`: both tablet tilts tried
/// with the starting noise levels, then from the better one five rounds of
/// (solve, re-estimate the noise, re-weight).
///
/// # Errors
/// [`RigidError::Diverged`] when the solve leaves finite numbers.
pub fn fit(problem: &Problem3d, start: &RigidParams) -> Result<RigidFit, RigidError> {
    fit_from(problem, start, true)
}

/// [`fit`] from a start already near the optimum (a hold-out refit from the
/// full fit): the tablet's tilt is not tried the other way.
///
/// # Errors
/// As [`fit`].
pub fn refit(problem: &Problem3d, start: &RigidParams) -> Result<RigidFit, RigidError> {
    fit_from(problem, start, false)
}

fn fit_from(
    problem: &Problem3d,
    start: &RigidParams,
    both_tilts: bool,
) -> Result<RigidFit, RigidError> {
    let mut free: Vec<usize> = (0..N_PARAMS).collect();
    let mut start = *start;
    let gauge = if problem.gauge_open {
        free.retain(|&i| i != CAMERA_Z);
        // Keep the differences the start has while the camera's z moves to 0.
        let dz = start.hand_to_camera.z;
        start.hand_to_camera.z = 0.0;
        start.pen_tip[2] -= dz;
        Some(format!(
            "every hand pose looks along the same axis (within {GAUGE_TILT_DEG}°): the camera's z \
             on the hand, the pen's z and the tablet's height move together unseen, so the \
             camera's z is held at 0 and the pen's z and the tablet's height are relative to it \
             (targets from such poses are unaffected; tilted captures pin them)"
        ))
    } else {
        None
    };
    let mut flipped = start;
    flipped.base_to_tablet.rx = 360.0 - start.base_to_tablet.rx;
    flipped.base_to_tablet.ry = -start.base_to_tablet.ry;
    let mut noise = NoiseLevels::START;
    let mut weights = Weights::ones(problem);
    let mut iterations = 0;
    let mut best: Option<(State, f64)> = None;
    let starts = if both_tilts {
        &[start, flipped][..]
    } else {
        &[start][..]
    };
    for &s in starts {
        let (s, c, it) = problem.solve(State::of(&s), &noise, &weights, &free);
        iterations += it;
        if s.is_finite() && best.as_ref().is_none_or(|b| c < b.1) {
            best = Some((s, c));
        }
    }
    let (mut state, mut cost) = best.ok_or(RigidError::Diverged)?;
    for _ in 0..ROUNDS {
        noise = problem.estimate_noise(&state, &weights);
        weights = Weights::huber(&problem.whitened_norms(&state, &noise));
        let (s, c, it) = problem.solve(state, &noise, &weights, &free);
        iterations += it;
        if !s.is_finite() {
            return Err(RigidError::Diverged);
        }
        state = s;
        cost = c;
    }
    let norms = problem.whitened_norms(&state, &noise);
    let downweighted = norms
        .0
        .iter()
        .zip(&problem.camera_at)
        .map(|(z, at)| (z, at.clone()))
        .chain(
            norms
                .1
                .iter()
                .enumerate()
                .map(|(i, z)| (z, format!("touches[{i}]"))),
        )
        .filter(|(z, _)| **z > HUBER_K)
        .map(|(z, at)| Downweighted {
            at,
            sigmas: *z,
            weight: HUBER_K / z,
        })
        .collect();
    Ok(RigidFit {
        params: state.params(),
        noise,
        gauge,
        residuals: residuals_3d(problem, &state),
        downweighted,
        counts: [problem.cameras.len(), problem.touches.len()],
        iterations,
        cost,
    })
}

fn residuals_3d(problem: &Problem3d, s: &State) -> Residuals3d {
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
    let cam: Vec<f64> = problem
        .cameras
        .iter()
        .map(|o| {
            let [a, b, c] = Problem3d::camera_residual(o, s);
            (a * a + b * b + c * c).sqrt()
        })
        .collect();
    let (touch, plane): (Vec<f64>, Vec<f64>) = problem
        .touches
        .iter()
        .map(|o| {
            let [x, y, z] = Problem3d::touch_residual(o, s);
            ((x * x + y * y + z * z).sqrt(), x.hypot(y))
        })
        .unzip();
    Residuals3d {
        camera_rms_mm: rms(&cam),
        touch_rms_mm: rms(&touch),
        touch_plane_rms_mm: rms(&plane),
    }
}

/// The planar start and the 3-D fit of `ds` in one: the paper's six-DoF
/// model (fast settings, stage 1, `seed`) on the first capture, then [`fit`].
///
/// # Errors
/// [`RigidError::Start`] when the planar fit cannot run (too few touched
/// landmarks in the first capture, degenerate bounds), or the 3-D fit's.
pub fn calibrate(ds: &DatasetV2, seed: u64) -> Result<(RigidFit, [f64; 12]), RigidError> {
    use super::{FitSettings, Model, ModelKind};
    let planar = ds.planar().map_err(|e| RigidError::Start(e.to_string()))?;
    let mut s = FitSettings::fast(Model::HTM, seed);
    s.bounds = planar.stage1_bounds(ModelKind::Htm, false);
    s.run_stage2 = false;
    let c = super::calibrate(&planar.problem(), &planar.intrinsics, &s, &mut |_| {
        std::ops::ControlFlow::Continue(())
    })
    .map_err(|e| RigidError::Start(e.to_string()))?;
    let v: [f64; 12] = c
        .stage1
        .vector
        .as_slice()
        .try_into()
        .map_err(|_| RigidError::Start("the planar fit is not six-DoF".into()))?;
    let start = RigidParams::from_planar(&v, ds);
    Ok((fit(&Problem3d::new(ds), &start)?, v))
}

/// [`calibrate`] where the planar start can be fitted (touches aimed at
/// four or more landmarks of the first capture); otherwise the start from
/// the touches alone ([`super::touch_start`]: the robot's automatic
/// touches), then [`fit`]. The planar start's vector comes back when it was
/// used, `None` for the touches' start.
///
/// # Errors
/// [`RigidError::Start`] naming why neither start can be made, or the 3-D
/// fit's.
pub fn calibrate_any(
    ds: &DatasetV2,
    seed: u64,
) -> Result<(RigidFit, Option<[f64; 12]>), RigidError> {
    let planar = match calibrate(ds, seed) {
        Ok((fit, v)) => return Ok((fit, Some(v))),
        Err(RigidError::Start(why)) => why,
        Err(e) => return Err(e),
    };
    let start = touch_start::pen_and_screen(ds).and_then(|(pen, screen)| {
        let camera = touch_start::camera_in_hand(ds, &screen)?;
        Ok(RigidParams {
            hand_to_camera: DensoPose::from_isometry(&camera),
            pen_tip: pen.into(),
            base_to_tablet: DensoPose::from_isometry(&screen),
        })
    });
    let start = start.map_err(|touches| {
        RigidError::Start(format!("{planar}; nor from the touches alone: {touches}"))
    })?;
    Ok((fit(&Problem3d::new(ds), &start)?, None))
}

/// The `format` of a saved 3-D calibration.
pub const CALIBRATION_3D_FORMAT: &str = "tabletcal-calibration-3d";

/// A 3-D calibration as saved and used: the fit with what a target needs
/// (intrinsics, the first capture's hand pose as the default image pose).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration3d {
    /// Always [`CALIBRATION_3D_FORMAT`].
    pub format: String,
    /// The camera intrinsics.
    pub intrinsics: Intrinsics,
    /// mm per CSS px of the tablet it was fitted on.
    pub mm_per_css_px: f64,
    /// The first capture's hand pose: where an image is assumed taken when
    /// a target request names no image pose.
    pub capture_pose: DensoPose,
    /// The planar six-DoF start (HTM vector); empty when the fit started
    /// from the touches alone ([`calibrate_any`]).
    pub planar_start: Vec<f64>,
    /// The seed of the planar start's fit.
    pub seed: u64,
    /// The fit.
    pub fit: RigidFit,
    /// The parameters' covariance at the fit, row by row (15 × 15,
    /// [`Problem3d::covariance`]); empty when singular, or in files saved
    /// before it was kept.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub covariance: Vec<f64>,
    /// The calibrated area: the convex hull of every camera point's page
    /// point and every contact, mm in the page frame, counter-clockwise;
    /// empty in files saved before it was kept.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub area: Vec<[f64; 2]>,
}

impl Calibration3d {
    /// The kept covariance as a matrix, when there is one.
    pub fn covariance_matrix(&self) -> Option<DMatrix<f64>> {
        (self.covariance.len() == N_PARAMS * N_PARAMS)
            .then(|| DMatrix::from_row_slice(N_PARAMS, N_PARAMS, &self.covariance))
    }

    /// [`calibrate_any`] on `ds` with the planar start's `seed`, packed for
    /// saving.
    ///
    /// # Errors
    /// As [`calibrate_any`].
    pub fn of(ds: &DatasetV2, seed: u64) -> Result<Calibration3d, RigidError> {
        let (fit, v) = calibrate_any(ds, seed)?;
        let covariance = Problem3d::new(ds)
            .covariance(&fit)
            .map(|c| c.transpose().as_slice().to_vec())
            .unwrap_or_default();
        let k = ds.screen.mm_per_css_px();
        let page: Vec<[f64; 2]> = ds
            .captures
            .iter()
            .flat_map(|c| c.landmarks.iter().map(|l| [k * l.page.x, k * l.page.y]))
            .chain(
                ds.touches
                    .iter()
                    .map(|t| [k * t.contact.x, k * t.contact.y]),
            )
            .collect();
        Ok(Calibration3d {
            format: CALIBRATION_3D_FORMAT.to_string(),
            intrinsics: ds.intrinsics,
            mm_per_css_px: ds.screen.mm_per_css_px(),
            capture_pose: ds.captures[0].hand,
            planar_start: v.map(|v| v.to_vec()).unwrap_or_default(),
            seed,
            fit,
            covariance,
            area: crate::area::Area::hull_of(&page).hull,
        })
    }
}
