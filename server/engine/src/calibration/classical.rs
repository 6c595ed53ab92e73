//! The classical hand–eye baseline, side by side with the joint
//! fit: what a practitioner would do anyway with the same cell. The tablet is
//! the calibration target: its pose in each capture comes from PnP on the
//! landmark grid, the camera on the hand from AX = XB over the captures, and
//! the pen tip from the four-point (pivot) method: touches at one point with
//! the hand in four orientations.
//!
//! PnP and AX = XB are OpenCV's own (`cv2.solvePnP`, `cv2.calibrateHandEye`
//! with each of its five methods), run by the server's edge module
//! `opencv` (a Python child process), so the baseline is the reference
//! implementation, not a re-implementation. This module holds the pure rest: the job handed to
//! OpenCV ([`HandEyeJob`]) and its answer ([`HandEyeAnswer`]), the pivot fit
//! ([`pivot_fit`], a linear least squares), the tablet's pose from PnP and
//! the hand–eye result ([`compose`]), whether the hand's motions can pin a
//! solution at all ([`axis_spread_deg`]), error statistics and the table.
//! No I/O, no logging.
//!
//! **Degenerate motion.** AX = XB needs relative rotations about at least two
//! non-parallel axes, and the pivot fit needs orientations that do not all
//! turn about one axis: a four-axis arm (all motions about the vertical)
//! gives neither, and the classical protocol then has no solution (the
//! camera's and the pen's height on the hand stay free). That is reported as
//! the result ([`ClassicalError::OneAxis`]), not papered over.

use std::collections::BTreeMap;

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use serde::{Deserialize, Serialize};

use super::rigid::RigidParams;
use crate::dataset::v2::DatasetV2;
use crate::geometry::DensoPose;

/// Relative rotations smaller than this have no usable axis, degrees.
pub const MIN_MOTION_DEG: f64 = 1.0;

/// Rotation axes closer than this count as one axis (AX = XB and the pivot
/// fit are then degenerate), degrees.
pub const MIN_AXIS_SPREAD_DEG: f64 = 2.0;

/// Touches the four-point method uses (at least).
pub const MIN_PIVOT_TOUCHES: usize = 4;

/// Contacts within this distance of the first pivot touch's count as the
/// same point, mm.
pub const PIVOT_RADIUS_MM: f64 = 3.0;

/// OpenCV's hand–eye methods (`cv2.CALIB_HAND_EYE_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandEyeMethod {
    /// Tsai and Lenz 1989.
    Tsai,
    /// Park and Martin 1994.
    Park,
    /// Horaud and Dornaika 1995.
    Horaud,
    /// Andreff, Horaud and Espiau 1999.
    Andreff,
    /// Daniilidis 1999 (dual quaternions).
    Daniilidis,
}

impl HandEyeMethod {
    /// Every method, in OpenCV's order.
    pub const ALL: [HandEyeMethod; 5] = [
        HandEyeMethod::Tsai,
        HandEyeMethod::Park,
        HandEyeMethod::Horaud,
        HandEyeMethod::Andreff,
        HandEyeMethod::Daniilidis,
    ];

    /// The method's name as OpenCV spells it (`CALIB_HAND_EYE_<NAME>`).
    pub fn opencv_name(self) -> &'static str {
        match self {
            HandEyeMethod::Tsai => "TSAI",
            HandEyeMethod::Park => "PARK",
            HandEyeMethod::Horaud => "HORAUD",
            HandEyeMethod::Andreff => "ANDREFF",
            HandEyeMethod::Daniilidis => "DANIILIDIS",
        }
    }
}

/// One capture as OpenCV takes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobCapture {
    /// The landmarks' page points on the screen plane (tablet frame, mm,
    /// z = 0).
    pub object_points: Vec<[f64; 3]>,
    /// Their blob centres, px.
    pub image_points: Vec<[f64; 2]>,
    /// The hand's rotation in the base frame (gripper→base), row-major.
    pub hand_rotation: [[f64; 3]; 3],
    /// The hand's position in the base frame, mm.
    pub hand_translation: [f64; 3],
}

