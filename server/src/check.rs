//! The touch-error check: the robot proves a calibration by touching each
//! landmark by itself (the paper's Tables 9 and 12). The plan, the trial
//! records and the report are the engine's ([`engine::check`], re-exported
//! here); [`run()`](run::run) moves the arm (async, over `dyn Robot` and the hub's
//! touches, every target through the motion guard).

mod run;

pub use engine::check::*;
pub use run::{CheckJob, Persist, StopSignal, run, verify};
