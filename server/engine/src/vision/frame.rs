//! One RGB-D frame as vision works on it: colour, depth aligned to colour
//! with its scale, the intrinsics, the time of capture. Cameras (the server's
//! `camera` module) produce it; nothing here knows where it came from.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use image::{ImageBuffer, Luma, RgbImage};

use crate::geometry::Intrinsics;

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
    /// [`InvalidFrame`] naming what disagrees.
    pub fn validate(&self) -> Result<(), InvalidFrame> {
        let (w, h) = self.colour.dimensions();
        if w == 0 || h == 0 {
            return Err(InvalidFrame(format!("the colour image is empty ({w}×{h})")));
        }
        if self.depth.dimensions() != (w, h) {
            let (dw, dh) = self.depth.dimensions();
            return Err(InvalidFrame(format!(
                "the depth image is {dw}×{dh} but the colour image is {w}×{h} (depth must be aligned to colour)"
            )));
        }
        if (self.intrinsics.width, self.intrinsics.height) != (w, h) {
            return Err(InvalidFrame(format!(
                "the intrinsics are for {}×{} but the images are {w}×{h}",
                self.intrinsics.width, self.intrinsics.height
            )));
        }
        if !(self.depth_scale_mm.is_finite() && self.depth_scale_mm > 0.0) {
            return Err(InvalidFrame(format!(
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

/// Why a [`Frame`]'s parts disagree (sizes, scale), in words.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid frame: {0}")]
pub struct InvalidFrame(pub String);
