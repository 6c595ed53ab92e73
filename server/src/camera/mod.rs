//! Where camera frames come from: the [`FrameSource`] trait with its
//! implementations. The [`Frame`] itself (colour, depth aligned to colour
//! with its scale, intrinsics, time of capture) is the engine's
//! ([`crate::vision::Frame`]): vision works on it without knowing cameras.
//!
//! - [`file`](mod@file): a frame saved as three files (colour PNG, 16-bit depth PNG,
//!   `camera.json`), the same files the daemon saves for every capture, so any
//!   capture can be re-run offline; [`pages`] adds a coded capture's pages.
//! - `crate::sim::camera`: renders what the camera sees from the simulated cell.
//! - `realsense` (cargo feature `realsense`, off by default): an Intel RealSense
//!   device or `.bag` recording through librealsense2; its settings and the
//!   device-independent sentences are in [`realsense_settings`], in every build.
//! - [`exec`]: an external grabber program that writes a capture folder.
//! - [`source`]: the `--camera` value (files, RealSense, recording, grabber)
//!   and opening it, with a RealSense that is re-opened when it comes back.
//! - [`check`]: the camera check's verdict on one capture, in words.
//!
//! This module owns no detection (see [`crate::vision`]) and no tasks: capture
//! is blocking, so the daemon calls it from a blocking thread. A capture may
//! take several frames (one per pattern the tablet shows): each
//! [`FrameSource::capture`] returns a frame of the scene as it is when called.

use std::path::PathBuf;

pub use crate::vision::{DepthImage, Frame, InvalidFrame};

pub mod check;
pub mod exec;
pub mod file;
pub mod pages;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod realsense_settings;
pub mod source;

pub use file::FileSource;

/// Something that captures frames: a device, a folder of files, a simulator.
///
/// # Implementation
/// `capture` blocks until a frame is available (or fails); it must return a frame
/// that passes [`Frame::validate`], with depth aligned to colour, and must not
/// panic on a device or file that misbehaves: it returns a [`CameraError`].
/// A live camera returns a frame exposed after the call began (callers take
/// several frames per capture, changing what the tablet shows in between).
pub trait FrameSource: Send {
    /// A short human description ("files in captures/0003", "simulated SR300").
    fn describe(&self) -> String;

    /// Whether the frames are taken now, of what is in front of the camera
    /// (a device, a simulator): only then can a capture show the tablet's
    /// pages one by one and difference them. Replayed files are not.
    fn is_live(&self) -> bool {
        true
    }

    /// Captures one frame.
    ///
    /// # Errors
    /// Whatever kept the source from producing a valid frame.
    fn capture(&mut self) -> Result<Frame, CameraError>;
}

/// Why a frame could not be captured, read or written.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// An image file is not a readable PNG of the expected kind (or is truncated).
    #[error("{}: {what}", path.display())]
    Image {
        /// The file.
        path: PathBuf,
        /// What was wrong with it.
        what: String,
    },
    /// The camera description (`camera.json`) is malformed.
    #[error("{}: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        source: serde_json::Error,
    },
    /// The parts of a frame disagree (sizes, scale).
    #[error("invalid frame: {0}")]
    Invalid(String),
    /// The device failed or refused what it was asked (RealSense).
    #[error("camera device: {0}")]
    Device(String),
    /// There is no such camera to open (none plugged in, another serial
    /// number, a build without the driver): the sentence says which.
    #[error("{0}")]
    NotConnected(String),
    /// The external grabber program failed, timed out or wrote a bad capture.
    #[error("camera grabber: {0}")]
    Grabber(String),
}

impl From<InvalidFrame> for CameraError {
    fn from(e: InvalidFrame) -> Self {
        CameraError::Invalid(e.0)
    }
}
