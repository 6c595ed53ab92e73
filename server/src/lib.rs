//! tabletcal: calibrate an eye-in-hand camera and a hand-made pen in one go, with a
//! tablet computer as both the target and the measuring instrument (Sato 2023).
//!
//! # Layout
//! - [`geometry`]: rotations in degrees, DENSO poses ↔ transforms, the pinhole camera.
//! - [`camera`]: RGB-D frames and their sources (files, simulated, RealSense).
//! - [`vision`]: landmark blobs → (u, v, depth) per landmark id, pure.
//! - [`sim`]: the simulated cell (ground truth shared by the simulated robot,
//!   camera and tablet).
//! - [`cli`]: the `tabletcal` command line (the binary only parses and dispatches).
//!
//! Pure modules (geometry, calibration, vision) take inputs and return values:
//! no tokio, no logging. Sockets, tasks and logging live at the edges.

pub mod camera;
pub mod cli;
pub mod geometry;
pub mod sim;
pub mod vision;
