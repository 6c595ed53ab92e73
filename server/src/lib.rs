//! tabletcal: calibrate an eye-in-hand camera and a hand-made pen in one go, with a
//! tablet computer as both the target and the measuring instrument (Sato 2023).
//!
//! # Layout
//! - [`geometry`]: rotations in degrees, DENSO poses ↔ transforms, the pinhole camera.
//! - [`calibration`]: the paper's models, F¹/F², differential evolution and the
//!   two-stage fit (pure).
//! - [`dataset`]: the versioned dataset file format and its validation.
//! - [`robot`]: the `Robot` trait, the b-CAP client (connection, client,
//!   actor) and the motion guard.
//! - [`camera`]: RGB-D frames and their sources (files, simulated, RealSense).
//! - [`vision`]: landmark blobs → (u, v, depth) per landmark id, pure.
//! - [`sim`]: the simulated cell (ground truth shared by the simulated robot,
//!   camera and tablet).
//! - [`cli`]: the `tabletcal` command line (the binary only parses and dispatches).
//! - [`tablet`]: the tablet hub (connected tablets, what they show, Δ in px and mm).
//! - [`http`]: the axum router: tablet page, tablet WebSocket, token auth,
//!   same-origin rules, limits, the accept loop.
//! - [`admission`]: who gets a connection (per-peer and total caps that
//!   never make anyone wait), for every listener.
//! - [`daemon`]: `Config` and `run(config, listener, shutdown)`.
//! - [`usage`]: using a calibration: pixel-to-target, exports and import, pen
//!   re-calibration after a tool change, the drift check (pure).
//! - [`console`]: the operator console: REST API, event WebSocket, orchestration.
//! - [`session`]: durable sessions (one directory each, fsynced log, export).
//! - [`check`]: the touch-error check (plan, guarded motion, report).
//! - [`devices`]: the robot, camera, simulated operator and motion-guard box the
//!   daemon is given.
//!
//! Pure modules (geometry, calibration, vision) take inputs and return values:
//! no tokio, no logging. Sockets, tasks and logging live at the edges.

pub mod admission;
pub mod calibration;
pub mod camera;
pub mod check;
pub mod cli;
pub mod console;
pub mod daemon;
pub mod dataset;
pub mod devices;
pub mod geometry;
pub mod http;
pub mod robot;
pub mod session;
pub mod sim;
pub mod tablet;
pub mod usage;
pub mod vision;