/// What OpenCV is asked: PnP per capture, then each hand–eye method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandEyeJob {
    /// The pinhole camera matrix (no distortion: the dataset's pixels are
    /// the camera's rectified stream).
    pub camera_matrix: [[f64; 3]; 3],
    /// The captures, in the dataset's order.
    pub captures: Vec<JobCapture>,
    /// The methods to run.
    pub methods: Vec<HandEyeMethod>,
}

impl HandEyeJob {
    /// The job for every capture of `ds` and every method.
    pub fn of(ds: &DatasetV2) -> HandEyeJob {
        let k = ds.screen.mm_per_css_px();
        let i = &ds.intrinsics;
        let captures = ds
            .captures
            .iter()
            .map(|c| {
                let hand = c.hand.to_isometry();
                JobCapture {
                    object_points: c
                        .landmarks
                        .iter()
                        .map(|l| [k * l.page.x, k * l.page.y, 0.0])
                        .collect(),
                    image_points: c.landmarks.iter().map(|l| [l.image.u, l.image.v]).collect(),
                    hand_rotation: rows(hand.rotation.to_rotation_matrix().matrix()),
                    hand_translation: hand.translation.vector.into(),
                }
            })
            .collect();
        HandEyeJob {
            camera_matrix: [[i.fx, 0.0, i.cx], [0.0, i.fy, i.cy], [0.0, 0.0, 1.0]],
            captures,
            methods: HandEyeMethod::ALL.to_vec(),
        }
    }
}

/// A rigid transform as OpenCV returns it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Rotation, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Translation, mm.
    pub translation: [f64; 3],
}

impl Transform {
    /// As an isometry (the rotation re-orthonormalised through a quaternion).
    pub fn isometry(&self) -> Isometry3<f64> {
        let m = Matrix3::from_fn(|r, c| self.rotation[r][c]);
        let q = UnitQuaternion::from_matrix(&m);
        Isometry3::from_parts(Translation3::from(Vector3::from(self.translation)), q)
    }
}

/// The tablet's pose in one capture by PnP.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PnpPose {
    /// Rotation (tablet→camera), row-major.
    pub rotation: [[f64; 3]; 3],
    /// Translation, mm.
    pub translation: [f64; 3],
    /// RMS reprojection error, px.
    pub rms_px: f64,
}

/// One method's answer: the camera in the hand frame, or why not.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum MethodAnswer {
    /// The camera→gripper transform (the camera in the hand frame).
    Solved(Transform),
    /// OpenCV's own error.
    Failed {
        /// Its message.
        error: String,
    },
}

/// What OpenCV answered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandEyeAnswer {
    /// The OpenCV version that ran.
    pub opencv: String,
    /// The tablet's pose per capture.
    pub pnp: Vec<PnpPose>,
    /// Each method's answer.
    pub hand_eye: BTreeMap<HandEyeMethod, MethodAnswer>,
}

/// Why the classical protocol has no answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClassicalError {
    /// Too few touches at one point.
    #[error(
        "the four-point pen fit needs at least {MIN_PIVOT_TOUCHES} touches at one point, got {0}"
    )]
    TooFewPivotTouches(usize),
    /// Every relative rotation is about one axis.
    #[error(
        "{what}: every relative rotation of the hand is about one axis (the axes spread \
         {spread_deg:.2}°, less than {MIN_AXIS_SPREAD_DEG}°); it needs rotations about two \
         non-parallel axes, which a four-axis arm cannot give"
    )]
    OneAxis {
        /// Which fit.
        what: &'static str,
        /// The largest angle between two rotation axes, degrees.
        spread_deg: f64,
    },
    /// The linear solve failed.
    #[error("the four-point pen fit is singular")]
    Singular,
    /// OpenCV's answer does not match the job.
    #[error("OpenCV's answer has {got} PnP poses for {want} captures")]
    Mismatch {
        /// Poses answered.
        got: usize,
        /// Captures asked.
        want: usize,
    },
}

