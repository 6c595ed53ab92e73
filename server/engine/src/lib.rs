//! tabletcal's pure core: values in, values out. No tokio, no sockets, no
//! logging, no file reading: the manifest has none of those dependencies, as
//! `protocol/`'s has none, so the compiler enforces what these docs promise.
//! The server (`tabletcal`) reads the files, owns the tasks and the devices,
//! and re-exports these modules under the same names
//! (`tabletcal::calibration`, …).
//!
//! # Layout
//! - [`geometry`]: rotations in degrees, DENSO poses ↔ transforms, the pinhole
//!   camera, the workspace box.
//! - [`numeric`]: seeded Gaussian draws, erf and central-difference
//!   Jacobians, shared by the modules.
//! - [`area`]: the calibrated area, the convex hull of the landmarks (pure 2-D
//!   geometry, used by the quality report and the run-time mapping).
//! - [`calibration`]: the paper's models, F¹/F², differential evolution and the
//!   two-stage fit, and its quality (held-out error, uncertainty, warnings).
//! - [`dataset`]: the versioned dataset format, parsed and validated from text.
//! - [`vision`]: an RGB-D [`vision::Frame`] and the landmark layout in, one
//!   (u, v, depth) per landmark id out.
//! - [`usage`]: using a calibration: pixel-to-target, exports and their import,
//!   pen re-calibration after a tool change, the drift check.
//! - [`autotouch`]: the robot collecting its own touches: the pen and the
//!   screen from contacts alone, and the touch plan (the server moves the arm).
//! - [`check`]: the touch-error check's plan, trials and report (the server
//!   moves the arm).

pub mod area;
pub mod autotouch;
pub mod calibration;
pub mod check;
pub mod dataset;
pub mod geometry;
pub mod numeric;
pub mod usage;
pub mod vision;
