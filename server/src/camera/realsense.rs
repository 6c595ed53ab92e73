//! An Intel RealSense camera (the paper's SR300, or any librealsense2 device)
//! as a [`FrameSource`]: colour and depth at 640×480, depth aligned to colour
//! by librealsense's `align` block, intrinsics of the colour stream and the
//! depth scale from the device.
//!
//! Behind the cargo feature `realsense` (off by default): it needs librealsense2
//! and its headers installed (not in Debian; build it from Intel's sources or
//! install Intel's packages), then
//! `cargo build --release --features tabletcal/realsense`. Nothing else in
//! tabletcal depends on this module; it cannot be tested without a device, so
//! it stays thin: every frame it returns passes [`Frame::validate`] and every
//! failure is a [`CameraError::Device`] saying what the library reported.

use std::collections::HashSet;
use std::time::{Duration, SystemTime};

use image::{ImageBuffer, Luma, Rgb, RgbImage};
use realsense_rust::config::Config;
use realsense_rust::context::Context;
use realsense_rust::frame::{ColorFrame, DepthFrame, FrameEx, PixelKind};
use realsense_rust::kind::{Rs2Format, Rs2StreamKind};
use realsense_rust::pipeline::{ActivePipeline, InactivePipeline};
use realsense_rust::processing_blocks::align::Align;

use super::{CameraError, DepthImage, Frame, FrameSource};
use crate::geometry::Intrinsics;

/// How long to wait for a frame set from the device.
const FRAME_TIMEOUT: Duration = Duration::from_secs(2);

/// A streaming RealSense device.
pub struct RealSense {
    pipeline: ActivePipeline,
    align: Align,
    width: usize,
    height: usize,
}

impl std::fmt::Debug for RealSense {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "RealSense({}×{})", self.width, self.height)
    }
}

fn device<E: std::fmt::Display>(what: &str) -> impl FnOnce(E) -> CameraError + '_ {
    move |e| CameraError::Device(format!("{what}: {e}"))
}

impl RealSense {
    /// Opens the first RealSense device and streams colour (RGB8) and depth
    /// (Z16) at `width`×`height`, 30 fps.
    ///
    /// # Errors
    /// [`CameraError::Device`] when there is no device or it refuses the streams.
    pub fn open(width: usize, height: usize) -> Result<Self, CameraError> {
        let context = Context::new().map_err(device("librealsense context"))?;
        if context.query_devices(HashSet::new()).is_empty() {
            return Err(CameraError::Device(
                "no RealSense device found: is it plugged in (USB 3)?".into(),
            ));
        }
        let pipeline = InactivePipeline::try_from(&context).map_err(device("pipeline"))?;
        let mut config = Config::new();
        config
            .enable_stream(
                Rs2StreamKind::Depth,
                None,
                width,
                height,
                Rs2Format::Z16,
                30,
            )
            .map_err(device("depth stream"))?;
        config
            .enable_stream(
                Rs2StreamKind::Color,
                None,
                width,
                height,
                Rs2Format::Rgb8,
                30,
            )
            .map_err(device("colour stream"))?;
        let pipeline = pipeline
            .start(Some(config))
            .map_err(device("starting the streams"))?;
        let align = Align::new(Rs2StreamKind::Color, 1).map_err(device("align block"))?;
        Ok(Self {
            pipeline,
            align,
            width,
            height,
        })
    }
}

impl FrameSource for RealSense {
    fn describe(&self) -> String {
        format!("RealSense {}×{}", self.width, self.height)
    }

    fn capture(&mut self) -> Result<Frame, CameraError> {
        let frames = self
            .pipeline
            .wait(Some(FRAME_TIMEOUT))
            .map_err(device("waiting for frames"))?;
        self.align.queue(frames).map_err(device("aligning"))?;
        let aligned = self
            .align
            .wait(FRAME_TIMEOUT)
            .map_err(device("waiting for aligned frames"))?;
        let captured_at = SystemTime::now();
        let colour: Vec<ColorFrame> = aligned.frames_of_type();
        let depth: Vec<DepthFrame> = aligned.frames_of_type();
        let (Some(colour), Some(depth)) = (colour.first(), depth.first()) else {
            return Err(CameraError::Device(
                "the frame set lacks a colour or a depth frame".into(),
            ));
        };
        let k = colour
            .stream_profile()
            .intrinsics()
            .map_err(device("colour intrinsics"))?;
        let depth_scale_mm =
            f64::from(depth.depth_units().map_err(device("depth units"))?) * 1000.0;
        let (w, h) = (colour.width() as u32, colour.height() as u32);
        let mut rgb = RgbImage::new(w, h);
        for (i, px) in colour.iter().enumerate() {
            let (x, y) = (i as u32 % w, i as u32 / w);
            let value = match px {
                PixelKind::Rgb8 { r, g, b } => [*r, *g, *b],
                PixelKind::Bgr8 { b, g, r } => [*r, *g, *b],
                _ => {
                    return Err(CameraError::Device(
                        "the colour stream is not RGB8/BGR8".into(),
                    ));
                }
            };
            if y < h {
                rgb.put_pixel(x, y, Rgb(value));
            }
        }
        let mut z: DepthImage = ImageBuffer::new(w, h);
        for (i, px) in depth.iter().enumerate() {
            let (x, y) = (i as u32 % w, i as u32 / w);
            if let (PixelKind::Z16 { depth }, true) = (px, y < h) {
                z.put_pixel(x, y, Luma([*depth]));
            }
        }
        let frame = Frame {
            colour: rgb,
            depth: z,
            depth_scale_mm,
            intrinsics: Intrinsics {
                width: w,
                height: h,
                fx: f64::from(k.fx()),
                fy: f64::from(k.fy()),
                cx: f64::from(k.ppx()),
                cy: f64::from(k.ppy()),
            },
            captured_at,
        };
        frame.validate()?;
        Ok(frame)
    }
}