/// The largest angle between the rotation axes of the hand's motions relative
/// to the first pose (sign-free, in the hand frame), degrees; motions smaller
/// than [`MIN_MOTION_DEG`] have no axis and are left out. Zero for a
/// four-axis arm (every axis is the vertical).
pub fn axis_spread_deg(hands: &[Isometry3<f64>]) -> f64 {
    let Some(first) = hands.first() else {
        return 0.0;
    };
    let axes: Vec<Vector3<f64>> = hands[1..]
        .iter()
        .filter_map(|h| {
            let rel = first.rotation.inverse() * h.rotation;
            (rel.angle().to_degrees() >= MIN_MOTION_DEG).then(|| rel.axis().map(|a| a.into_inner()))
        })
        .flatten()
        .collect();
    let mut spread: f64 = 0.0;
    for (i, a) in axes.iter().enumerate() {
        for b in &axes[i + 1..] {
            let cos = a.dot(b).abs().min(1.0);
            spread = spread.max(cos.acos().to_degrees());
        }
    }
    spread
}

/// The four-point (pivot) pen fit: the tip in the hand frame and the point
/// in the base frame that every touch's hand pose puts it on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PivotFit {
    /// The pen tip in the hand frame, mm.
    pub pen_tip: [f64; 3],
    /// The touched point in the base frame, mm.
    pub pivot: [f64; 3],
    /// RMS distance of the tip at each touch from the pivot, mm.
    pub rms_mm: f64,
    /// Touches used.
    pub touches: usize,
}

/// Fits the pen tip `p` and the point `q` with `hand_i · p = q` for every
/// touch's hand pose (least squares over `[R_i −I] (p, q) = −t_i`).
///
/// # Errors
/// Fewer than [`MIN_PIVOT_TOUCHES`] hands, orientations that all turn about
/// one axis (the pen's length along it is then free), or a singular solve.
pub fn pivot_fit(hands: &[Isometry3<f64>]) -> Result<PivotFit, ClassicalError> {
    if hands.len() < MIN_PIVOT_TOUCHES {
        return Err(ClassicalError::TooFewPivotTouches(hands.len()));
    }
    let spread = axis_spread_deg(hands);
    if spread < MIN_AXIS_SPREAD_DEG {
        return Err(ClassicalError::OneAxis {
            what: "the four-point pen fit",
            spread_deg: spread,
        });
    }
    let n = hands.len();
    let mut a = DMatrix::<f64>::zeros(3 * n, 6);
    let mut b = DVector::<f64>::zeros(3 * n);
    for (i, h) in hands.iter().enumerate() {
        let r = h.rotation.to_rotation_matrix();
        for row in 0..3 {
            for col in 0..3 {
                a[(3 * i + row, col)] = r[(row, col)];
            }
            a[(3 * i + row, 3 + row)] = -1.0;
            b[3 * i + row] = -h.translation.vector[row];
        }
    }
    let svd = super::bounded::svd(a).ok_or(ClassicalError::Singular)?;
    let x = svd.solve(&b, 1e-12).map_err(|_| ClassicalError::Singular)?;
    let p = Point3::new(x[0], x[1], x[2]);
    let q = Point3::new(x[3], x[4], x[5]);
    let rms = (hands
        .iter()
        .map(|h| (h * p - q).norm_squared())
        .sum::<f64>()
        / n as f64)
        .sqrt();
    Ok(PivotFit {
        pen_tip: p.coords.into(),
        pivot: q.coords.into(),
        rms_mm: rms,
        touches: n,
    })
}

