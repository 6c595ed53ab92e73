//! Exports of a 3-D calibration ([`crate::calibration::rigid`]): every
//! transform with its real z. The named-transform JSON
//! (`"format": "tabletcal-transforms-3d"`: hand→camera, base→hand at the
//! capture pose, base→tablet and the pen tip, in the conventions of
//! [`super::export::CONVENTIONS`]), the hand→camera ROS static-transform YAML
//! and 4×4, and the pen tip as DENSO tool data, z included. Under the height
//! gauge (every pose straight down) the camera's z is 0 by convention and the
//! files say so. Pure: strings and values; the CLI writes the files.

use serde::Serialize;

use super::export::{
    CONVENTIONS, NamedTransform, PenTip, RosFrames, Transforms, Units, matrix_text, named, ros_yaml,
};
use crate::calibration::rigid::Calibration3d;
use crate::geometry::Intrinsics;

/// The `format` of a 3-D transforms export.
pub const FORMAT_3D: &str = "tabletcal-transforms-3d";

/// The named-transform export of a 3-D calibration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Transforms3dFile {
    /// Always [`FORMAT_3D`].
    pub format: &'static str,
    /// Units of every number.
    pub units: Units,
    /// How to read the transforms.
    pub conventions: &'static str,
    /// `"htm3d"`.
    pub model: &'static str,
    /// The transforms, z included.
    pub transforms: Transforms,
    /// The pen tip in the hand frame, z included.
    #[serde(rename = "hand→pen_tip")]
    pub pen_tip: PenTip,
    /// Camera intrinsics, px.
    pub intrinsics: Intrinsics,
    /// mm per CSS px of the tablet.
    pub mm_per_css_px: f64,
    /// The height gauge, when every pose looked straight down (see
    /// [`crate::calibration::rigid`]).
    pub gauge: Option<String>,
}

fn gauge_fields(cal: &Calibration3d) -> &'static [&'static str] {
    if cal.fit.gauge.is_some() { &["z"] } else { &[] }
}

/// The named-transform export of `cal`.
pub fn transforms_3d(cal: &Calibration3d) -> Transforms3dFile {
    let p = &cal.fit.params;
    let unseen = gauge_fields(cal);
    let t = |parent: &str, child: &str, meaning: &str, iso, unseen: &[&str]| -> NamedTransform {
        named(parent, child, meaning, &iso, unseen)
    };
    Transforms3dFile {
        format: FORMAT_3D,
        units: Units::standard(),
        conventions: CONVENTIONS,
        model: "htm3d",
        transforms: Transforms {
            hand_to_camera: t(
                "hand",
                "camera",
                "the camera's optical frame in the hand (flange) frame: p_hand = T·p_camera",
                p.hand_to_camera.to_isometry(),
                unseen,
            ),
            base_to_hand_at_capture: t(
                "base",
                "hand",
                "the hand at the capture pose (captures[0]), as the controller reported it",
                cal.capture_pose.to_isometry(),
                &[],
            ),
            base_to_tablet: t(
                "base",
                "tablet",
                "the tablet page in the base frame: p_base = T·(k·x_css, k·y_css, 0)",
                p.base_to_tablet.to_isometry(),
                &[],
            ),
        },
        pen_tip: PenTip {
            x_mm: p.pen_tip[0],
            y_mm: p.pen_tip[1],
            z_mm: Some(p.pen_tip[2]),
        },
        intrinsics: cal.intrinsics,
        mm_per_css_px: cal.mm_per_css_px,
        gauge: cal.fit.gauge.clone(),
    }
}

/// Where the exported camera z comes from, for the YAML's comment.
fn z_note(cal: &Calibration3d) -> &'static str {
    if cal.fit.gauge.is_some() {
        "z is 0 BY CONVENTION: every calibration pose looked straight down, so the camera's\n\
         #   height on the hand could not be told from the pen's; the pen tool data is relative to it."
    } else {
        "z was fitted by the 3-D model (tilted captures pin it)."
    }
}

/// The hand→camera ROS static-transform YAML of `cal`, z included.
pub fn ros_yaml_3d(cal: &Calibration3d, frames: &RosFrames) -> String {
    ros_yaml(
        &cal.fit.params.hand_to_camera.to_isometry(),
        frames,
        z_note(cal),
    )
}

/// The hand→camera 4×4 of `cal` as text.
pub fn matrix_text_3d(cal: &Calibration3d) -> String {
    format!(
        "# tabletcal hand→camera (3-D model): the camera optical frame in the hand (flange) frame,\n\
         # p_hand = T · p_camera; 4×4 row-major, mm. {}\n{}",
        z_note(cal).replace("\n#   ", " "),
        matrix_text(&cal.fit.params.hand_to_camera.to_isometry(), "")
    )
}

/// The pen tip of `cal` as DENSO tool data, z fitted.
pub fn denso_tool_text_3d(cal: &Calibration3d) -> String {
    let [x, y, z] = cal.fit.params.pen_tip;
    let gauge = if cal.fit.gauge.is_some() {
        "# Z is relative to the camera's z, held at 0 (every calibration pose looked straight down).\n"
    } else {
        ""
    };
    format!(
        "# tabletcal: the pen tip as DENSO tool data (tool frame in the flange frame), 3-D model.\n\
         # Units mm and degrees. X, Y, Z fitted; RX = RY = RZ = 0: tool axes = flange axes.\n\
         {gauge}X = {x:.4}\nY = {y:.4}\nZ = {z:.4}\nRX = 0\nRY = 0\nRZ = 0\n\
         # as a position literal: P({x:.4}, {y:.4}, {z:.4}, 0, 0, 0)\n"
    )
}
