//! Camera frames and where they come from: the [`Frame`] type (colour, depth
//! aligned to colour with its scale, intrinsics, time of capture) and the
//! [`FrameSource`] trait with its implementations.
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
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use image::{ImageBuffer, Luma, RgbImage};

use crate::geometry::Intrinsics;

pub mod check;
pub mod exec;
pub mod file;
pub mod pages;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod realsense_settings;
pub mod source;

pub use file::FileSource;

/// A depth image: one `u16` per pixel, depth along the optical axis in units of
/// [`Frame::depth_scale_mm`]; 0 means "no depth here" (a dropout).
pub type DepthImage = ImageBuffer<Luma<u16>, Vec<u16>>;

/// One RGB-D frame with everything needed to interpret it.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The colour image (8-bit RGB).
    pub colour: RgbImage,
    /// The depth image, aligned to the colour image pixel for pixel.
    pub depth: DepthImage,
    /// Millimetres per depth unit (the SR300 reports ≈ 0.125 mm).
    pub depth_scale_mm: f64,
    /// The colour stream's intrinsics (depth is aligned to it, so they hold for
    /// both images).
    pub intrinsics: Intrinsics,
    /// When the frame was captured.
    pub captured_at: SystemTime,
}

impl Frame {
    /// Checks that the parts agree: non-empty images of the same size as the
    /// intrinsics say, and a positive finite depth scale.
    ///
    /// # Errors
    /// [`CameraError::Invalid`] naming what disagrees.
    pub fn validate(&self) -> Result<(), CameraError> {
        let (w, h) = self.colour.dimensions();
        if w == 0 || h == 0 {
            return Err(CameraError::Invalid(format!(
                "the colour image is empty ({w}×{h})"
            )));
        }
        if self.depth.dimensions() != (w, h) {
            let (dw, dh) = self.depth.dimensions();
            return Err(CameraError::Invalid(format!(
                "the depth image is {dw}×{dh} but the colour image is {w}×{h} (depth must be aligned to colour)"
            )));
        }
        if (self.intrinsics.width, self.intrinsics.height) != (w, h) {
            return Err(CameraError::Invalid(format!(
                "the intrinsics are for {}×{} but the images are {w}×{h}",
                self.intrinsics.width, self.intrinsics.height
            )));
        }
        if !(self.depth_scale_mm.is_finite() && self.depth_scale_mm > 0.0) {
            return Err(CameraError::Invalid(format!(
                "depth scale {} mm/unit is not a positive number",
                self.depth_scale_mm
            )));
        }
        Ok(())
    }

    /// Depth at pixel (x, y) in mm, or `None` for a dropout or a pixel off the image.
    pub fn depth_mm(&self, x: u32, y: u32) -> Option<f64> {
        if x >= self.depth.width() || y >= self.depth.height() {
            return None;
        }
        match self.depth.get_pixel(x, y).0[0] {
            0 => None,
            raw => Some(f64::from(raw) * self.depth_scale_mm),
        }
    }

    /// Milliseconds since the Unix epoch of [`Frame::captured_at`] (0 before 1970).
    pub fn captured_at_unix_ms(&self) -> u64 {
        self.captured_at
            .duration_since(UNIX_EPOCH)
            .map(|d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX))
            .unwrap_or(0)
    }

    /// The time `ms` milliseconds after the Unix epoch.
    pub fn time_from_unix_ms(ms: u64) -> SystemTime {
        UNIX_EPOCH + Duration::from_millis(ms)
    }
}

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