/// The touches a four-point fit uses: those whose contact lies within
/// [`PIVOT_RADIUS_MM`] of the last touch's contact (the pivot group is
/// recorded last, after the touches the joint fit's planar start needs).
pub fn pivot_touches(ds: &DatasetV2) -> Vec<usize> {
    let k = ds.screen.mm_per_css_px();
    let Some(last) = ds.touches.last() else {
        return Vec::new();
    };
    (0..ds.touches.len())
        .filter(|&i| {
            let c = ds.touches[i].contact;
            k * (c.x - last.contact.x).hypot(c.y - last.contact.y) <= PIVOT_RADIUS_MM
        })
        .collect()
}

/// The base→tablet pose the captures agree on with the camera at
/// `hand_to_camera`: the chordal mean of `hand_i · X · pnp_i` (rotation: the
/// nearest rotation to the sum; translation: the mean), and the largest
/// distance of a capture's page origin from the mean one, mm.
pub fn tablet_pose(
    hand_to_camera: &Isometry3<f64>,
    hands: &[Isometry3<f64>],
    pnp: &[Isometry3<f64>],
) -> (Isometry3<f64>, f64) {
    let poses: Vec<Isometry3<f64>> = hands
        .iter()
        .zip(pnp)
        .map(|(h, c)| h * hand_to_camera * c)
        .collect();
    let n = poses.len().max(1) as f64;
    let sum: Matrix3<f64> = poses
        .iter()
        .map(|p| *p.rotation.to_rotation_matrix().matrix())
        .sum();
    let rotation = Rotation3::from_matrix(&sum);
    let t: Vector3<f64> = poses
        .iter()
        .map(|p| p.translation.vector)
        .sum::<Vector3<f64>>()
        / n;
    let spread = poses
        .iter()
        .map(|p| (p.translation.vector - t).norm())
        .fold(0.0, f64::max);
    (
        Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_rotation_matrix(&rotation),
        ),
        spread,
    )
}

/// A classical calibration: one hand–eye method with the four-point pen.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassicalCalibration {
    /// The AX = XB method.
    pub method: HandEyeMethod,
    /// The parameters in the 3-D model's terms (targets aim with
    /// [`RigidParams::target`] like the joint fit's).
    pub params: RigidParams,
    /// How far apart the captures put the tablet's origin, mm.
    pub tablet_spread_mm: f64,
}

/// The classical calibration of `ds` from OpenCV's `answer` for `method` and
/// the four-point `pivot` fit.
///
/// # Errors
/// [`ClassicalError::Mismatch`] when the answer does not fit the dataset.
pub fn compose(
    ds: &DatasetV2,
    answer: &HandEyeAnswer,
    method: HandEyeMethod,
    hand_to_camera: &Transform,
    pivot: &PivotFit,
) -> Result<ClassicalCalibration, ClassicalError> {
    if answer.pnp.len() != ds.captures.len() {
        return Err(ClassicalError::Mismatch {
            got: answer.pnp.len(),
            want: ds.captures.len(),
        });
    }
    let x = hand_to_camera.isometry();
    let hands: Vec<Isometry3<f64>> = ds.captures.iter().map(|c| c.hand.to_isometry()).collect();
    let pnp: Vec<Isometry3<f64>> = answer
        .pnp
        .iter()
        .map(|p| {
            Transform {
                rotation: p.rotation,
                translation: p.translation,
            }
            .isometry()
        })
        .collect();
    let (tablet, spread) = tablet_pose(&x, &hands, &pnp);
    Ok(ClassicalCalibration {
        method,
        params: RigidParams {
            hand_to_camera: DensoPose::from_isometry(&x),
            pen_tip: pivot.pen_tip,
            base_to_tablet: DensoPose::from_isometry(&tablet),
        },
        tablet_spread_mm: spread,
    })
}

