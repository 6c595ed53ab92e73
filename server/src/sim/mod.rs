//! The simulated cell: a ground truth that the simulated robot, camera and tablet
//! share, so that the whole workflow runs without hardware and the tests can
//! measure the calibration against known answers.
//!
//! - [`cell`]: the ground-truth geometry (camera in hand, pen tip, tablet pose,
//!   intrinsics, screen, layout) and the exact forward models on it.
//! - [`controller`]: the simulated DENSO controller, a b-CAP server.
//! - [`tablet`]: a simulated tablet page (WebSocket client) that reports pen touches.
//! - [`camera`]: what the hand camera sees of the cell, rendered (a frame source).
//! - [`noise`]: the cell's error sources, explicit and seeded.
//! - [`world`]: the running simulated cell (controller, b-CAP client, tablet, camera).
//! - [`devices`]: the devices a daemon drives in the simulated cell.
//! - [`operator`]: the simulated operator who jogs the pen onto a landmark.
//! - [`synth`]: datasets drawn from a cell (noise-free or with seeded noise)
//!   and fresh check landmarks, to test the calibration and its quality
//!   estimates against the truth.
//! - [`recording`]: version-2 datasets of a cell (several captures, a dense
//!   grid, touches anywhere), seeded.
//! - [`classical`]: the classical hand–eye protocol on a cell (AX = XB
//!   captures, four pivot touches), held-out poses and touching errors.

pub mod camera;
pub mod cell;
pub mod classical;
pub mod controller;
pub mod devices;
pub mod noise;
pub mod operator;
pub mod recording;
pub mod synth;
pub mod tablet;
pub mod world;
