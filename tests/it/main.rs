//! tabletcal's integration tests: one binary, one module per topic.
//! Each test talks to real parts (loopback TCP on port 0, the simulators,
//! headless Chromium) and every wait has a deadline.

// The architecture the docs promise: a pure engine, no import cycles, short files.
mod architecture;

// The simulated cell's ground truth as the library exposes it.
mod sim_cell;

// b-CAP: the robot client against the simulated DENSO controller over loopback TCP.
mod bcap;
// The tablet protocol over real sockets: the daemon and the simulated tablet.
mod tablet;
// The real tablet page in headless Chromium (DevTools protocol).
mod browser;
// Calibration quality: held-out error, uncertainty, warnings, model comparison.
mod quality;
// The calibration engine: the paper's tables, many seeds, simulated cells, bad datasets.
mod calibration;
// Dataset files: version 2 recorded and fitted, version 1 as version 2, bad files named.
mod dataset;
// The 3-D model: exact recovery, the gauge, a bad sample, targets from unseen poses.
mod rigid;
// The 3-D model's quality report: expected error against the real one, warnings.
mod rigid_quality;
// The planar model by weighted least squares against the paper's objective.
mod weighted;
// The classical baseline: OpenCV's PnP and AX = XB, the four-point pen, the study.
mod classical;
// Camera frames, the simulated camera and landmark detection.
mod vision;
// Camera sources without a camera: the exec: grabber, the camera check, an absent RealSense.
mod camera;
// Through librealsense itself: synthetic frames recorded by the SDK, played back.
#[cfg(feature = "realsense")]
mod realsense;
// Using a calibration: targets, exports and import, pen re-calibration, drift check.
mod usage;
// The whole workflow on the simulated cell: capture, record, calibrate, check.
mod workflow;
// The operator console over real sockets: record, the touch-error check, stop.
mod console;
// The console page as an operator meets it (Chromium, its own buttons, screenshots).
mod console_flow;
// The calibration report to keep: the console's report.html and `tabletcal report`.
mod report;
// The console's guided flow: the stepper, the status line, the check's progress.
mod console_steps;
// The robot collects the touches itself (hover, planner, driver, faults).
mod autotouch;
// The console's automatic touch collection.
mod console_autotouch;
// Durable sessions: SIGKILL after every acknowledged record, redo history.
mod sessions;
// Issue 20: connection hygiene, same-origin rules, the halt path, hostile input.
mod security;
