//! What a caller asks of a [`super::TargetMap`] ([`TargetRequest`]: the
//! [`Aim`], the hand orientation, the [`Stages`]) and why it can be refused
//! ([`TargetError`], [`MapError`]).

use serde::{Deserialize, Serialize};

use super::*;

/// Why a calibration cannot be turned into a [`TargetMap`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapError {
    /// The calibration's numbers do not make a usable map.
    #[error("unusable calibration: {0}")]
    Invalid(String),
}

/// Why a target could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TargetError {
    /// An input is NaN or infinite.
    #[error("{what} must be a finite number, got {value}")]
    NotFinite {
        /// Which input.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// The depth is zero or negative.
    #[error("depth must be positive (mm along the optical axis), got {0}")]
    Depth(f64),
    /// The pixel is not on the sensor.
    #[error("pixel ({u}, {v}) lies outside the {width}×{height} image")]
    OffImage {
        /// Column, px.
        u: f64,
        /// Row, px.
        v: f64,
        /// Image width, px.
        width: u32,
        /// Image height, px.
        height: u32,
    },
    /// The point lies outside the calibrated tablet area.
    #[error(
        "the point (base x {x:.1}, y {y:.1} mm) lies {distance_mm:.1} mm outside the calibrated \
         tablet area (the hull of the {landmarks} landmarks, {tolerance_mm} mm tolerance): the \
         calibration is not known to hold there; allow extrapolation to aim there anyway"
    )]
    OutsideArea {
        /// Where the tool tip would go, base x mm.
        x: f64,
        /// Where the tool tip would go, base y mm.
        y: f64,
        /// Distance outside the hull, mm.
        distance_mm: f64,
        /// Tolerance used, mm.
        tolerance_mm: f64,
        /// Landmarks spanning the area.
        landmarks: usize,
    },
}

/// The point to put the tool tip on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Aim {
    /// A pixel of an image taken at the capture pose, with the depth there
    /// (mm along the optical axis, as the SR300's aligned depth gives it).
    Pixel {
        /// Column, px.
        u: f64,
        /// Row, px.
        v: f64,
        /// Depth, mm.
        depth: f64,
    },
    /// A point in the camera frame at the capture pose (x right, y down, z
    /// along the optical axis), mm.
    Camera {
        /// x, mm.
        x: f64,
        /// y, mm.
        y: f64,
        /// z, mm.
        z: f64,
    },
}

/// Which stages to apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stages {
    /// As calibrated: stages 1 + 2 when the calibration has stage 2, else 1.
    #[default]
    Calibrated,
    /// Stage 1 only.
    Stage1,
}

/// A target request.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TargetRequest {
    /// The point.
    pub aim: Aim,
    /// The hand orientation to touch with (the pen offset depends on it).
    pub orientation: HandOrientation,
    /// Hand z to put in the returned pose, mm. The planar model does not
    /// know the height at which the tip touches; without it only x, y and
    /// the orientation are returned.
    pub hand_z: Option<f64>,
    /// Stages to apply.
    pub stages: Stages,
    /// Aim outside the calibrated area too (the result says so).
    pub allow_extrapolation: bool,
}

impl TargetRequest {
    /// A request for a pixel with depth at yaw φ (the paper's hand yaw), as
    /// calibrated, refusing extrapolation.
    pub fn pixel(u: f64, v: f64, depth: f64, yaw_deg: f64) -> Self {
        TargetRequest {
            aim: Aim::Pixel { u, v, depth },
            orientation: HandOrientation::Yaw(yaw_deg),
            hand_z: None,
            stages: Stages::Calibrated,
            allow_extrapolation: false,
        }
    }
}
