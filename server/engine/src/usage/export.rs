//! Exports of a calibration for other software, and their import:
//!
//! - the named-transform JSON ([`TransformsFile`], `"format":
//!   "tabletcal-transforms"`): every transform named with its direction
//!   ("hand→camera" is the camera frame in the hand frame, p_hand = T·p_camera),
//!   as a 4×4 in mm, translation, quaternion (x, y, z, w) and DENSO angles;
//!   plus the pen tip, the intrinsics, stage 2 and the landmarks, so that
//!   [`TransformsFile::to_map`] rebuilds a [`TargetMap`] giving the same
//!   targets;
//! - the camera-in-hand transform as a ROS static-transform YAML
//!   ([`ros_static_transform_yaml`]: a `geometry_msgs/TransformStamped` in
//!   metres, quaternion x, y, z, w) and as a plain 4×4 ([`matrix_text`]);
//! - the pen tip as DENSO tool data X, Y, Z, RX, RY, RZ ([`denso_tool`]).
//!
//! The `htm-depth` model's depth scale is not a rigid transform: the JSON
//! carries it (`depth_scale`) and applies it on import; the ROS YAML and the
//! tool data stay rigid and open with a comment saying that depths must be
//! scaled ([`depth_scale_note`]).
//!
//! Pure: strings and values; the CLI writes the files.

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use super::map::{LandmarkRef, Propagation, Stage2Map, TargetMap, TouchErrors};
use crate::calibration::ModelKind;
use crate::dataset::JsonError;
use crate::geometry::{DensoPose, Intrinsics};

/// The `format` value of a transforms file.
pub const FORMAT: &str = "tabletcal-transforms";
/// The version this code writes and reads.
pub const VERSION: u32 = 1;

/// How to read the file; written into it so that it explains itself.
pub const CONVENTIONS: &str = "A transform named \"A→B\" is the pose of frame B in frame A: it maps \
coordinates in B to coordinates in A, p_A = T · p_B. matrix: 4×4 homogeneous, row-major, \
translation in mm. quaternion_xyzw: the rotation as a unit quaternion in the order x, y, z, w \
(w ≥ 0). denso_rxryrz_deg: the rotation as DENSO RX, RY, RZ in degrees, R = Rz(RZ)·Ry(RY)·Rx(RX). \
Frames: base = robot base; hand = flange as the controller reports it; camera = colour camera \
optical frame (x right, y down, z along the optical axis); tablet = the page, origin at its \
top-left, x right, y down, z into the screen. Entries listed in not_observed are not seen by \
the planar model (set to 0, or to the value given at export).";

/// Units of every number in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Units {
    /// Lengths.
    pub length: String,
    /// Angles.
    pub angle: String,
    /// Image coordinates.
    pub image: String,
    /// Tablet page coordinates.
    pub page: String,
}

impl Units {
    /// mm, deg, px, CSS px.
    pub fn standard() -> Self {
        Units {
            length: "mm".into(),
            angle: "deg".into(),
            image: "px".into(),
            page: "CSS px".into(),
        }
    }
}

/// One rigid transform, named with its direction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NamedTransform {
    /// The frame the transform maps into (A of "A→B").
    pub parent: String,
    /// The frame it maps from (B of "A→B").
    pub child: String,
    /// What it is, in words.
    pub meaning: String,
    /// 4×4 homogeneous, row-major, mm.
    pub matrix: [[f64; 4]; 4],
    /// Translation, mm.
    pub translation_mm: [f64; 3],
    /// Rotation as a unit quaternion, order x, y, z, w.
    pub quaternion_xyzw: [f64; 4],
    /// Rotation as DENSO RX, RY, RZ, degrees.
    pub denso_rxryrz_deg: [f64; 3],
    /// Components the planar model does not observe.
    pub not_observed: Vec<String>,
}

/// The three transforms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Transforms {
    /// The camera in the hand frame.
    #[serde(rename = "hand→camera")]
    pub hand_to_camera: NamedTransform,
    /// The hand in the base frame when the calibration image was taken.
    #[serde(rename = "base→hand@capture")]
    pub base_to_hand_at_capture: NamedTransform,
    /// The tablet page in the base frame.
    #[serde(rename = "base→tablet")]
    pub base_to_tablet: NamedTransform,
}

/// The pen tip in the hand frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PenTip {
    /// x in the hand frame, mm (fitted).
    pub x_mm: f64,
    /// y in the hand frame, mm (fitted).
    pub y_mm: f64,
    /// z in the hand frame (the pen's length below the flange), mm: not
    /// observable by the planar model; `null` unless given at export.
    pub z_mm: Option<f64>,
}