/// Every classical calibration of a dataset: the four-point pen from its
/// pivot group and each AX = XB method with it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Classical {
    /// The OpenCV version that ran.
    pub opencv: String,
    /// The largest angle between the captures' relative rotation axes,
    /// degrees ([`axis_spread_deg`]).
    pub capture_axis_spread_deg: f64,
    /// The touches of the pivot group ([`pivot_touches`]).
    pub pivot_touches: Vec<usize>,
    /// The pivot fit, or why not (as text: it is reported, not handled).
    pub pivot: Result<PivotFit, String>,
    /// Each method's calibration, or why there is none.
    pub methods: Vec<(HandEyeMethod, Result<ClassicalCalibration, String>)>,
}

/// The classical calibrations of `ds` from OpenCV's `answer` to
/// [`HandEyeJob::of`]`(ds)`. A method has no calibration when the captures'
/// motions turn about one axis (whatever OpenCV returned: AX = XB is then
/// degenerate), when OpenCV failed, or when the pivot fit did.
pub fn classical(ds: &DatasetV2, answer: &HandEyeAnswer) -> Classical {
    let hands: Vec<Isometry3<f64>> = ds.captures.iter().map(|c| c.hand.to_isometry()).collect();
    let spread = axis_spread_deg(&hands);
    let group = pivot_touches(ds);
    let pivot_hands: Vec<Isometry3<f64>> = group
        .iter()
        .map(|&i| ds.touches[i].hand.to_isometry())
        .collect();
    let pivot = pivot_fit(&pivot_hands).map_err(|e| e.to_string());
    let methods = answer
        .hand_eye
        .iter()
        .map(|(&m, a)| {
            let r = if spread < MIN_AXIS_SPREAD_DEG {
                Err(ClassicalError::OneAxis {
                    what: "AX = XB",
                    spread_deg: spread,
                }
                .to_string())
            } else {
                match (a, &pivot) {
                    (MethodAnswer::Failed { error }, _) => Err(format!("OpenCV: {error}")),
                    (_, Err(e)) => Err(e.clone()),
                    (MethodAnswer::Solved(x), Ok(p)) => {
                        compose(ds, answer, m, x, p).map_err(|e| e.to_string())
                    }
                }
            };
            (m, r)
        })
        .collect();
    Classical {
        opencv: answer.opencv.clone(),
        capture_axis_spread_deg: spread,
        pivot_touches: group,
        pivot,
        methods,
    }
}

/// Mean, 95th percentile and worst of a set of errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Samples.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
    /// Largest.
    pub max: f64,
}

impl ErrorStats {
    /// The statistics of `errors` (`None` when empty).
    pub fn of(errors: &[f64]) -> Option<ErrorStats> {
        if errors.is_empty() {
            return None;
        }
        let mut v = errors.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let rank = ((0.95 * n as f64).ceil() as usize).clamp(1, n);
        Some(ErrorStats {
            n,
            mean: v.iter().sum::<f64>() / n as f64,
            p95: v[rank - 1],
            max: v[n - 1],
        })
    }
}

/// One row of the comparison table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// What calibrated.
    pub method: String,
    /// Captures (poses) it used.
    pub captures: usize,
    /// Touches it used.
    pub touches: usize,
    /// Its held-out touching error, mm (`None`: no answer).
    pub error: Option<ErrorStats>,
    /// Why there is no answer, or a remark.
    pub note: String,
}

/// The rows as a Markdown table (mean, 95th percentile and worst, mm).
pub fn table(rows: &[Row]) -> String {
    let mut s = String::from(
        "| method | poses | touches | mean mm | p95 mm | max mm | note |\n\
         |---|---:|---:|---:|---:|---:|---|\n",
    );
    for r in rows {
        let (mean, p95, max) = match r.error {
            Some(e) => (
                format!("{:.3}", e.mean),
                format!("{:.3}", e.p95),
                format!("{:.3}", e.max),
            ),
            None => ("–".into(), "–".into(), "–".into()),
        };
        s.push_str(&format!(
            "| {} | {} | {} | {mean} | {p95} | {max} | {} |\n",
            r.method, r.captures, r.touches, r.note
        ));
    }
    s
}

