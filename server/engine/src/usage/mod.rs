//! Using a calibration: the run-time pixel-to-target mapping, exports
//! for other software (named-transform JSON, a ROS static-transform YAML, DENSO
//! tool data) and their import, pen re-calibration after a tool change, and the
//! drift check. Pure: values in, values out; the CLI and the HTTP endpoint are
//! the edges.
//!
//! - [`anywhere`]: targets from any hand pose with a 3-D calibration.
//! - [`map`]: [`TargetMap`] and [`TargetMap::target`].
//! - [`area`]: the calibrated area (the landmarks' hull; the crate's [`crate::area`]).
//! - [`export`]: the named-transform JSON and its import, the ROS YAML, the
//!   4×4, DENSO tool data.
//! - [`export3d`]: the same exports of a 3-D calibration, z included.
//! - [`file`](mod@file): a calibration, a transforms export or recorded touches,
//!   parsed from their text (the server reads the files).
//! - [`pen`]: re-fitting only the pen offset after a tool change.
//! - [`drift`]: the drift check (tablet shift vs camera vs tool).

pub mod anywhere;
pub use crate::area;
pub mod drift;
pub mod export;
pub mod export3d;
pub mod file;
pub mod map;
pub mod pen;

pub use area::Area;
pub use drift::{DriftReport, DriftThresholds, PlannedTouch, Sighting};
pub use export::{RosFrames, TransformsFile};
pub use file::{
    LoadError, Loaded, Observations, any_from_json, map_from_json, observations_from_json,
};
pub use map::{
    Aim, HandTarget, LandmarkRef, MapError, Stage2Map, Stages, TargetError, TargetMap,
    TargetRequest, TargetUncertainty, TouchErrors,
};
pub use pen::{PenError, PenFit, PenTouch, TouchTarget, refit_pen};
