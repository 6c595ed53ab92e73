//! Using a calibration (issue 9): the run-time pixel-to-target mapping, exports
//! for other software (named-transform JSON, a ROS static-transform YAML, DENSO
//! tool data) and their import, pen re-calibration after a tool change, and the
//! drift check. Pure: values in, values out; the CLI and the HTTP endpoint are
//! the edges.
//!
//! - [`map`]: [`TargetMap`] and [`TargetMap::target`].
//! - [`area`]: the calibrated area (the landmarks' hull).
//! - [`export`]: the named-transform JSON and its import, the ROS YAML, the
//!   4×4, DENSO tool data.

pub mod area;
pub mod export;
pub mod map;

pub use area::Area;
pub use export::{ImportError, RosFrames, TransformsFile};
pub use map::{
    Aim, HandTarget, LandmarkRef, MapError, Stage2Map, Stages, TargetError, TargetMap,
    TargetRequest, TouchErrors, Uncertainty,
};
