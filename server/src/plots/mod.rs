//! The SVG plots, drawn with plotters' SVG backend (real axes in mm, ticks,
//! legends and a colour bar rather than hand-placed SVG). Pure: values in, an
//! SVG string out.
//!
//! - [`residuals`]: landmarks and residual arrows in the robot base frame
//!   (the paper's Figs. 3, 6 and 7).
//! - [`error_map`]: the predicted touching-error map over the page.

pub mod error_map;
pub mod residuals;