/// A row-major copy of a 3×3 matrix.
fn rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| m[(r, c)]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64, y: f64, z: f64, rx: f64, ry: f64, rz: f64) -> Isometry3<f64> {
        DensoPose::new(x, y, z, rx, ry, rz).to_isometry()
    }

    #[test]
    fn the_pivot_fit_recovers_tip_and_point_from_four_tilted_touches() {
        let tip = Vector3::new(-3.0, 25.0, 150.0);
        let point = Point3::new(310.0, -40.0, 20.0);
        let hands: Vec<Isometry3<f64>> = [
            (180.0, 0.0, 0.0),
            (165.0, 5.0, 90.0),
            (180.0, -15.0, 200.0),
            (190.0, 10.0, -60.0),
        ]
        .iter()
        .map(|&(rx, ry, rz)| {
            let r = pose(0.0, 0.0, 0.0, rx, ry, rz);
            let t = point - r.rotation * tip;
            Isometry3::from_parts(Translation3::from(t.coords), r.rotation)
        })
        .collect();
        let f = pivot_fit(&hands).unwrap();
        assert!((Vector3::from(f.pen_tip) - tip).norm() < 1e-9, "{f:?}");
        assert!((Point3::from(f.pivot) - point).norm() < 1e-9, "{f:?}");
        assert!(f.rms_mm < 1e-9);
        assert_eq!(
            pivot_fit(&hands[..3]),
            Err(ClassicalError::TooFewPivotTouches(3))
        );
    }

    #[test]
    fn yaw_only_motion_is_refused_as_one_axis() {
        let hands: Vec<Isometry3<f64>> = [0.0, 90.0, 180.0, -90.0]
            .iter()
            .map(|&rz| pose(300.0, 0.0, 200.0, 180.0, 0.0, rz))
            .collect();
        assert!(axis_spread_deg(&hands) < 1e-6);
        let e = pivot_fit(&hands).unwrap_err();
        assert!(matches!(e, ClassicalError::OneAxis { .. }), "{e}");
        assert!(e.to_string().contains("four-axis"), "{e}");
        let mut tilted = hands.clone();
        tilted[2] = pose(300.0, 0.0, 200.0, 170.0, 0.0, 180.0);
        let spread = axis_spread_deg(&tilted);
        assert!(spread > MIN_AXIS_SPREAD_DEG, "{spread}");
        assert!(pivot_fit(&tilted).is_ok());
    }

    #[test]
    fn error_stats_use_the_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let s = ErrorStats::of(&v).unwrap();
        assert_eq!((s.n, s.p95, s.max), (100, 95.0, 100.0));
        assert!((s.mean - 50.5).abs() < 1e-12);
        assert_eq!(ErrorStats::of(&[]), None);
        assert_eq!(ErrorStats::of(&[2.0]).unwrap().p95, 2.0);
    }

    #[test]
    fn the_answer_reads_solved_and_failed_methods() {
        let text = r#"{"opencv": "4.10.0",
            "pnp": [{"rotation": [[1,0,0],[0,1,0],[0,0,1]], "translation": [0,0,200], "rms_px": 0.1}],
            "hand_eye": {"tsai": {"rotation": [[1,0,0],[0,1,0],[0,0,1]], "translation": [1,2,3]},
                         "park": {"error": "degenerate"}}}"#;
        let a: HandEyeAnswer = serde_json::from_str(text).unwrap();
        assert!(matches!(
            a.hand_eye[&HandEyeMethod::Tsai],
            MethodAnswer::Solved(t) if t.translation == [1.0, 2.0, 3.0]
        ));
        assert!(matches!(
            &a.hand_eye[&HandEyeMethod::Park],
            MethodAnswer::Failed { error } if error == "degenerate"
        ));
    }
}