/// The named-transform export of a calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransformsFile {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// Units of every number.
    pub units: Units,
    /// How to read the transforms ([`CONVENTIONS`]).
    pub conventions: String,
    /// The stage-1 model the calibration was fitted with.
    pub model: ModelKind,
    /// The transforms.
    pub transforms: Transforms,
    /// The pen tip in the hand frame ("hand→pen tip").
    #[serde(rename = "hand→pen_tip")]
    pub pen_tip: PenTip,
    /// Camera intrinsics, px.
    pub intrinsics: Intrinsics,
    /// mm per CSS px of the tablet.
    pub mm_per_css_px: f64,
    /// DH compatibility shift of the touch compensation, mm ([0, 0] normally).
    pub touch_shift_mm: [f64; 2],
    /// Stage 2's affine corrections (X, Y mm; θ deg; scales) and centres
    /// (base mm), applied as A2(A1(x^bi) − x'); `null` for stage 1 only.
    pub stage2: Option<Stage2Map>,
    /// The landmarks of the fit (base mm), spanning the calibrated area.
    pub landmarks: Vec<LandmarkRef>,
    /// The fit's in-sample touching errors, mm.
    pub touch_errors_mm: TouchErrors,
    /// The `htm-depth` model's depth scale: camera points (deprojected from
    /// u, v, depth) are multiplied by it before `hand→camera` applies. 1 for
    /// the rigid models and in files written before it existed.
    #[serde(default = "unit_scale")]
    pub depth_scale: f64,
    /// The parameter covariance behind the propagated target uncertainty;
    /// absent in older files (targets then report the in-sample error only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance: Option<Propagation>,
}

fn unit_scale() -> f64 {
    1.0
}

fn invalid(path: &str, message: impl Into<String>) -> JsonError {
    JsonError::invalid(path, message)
}

/// Quaternion coordinates x, y, z, w with w ≥ 0.
fn quaternion_xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.coords; // nalgebra stores (i, j, k, w) = (x, y, z, w)
    let s = if c.w < 0.0 { -1.0 } else { 1.0 };
    [s * c.x, s * c.y, s * c.z, s * c.w]
}

pub(super) fn named(
    parent: &str,
    child: &str,
    meaning: &str,
    iso: &Isometry3<f64>,
    not_observed: &[&str],
) -> NamedTransform {
    let h = iso.to_homogeneous();
    let mut matrix = [[0.0; 4]; 4];
    for (i, row) in matrix.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = h[(i, j)];
        }
    }
    let d = DensoPose::from_isometry(iso);
    let t = iso.translation.vector;
    NamedTransform {
        parent: parent.into(),
        child: child.into(),
        meaning: meaning.into(),
        matrix,
        translation_mm: [t.x, t.y, t.z],
        quaternion_xyzw: quaternion_xyzw(&iso.rotation),
        denso_rxryrz_deg: [d.rx, d.ry, d.rz],
        not_observed: not_observed.iter().map(|s| s.to_string()).collect(),
    }
}

/// The rigid transform of a named transform's matrix, checked against its
/// other forms.
fn isometry_of(t: &NamedTransform, path: &str) -> Result<Isometry3<f64>, JsonError> {
    let m = &t.matrix;
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Err(invalid(&format!("{path}.matrix"), "has a non-finite entry"));
    }
    if m[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(invalid(
            &format!("{path}.matrix"),
            format!("the last row must be [0, 0, 0, 1], got {:?}", m[3]),
        ));
    }
    let r = Matrix3::from_fn(|i, j| m[i][j]);
    let ortho = (r.transpose() * r - Matrix3::identity()).norm();
    if ortho > 1e-6 || r.determinant() <= 0.0 {
        return Err(invalid(
            &format!("{path}.matrix"),
            format!(
                "the 3×3 block is not a rotation (|RᵀR − I| = {ortho:.2e}, det = {:.6})",
                r.determinant()
            ),
        ));
    }
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let iso = Isometry3::from_parts(Translation3::new(m[0][3], m[1][3], m[2][3]), rot);
    // The other forms must say the same: a hand edit of one of them is an error,
    // not a silent choice.
    let q = quaternion_xyzw(&rot);
    let dq = q
        .iter()
        .zip(&t.quaternion_xyzw)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    if dq > 1e-9 {
        return Err(invalid(
            &format!("{path}.quaternion_xyzw"),
            format!("disagrees with the matrix by {dq:.2e} (expected {q:?})"),
        ));
    }
    let dt = (0..3)
        .map(|i| (m[i][3] - t.translation_mm[i]).abs())
        .fold(0.0, f64::max);
    if dt > 1e-9 {
        return Err(invalid(
            &format!("{path}.translation_mm"),
            format!("disagrees with the matrix by {dt:.2e} mm"),
        ));
    }
    Ok(iso)
}

