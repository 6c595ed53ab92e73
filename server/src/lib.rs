//! tabletcal: calibrate an eye-in-hand camera and a hand-made pen in one go, with a
//! tablet computer as both the target and the measuring instrument (Sato 2023).
//!
//! # Layout
//! The pure core is the `engine` crate (`server/engine/`: no tokio, no
//! logging, no file reading, by its manifest); its modules are re-exported
//! here under the same names, and where the server adds the edges (reading a
//! file, moving the arm) the module of the same name here holds both:
//! - [`geometry`]: rotations in degrees, DENSO poses ↔ transforms, the pinhole
//!   camera, the workspace box (engine).
//! - [`numeric`]: seeded Gaussian draws and the other shared numeric helpers
//!   (engine).
//! - [`calibration`]: the paper's models, F¹/F², differential evolution, the
//!   two-stage fit and its quality report (engine).
//! - [`vision`]: an RGB-D frame → (u, v, depth) per landmark id (engine).
//! - [`dataset`]: the versioned dataset format and its validation (engine),
//!   and reading the file.
//! - [`usage`]: using a calibration: pixel-to-target, exports and import, pen
//!   re-calibration after a tool change, the drift check (engine), and
//!   reading their files.
//! - [`check`]: the touch-error check: plan and report (engine), and the
//!   guarded motion.
//!
//! The edges:
//! - [`robot`]: the `Robot` trait, the b-CAP client (connection, client,
//!   actor) and the motion guard.
//! - [`camera`]: the sources of RGB-D frames (files, simulated, RealSense).
//! - [`sim`]: the simulated cell (ground truth shared by the simulated robot,
//!   camera and tablet) and the synthetic datasets built from it.
//! - [`tablet`]: the tablet hub (connected tablets, what they show, Δ in px and mm).
//! - [`autotouch`]: the robot collects the touches itself: the pen and the
//!   screen from contacts alone and the touch plan (engine), and the driver
//!   loop over the arm and the tablet.
//! - [`session`]: durable sessions (one directory each, fsynced log, export).
//! - [`console`]: the operator console: one file per flow over the devices,
//!   the hub and the sessions.
//! - [`plots`]: the SVG plots, drawn with plotters: residual arrows (the
//!   paper's Figs. 3, 6, 7) and the predicted touching-error map.
//! - [`report`]: the calibration report to keep, one self-contained HTML file
//!   (`tabletcal report` and the console's report link).
//! - [`http`]: the axum router: tablet page, tablet WebSocket, the console's
//!   REST API and event WebSocket, token auth, same-origin rules, limits, the
//!   accept loop.
//! - [`opencv`]: runs OpenCV's PnP and hand–eye methods (the classical
//!   baseline's study script) in a Python process.
//! - [`admission`]: who gets a connection (per-peer and total caps that
//!   never make anyone wait), for every listener.
//! - [`daemon`]: `Config` and `run(config, listener, shutdown)`.
//! - [`devices`]: the robot, camera, simulated operator and motion-guard box the
//!   daemon is given.
//! - [`cli`]: the `tabletcal` command line (the binary only parses and dispatches).

pub use engine::{area, calibration, geometry, numeric, vision};

pub mod admission;
pub mod autotouch;
pub mod camera;
pub mod check;
pub mod cli;
pub mod console;
pub mod daemon;
pub mod dataset;
pub mod devices;
pub mod http;
pub mod opencv;
pub mod plots;
pub mod report;
pub mod robot;
pub mod session;
pub mod sim;
pub mod tablet;
pub mod usage;
