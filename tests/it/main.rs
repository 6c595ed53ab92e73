//! tabletcal's integration tests: one binary, one module per topic.
//! Each test talks to real parts (loopback TCP on port 0, the simulators,
//! headless Chromium) and every wait has a deadline.

// The simulated cell's ground truth as the library exposes it.
mod sim_cell;

// Camera frames, the simulated camera and landmark detection.
mod vision;