impl TransformsFile {
    /// The export of a map; `camera_z` and `pen_z` (mm, measured by other
    /// means) fill in the z components the planar model cannot see.
    pub fn from_map(map: &TargetMap, camera_z: Option<f64>, pen_z: Option<f64>) -> Self {
        let mut hc = map.hand_to_camera;
        if let Some(z) = camera_z {
            hc.translation.vector.z = z;
        }
        let hc_unobserved: &[&str] = if camera_z.is_some() { &[] } else { &["z"] };
        TransformsFile {
            format: FORMAT.into(),
            version: VERSION,
            units: Units::standard(),
            conventions: CONVENTIONS.into(),
            model: map.model,
            transforms: Transforms {
                hand_to_camera: named(
                    "hand",
                    "camera",
                    "the camera's optical frame in the hand (flange) frame: p_hand = T·p_camera",
                    &hc,
                    hc_unobserved,
                ),
                base_to_hand_at_capture: named(
                    "base",
                    "hand",
                    "the hand at the capture pose, where the calibration image was taken",
                    &map.capture,
                    &["z"],
                ),
                base_to_tablet: named(
                    "base",
                    "tablet",
                    "the tablet page in the base frame: p_base = T·(k·x_css, k·y_css, 0)",
                    &map.base_to_tablet,
                    &["z"],
                ),
            },
            pen_tip: PenTip {
                x_mm: map.pen[0],
                y_mm: map.pen[1],
                z_mm: pen_z,
            },
            intrinsics: map.intrinsics,
            mm_per_css_px: map.mm_per_css_px,
            touch_shift_mm: map.touch_shift,
            stage2: map.stage2,
            landmarks: map.landmarks.clone(),
            touch_errors_mm: map.touch_errors,
            depth_scale: map.depth_scale,
            covariance: map.propagation.clone(),
        }
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a transforms file always serialises")
    }

    /// Parses a transforms file (without building the map).
    pub fn from_json(text: &str) -> Result<Self, JsonError> {
        let f: TransformsFile = JsonError::parse(text)?;
        if f.format != FORMAT {
            return Err(invalid(
                "format",
                format!("expected \"{FORMAT}\", got \"{}\"", f.format),
            ));
        }
        if f.version != VERSION {
            return Err(invalid(
                "version",
                format!(
                    "this tabletcal reads version {VERSION}, the file is version {}",
                    f.version
                ),
            ));
        }
        if f.units != Units::standard() {
            return Err(invalid("units", "expected mm, deg, px and CSS px"));
        }
        Ok(f)
    }

    /// The run-time map these transforms describe.
    pub fn to_map(&self) -> Result<TargetMap, JsonError> {
        let t = &self.transforms;
        let hc = isometry_of(&t.hand_to_camera, "transforms.hand→camera")?;
        let cap = isometry_of(&t.base_to_hand_at_capture, "transforms.base→hand@capture")?;
        let bt = isometry_of(&t.base_to_tablet, "transforms.base→tablet")?;
        let map = TargetMap::from_parts(
            self.model,
            cap,
            self.intrinsics,
            hc,
            [self.pen_tip.x_mm, self.pen_tip.y_mm],
            bt,
            self.touch_shift_mm,
            self.stage2,
            self.landmarks.clone(),
            self.mm_per_css_px,
            self.touch_errors_mm,
        )
        .map_err(|e| invalid("$", e.to_string()))?
        .with_depth_scale(self.depth_scale)
        .map_err(|e| invalid("depth_scale", e.to_string()))?;
        Ok(map.with_propagation(self.covariance.clone()))
    }
}

/// Frame ids of the ROS export.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RosFrames {
    /// The parent: the robot's flange link.
    pub parent: String,
    /// The child: the camera's colour optical frame.
    pub child: String,
}

impl Default for RosFrames {
    /// `flange` and `camera_color_optical_frame` (the realsense2_camera name).
    fn default() -> Self {
        RosFrames {
            parent: "flange".into(),
            child: "camera_color_optical_frame".into(),
        }
    }
}

