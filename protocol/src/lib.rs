//! Pure wire formats of tabletcal. Nothing here touches a socket, a clock or a
//! logger: bytes and JSON go in, typed values come out, and back.
//!
//! # Layout
//! - [`bcap`]: DENSO b-CAP: packet framing, VARIANTs, typed requests and
//!   replies, HRESULTs (the robot client and the simulated controller share it).
//! - [`layout`]: where the tablet page draws its landmarks (CSS px) and how CSS px
//!   convert to millimetres on a given screen. Shared by the page protocol, the
//!   vision module (blob ↔ landmark assignment) and the calibration datasets.
//! - [`tablet`]: the JSON messages between the tablet page and the daemon
//!   (hello, show, contact, ack, typed errors), versioned and strict.
#![deny(missing_docs)]

pub mod bcap;
pub mod layout;
pub mod tablet;
