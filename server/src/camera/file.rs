//! Frames as files: how the daemon saves every capture and how any capture is
//! re-run offline.
//!
//! # Layout of a capture folder
//! | file | content |
//! |---|---|
//! | `colour.png` | the colour image, 8-bit RGB PNG |
//! | `depth.png` | the depth image aligned to colour, 16-bit greyscale PNG; a pixel's value × `depth_scale_mm` is its depth along the optical axis in mm; 0 = no depth |
//! | `camera.json` | `{"intrinsics": {"width", "height", "fx", "fy", "cx", "cy"}, "depth_scale_mm": 0.125, "captured_at_unix_ms": 1765640000000}` (px, mm, ms) |
//! | `overlay.png` | optional, written by the daemon: the detection drawn on the colour image ([`crate::vision::overlay`]); never read back |
//!
//! Reading checks every part ([`Frame::validate`]) and names the file that is
//! missing, truncated or inconsistent. No detection here.

use std::path::{Path, PathBuf};

use image::{DynamicImage, ImageFormat};
use serde::{Deserialize, Serialize};

use super::{CameraError, DepthImage, Frame, FrameSource};
use crate::geometry::Intrinsics;

/// Name of the colour image in a capture folder.
pub const COLOUR_FILE: &str = "colour.png";
/// Name of the depth image in a capture folder.
pub const DEPTH_FILE: &str = "depth.png";
/// Name of the camera description in a capture folder.
pub const CAMERA_FILE: &str = "camera.json";
/// Name of the detection overlay the daemon writes beside a capture.
pub const OVERLAY_FILE: &str = "overlay.png";

/// The content of `camera.json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraFile {
    /// The colour stream's intrinsics (depth is aligned to it).
    pub intrinsics: Intrinsics,
    /// Millimetres per depth unit.
    pub depth_scale_mm: f64,
    /// Time of capture, ms since the Unix epoch.
    pub captured_at_unix_ms: u64,
}

/// Writes `frame` into `dir` (created if needed) as `colour.png`,
/// `depth.png` and `camera.json`.
///
/// # Errors
/// [`CameraError::Io`] or [`CameraError::Image`] naming the file that failed.
pub fn save(frame: &Frame, dir: &Path) -> Result<(), CameraError> {
    std::fs::create_dir_all(dir).map_err(|source| CameraError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let colour = dir.join(COLOUR_FILE);
    frame
        .colour
        .save_with_format(&colour, ImageFormat::Png)
        .map_err(|e| image_error(&colour, &e))?;
    let depth = dir.join(DEPTH_FILE);
    frame
        .depth
        .save_with_format(&depth, ImageFormat::Png)
        .map_err(|e| image_error(&depth, &e))?;
    let camera = dir.join(CAMERA_FILE);
    let json = serde_json::to_vec_pretty(&CameraFile {
        intrinsics: frame.intrinsics,
        depth_scale_mm: frame.depth_scale_mm,
        captured_at_unix_ms: frame.captured_at_unix_ms(),
    })
    .map_err(|source| CameraError::Json {
        path: camera.clone(),
        source,
    })?;
    std::fs::write(&camera, json).map_err(|source| CameraError::Io {
        path: camera,
        source,
    })
}

/// Reads a frame saved by [`save`] from `dir`.
///
/// # Errors
/// The file that is missing, not a PNG of the right kind (colour must be
/// 8-bit RGB, RGBA or greyscale, depth 16-bit greyscale), truncated, or
/// inconsistent with `camera.json`.
pub fn load(dir: &Path) -> Result<Frame, CameraError> {
    let camera = dir.join(CAMERA_FILE);
    let text = std::fs::read(&camera).map_err(|source| CameraError::Io {
        path: camera.clone(),
        source,
    })?;
    let meta: CameraFile = serde_json::from_slice(&text).map_err(|source| CameraError::Json {
        path: camera.clone(),
        source,
    })?;
    let colour_path = dir.join(COLOUR_FILE);
    let colour = match read_png(&colour_path)? {
        DynamicImage::ImageRgb8(img) => img,
        DynamicImage::ImageRgba8(img) => DynamicImage::ImageRgba8(img).to_rgb8(),
        DynamicImage::ImageLuma8(img) => DynamicImage::ImageLuma8(img).to_rgb8(),
        other => {
            return Err(CameraError::Image {
                path: colour_path,
                what: format!(
                    "expected an 8-bit RGB, RGBA or greyscale PNG, found {:?}",
                    other.color()
                ),
            });
        }
    };
    let depth_path = dir.join(DEPTH_FILE);
    let depth: DepthImage = match read_png(&depth_path)? {
        DynamicImage::ImageLuma16(img) => img,
        other => {
            return Err(CameraError::Image {
                path: depth_path,
                what: format!("expected a 16-bit greyscale PNG, found {:?}", other.color()),
            });
        }
    };
    let frame = Frame {
        colour,
        depth,
        depth_scale_mm: meta.depth_scale_mm,
        intrinsics: meta.intrinsics,
        captured_at: Frame::time_from_unix_ms(meta.captured_at_unix_ms),
    };
    frame
        .validate()
        .map_err(|e| CameraError::Invalid(format!("{}: {e}", dir.display())))?;
    Ok(frame)
}

fn read_png(path: &Path) -> Result<DynamicImage, CameraError> {
    let bytes = std::fs::read(path).map_err(|source| CameraError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    image::load_from_memory_with_format(&bytes, ImageFormat::Png).map_err(|e| image_error(path, &e))
}

fn image_error(path: &Path, e: &image::ImageError) -> CameraError {
    CameraError::Image {
        path: path.to_path_buf(),
        what: e.to_string(),
    }
}

/// Plays saved capture folders as a camera: each [`FrameSource::capture`]
/// reads the next folder, starting again at the first after the last.
#[derive(Debug, Clone)]
pub struct FileSource {
    dirs: Vec<PathBuf>,
    next: usize,
}

impl FileSource {
    /// A source playing these capture folders in order.
    ///
    /// # Errors
    /// [`CameraError::Invalid`] when `dirs` is empty.
    pub fn new(dirs: Vec<PathBuf>) -> Result<Self, CameraError> {
        if dirs.is_empty() {
            return Err(CameraError::Invalid(
                "a file camera needs at least one capture folder".into(),
            ));
        }
        Ok(Self { dirs, next: 0 })
    }
}

impl FrameSource for FileSource {
    fn describe(&self) -> String {
        match self.dirs.as_slice() {
            [one] => format!("files in {}", one.display()),
            many => format!("files in {} capture folders", many.len()),
        }
    }

    fn is_live(&self) -> bool {
        false
    }

    fn capture(&mut self) -> Result<Frame, CameraError> {
        let dir = &self.dirs[self.next % self.dirs.len()];
        self.next = (self.next + 1) % self.dirs.len();
        load(dir)
    }
}