/// The hand→camera transform as a ROS `geometry_msgs/TransformStamped` YAML
/// (translation in metres as ROS wants, quaternion x, y, z, w), with the
/// static-transform-publisher command lines and the 4×4 in comments.
pub fn ros_static_transform_yaml(
    map: &TargetMap,
    frames: &RosFrames,
    camera_z: Option<f64>,
) -> String {
    let mut iso = map.hand_to_camera;
    if let Some(z) = camera_z {
        iso.translation.vector.z = z;
    }
    let z_note = if camera_z.is_some() {
        "z was given at export (measured by other means)."
    } else {
        "z is NOT observed by the planar calibration and is 0 here: measure the camera's\n#   height below the flange and export again with --camera-z."
    };
    depth_scale_note(map) + &ros_yaml(&iso, frames, z_note)
}

/// The ROS YAML of a hand→camera transform, with `z_note` saying where its
/// z comes from (one comment line, `#   ` continues it).
pub fn ros_yaml(iso: &Isometry3<f64>, frames: &RosFrames, z_note: &str) -> String {
    let t = iso.translation.vector / 1000.0;
    let [qx, qy, qz, qw] = quaternion_xyzw(&iso.rotation);
    let (p, c) = (&frames.parent, &frames.child);
    let mut out = String::new();
    out.push_str(&format!(
        "# tabletcal: the camera in the hand (flange) frame, hand→camera: the pose of\n\
         # `{c}` in `{p}` (p_{p} = T · p_{c}).\n\
         # geometry_msgs/TransformStamped. translation: metres. rotation: unit quaternion,\n\
         # ORDER x, y, z, w (ROS order; w is last). The camera frame is the optical frame\n\
         # (REP 103 *_optical_frame: x right, y down, z forward).\n\
         # {z_note}\n\
         # ROS 2: ros2 run tf2_ros static_transform_publisher --x {} --y {} --z {} --qx {qx} --qy {qy} --qz {qz} --qw {qw} --frame-id {p} --child-frame-id {c}\n\
         # ROS 1: rosrun tf2_ros static_transform_publisher {} {} {} {qx} {qy} {qz} {qw} {p} {c}\n\
         # The same transform as a 4×4, row-major, millimetres:\n",
        t.x, t.y, t.z, t.x, t.y, t.z
    ));
    out.push_str(&matrix_text(iso, "#   "));
    let f = yaml_float;
    out.push_str(&format!(
        "header:\n  frame_id: {p}\nchild_frame_id: {c}\ntransform:\n  translation:\n    x: {}\n    y: {}\n    z: {}\n  rotation:\n    x: {}\n    y: {}\n    z: {}\n    w: {}\n",
        f(t.x),
        f(t.y),
        f(t.z),
        f(qx),
        f(qy),
        f(qz),
        f(qw)
    ));
    out
}

/// For the `htm-depth` model: a comment block saying that the rigid export
/// holds only after the camera's depths are scaled (empty otherwise).
pub fn depth_scale_note(map: &TargetMap) -> String {
    if map.depth_scale == 1.0 {
        return String::new();
    }
    format!(
        "# DEPTH SCALE {}: this calibration (model htm-depth) found the camera's depths off by\n\
         # that factor. The transform below is rigid and holds only for camera points scaled by\n\
         # it: p_camera = {} · deproject(u, v, depth) (equivalently, multiply every depth by it).\n",
        yaml_float(map.depth_scale),
        yaml_float(map.depth_scale)
    )
}

/// A float as YAML 1.1 and 1.2 both read it: shortest round-trip digits, no
/// exponent (YAML 1.1 wants a dot in `1.0e-7`), always with a decimal point.
pub fn yaml_float(v: f64) -> String {
    let s = format!("{v}");
    if s.contains('.') || !v.is_finite() {
        s
    } else {
        s + ".0"
    }
}

/// A transform's 4×4 (row-major, mm), one row per line, each line prefixed.
pub fn matrix_text(iso: &Isometry3<f64>, prefix: &str) -> String {
    let h: Matrix4<f64> = iso.to_homogeneous();
    (0..4)
        .map(|i| {
            let row: Vec<String> = (0..4).map(|j| format!("{:?}", h[(i, j)])).collect();
            format!("{prefix}{}\n", row.join(" "))
        })
        .collect()
}

/// The pen tip as DENSO tool data (X, Y, Z, RX, RY, RZ: the tool frame in the
/// flange frame, mm and degrees): X, Y fitted, Z = `pen_z` (the pen's length
/// below the flange, which the planar model cannot see), tool axes parallel
/// to the flange's (RX = RY = RZ = 0).
pub fn denso_tool(map: &TargetMap, pen_z: f64) -> DensoPose {
    DensoPose::new(map.pen[0], map.pen[1], pen_z, 0.0, 0.0, 0.0)
}

/// [`denso_tool`] as text for the operator: the six numbers, what they are and
/// the P-type literal to paste.
pub fn denso_tool_text(map: &TargetMap, pen_z: f64) -> String {
    let t = denso_tool(map, pen_z);
    depth_scale_note(map)
        + &format!(
            "# tabletcal: the pen tip as DENSO tool data (tool frame in the flange frame).\n\
         # Units mm and degrees. X, Y are fitted; Z is the pen length given at export\n\
         # (not observable by the planar calibration); RX = RY = RZ = 0: tool axes = flange axes.\n\
         X = {:.4}\nY = {:.4}\nZ = {:.4}\nRX = 0\nRY = 0\nRZ = 0\n\
         # as a position literal: P({:.4}, {:.4}, {:.4}, 0, 0, 0)\n",
            t.x, t.y, t.z, t.x, t.y, t.z
        )
}

#[cfg(test)]
mod tests {
    use std::ops::ControlFlow;

    use super::*;
    use crate::calibration::{FitSettings, Model, calibrate};
    use crate::dataset::Dataset;
    use crate::usage::TargetRequest;

    fn paper_map() -> TargetMap {
        let ds = Dataset::from_json(include_str!("../../../../fixtures/sato2023.json")).unwrap();
        let mut s = FitSettings::fast(Model::HTM, 1);
        s.bounds = ds.stage1_bounds(ModelKind::Htm, false);
        s.stage2_bounds = ds.stage2_bounds();
        let c = calibrate(&ds.problem(), &ds.intrinsics, &s, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
        TargetMap::from_calibration(&c).unwrap()
    }

    #[test]
    fn json_round_trip_gives_the_same_targets() {
        let m = paper_map();
        let text = TransformsFile::from_map(&m, None, Some(150.0)).to_json();
        assert!(text.contains("\"hand→camera\""), "{text}");
        let back = TransformsFile::from_json(&text).unwrap().to_map().unwrap();
        for (u, v, d, yaw) in [(338.0, 244.0, 169.2, 0.0), (150.0, 120.0, 168.0, 80.0)] {
            let a = m.target(&TargetRequest::pixel(u, v, d, yaw)).unwrap();
            let b = back.target(&TargetRequest::pixel(u, v, d, yaw)).unwrap();
            assert!(
                (a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9,
                "{a:?} {b:?}"
            );
        }
    }

    #[test]
    fn edited_or_broken_files_are_refused_with_their_path() {
        let m = paper_map();
        let f = TransformsFile::from_map(&m, None, None);
        let mut bad = f.clone();
        bad.transforms.hand_to_camera.quaternion_xyzw[0] += 0.01;
        let e = bad.to_map().unwrap_err().to_string();
        assert!(e.contains("transforms.hand→camera.quaternion_xyzw"), "{e}");
        let mut bad = f.clone();
        bad.transforms.base_to_tablet.matrix[0][0] *= 2.0;
        let e = bad.to_map().unwrap_err().to_string();
        assert!(e.contains("not a rotation"), "{e}");
        let text = f.to_json().replace("\"mm_per_css_px\"", "\"mm_per_px\"");
        let e = TransformsFile::from_json(&text).unwrap_err().to_string();
        assert!(e.contains("mm_per_px"), "{e}");
        let e = TransformsFile::from_json("{}").unwrap_err().to_string();
        assert!(e.contains("missing field"), "{e}");
    }

    #[test]
    fn yaml_and_tool_texts_carry_the_numbers() {
        let m = paper_map();
        let y = ros_static_transform_yaml(&m, &RosFrames::default(), None);
        assert!(
            y.contains("frame_id: flange\nchild_frame_id: camera_color_optical_frame\n"),
            "{y}"
        );
        assert!(y.contains("ORDER x, y, z, w"), "{y}");
        let x = m.hand_to_camera.translation.vector.x / 1000.0;
        assert!(y.contains(&format!("    x: {x}\n")), "{y}");
        assert_eq!(yaml_float(0.0), "0.0");
        assert_eq!(yaml_float(1e-7), "0.0000001");
        assert_eq!(yaml_float(-2.5), "-2.5");
        let t = denso_tool_text(&m, 150.0);
        assert!(
            t.contains(&format!("X = {:.4}", m.pen[0])) && t.contains("Z = 150.0000"),
            "{t}"
        );
    }
}
