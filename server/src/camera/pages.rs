//! A coded capture's pages as files, beside the frame files of its capture
//! folder ([`super::file`]), so that the capture detects offline exactly as it
//! did (`tabletcal detect` reads them when they are there).
//!
//! | file | content |
//! |---|---|
//! | `pages.json` | `{"pages": [{"role", "draw", "frames", "file"}, …]}`: each page in the order shown, what the tablet drew, how many frames are summed |
//! | `page-NN-ROLE.png` | that page's frames summed, 16-bit RGB PNG (exact: the mean is the sum ÷ frames) |
//! | `colour.png`, `depth.png`, `camera.json` | as in every capture folder: the mean of the page with every landmark, the depth averaged over every frame |
//!
//! No detection here.

use std::path::{Path, PathBuf};

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{DynamicImage, ImageBuffer, ImageEncoder, ImageFormat, Rgb};
use protocol::tablet::Draw;
use serde::{Deserialize, Serialize};

use super::{CameraError, Frame};
use crate::vision::coded::PageRole;
use crate::vision::pages::{PageFrames, Pages};

/// Name of the page list in a capture folder.
pub const PAGES_FILE: &str = "pages.json";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PagesFile {
    pages: Vec<PageEntry>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PageEntry {
    role: PageRole,
    draw: Draw,
    frames: u32,
    file: String,
}

/// The frame a coded capture stands for: the mean of its page with every
/// landmark, the depth averaged over all its frames.
pub fn pages_frame(pages: &Pages, captured_at: std::time::SystemTime) -> Frame {
    let all = pages.with_role(PageRole::All).first().copied().unwrap_or(0);
    Frame {
        colour: pages.colour(all),
        depth: pages.depth(),
        depth_scale_mm: pages.depth_scale_mm,
        intrinsics: pages.intrinsics,
        captured_at,
    }
}

/// Writes the pages into `dir` (which must exist): one 16-bit PNG each and
/// `pages.json`. Returns the files written.
///
/// # Errors
/// [`CameraError::Io`] or [`CameraError::Image`] naming the file that failed.
pub fn save_pages(dir: &Path, pages: &Pages) -> Result<Vec<PathBuf>, CameraError> {
    let mut entries = Vec::with_capacity(pages.pages.len());
    let mut written = Vec::with_capacity(pages.pages.len() + 1);
    for (i, p) in pages.pages.iter().enumerate() {
        let file = format!("page-{:02}-{}.png", i + 1, p.role);
        let path = dir.join(&file);
        let bytes: Vec<u8> = p.sum.iter().flat_map(|v| v.to_ne_bytes()).collect();
        let out = std::fs::File::create(&path).map_err(|source| CameraError::Io {
            path: path.clone(),
            source,
        })?;
        // Sums of noisy frames hardly compress: the fast setting saves the
        // time of a capture for a few per cent of size.
        PngEncoder::new_with_quality(
            std::io::BufWriter::new(out),
            CompressionType::Fast,
            FilterType::Sub,
        )
        .write_image(
            &bytes,
            pages.width,
            pages.height,
            image::ExtendedColorType::Rgb16,
        )
        .map_err(|e| CameraError::Image {
            path: path.clone(),
            what: e.to_string(),
        })?;
        entries.push(PageEntry {
            role: p.role,
            draw: p.draw.clone(),
            frames: p.frames,
            file,
        });
        written.push(path);
    }
    let path = dir.join(PAGES_FILE);
    let json = serde_json::to_vec_pretty(&PagesFile { pages: entries }).map_err(|source| {
        CameraError::Json {
            path: path.clone(),
            source,
        }
    })?;
    std::fs::write(&path, json).map_err(|source| CameraError::Io {
        path: path.clone(),
        source,
    })?;
    written.push(path);
    Ok(written)
}

/// Reads the pages saved in `dir`, or `None` when it holds a single frame
/// (no `pages.json`: a capture without pages, or an older one).
///
/// # Errors
/// The file that is missing, malformed or of the wrong size.
pub fn load_pages(dir: &Path) -> Result<Option<Pages>, CameraError> {
    let list = dir.join(PAGES_FILE);
    if !list.exists() {
        return Ok(None);
    }
    let frame = super::file::load(dir)?;
    let text = std::fs::read(&list).map_err(|source| CameraError::Io {
        path: list.clone(),
        source,
    })?;
    let file: PagesFile = serde_json::from_slice(&text).map_err(|source| CameraError::Json {
        path: list.clone(),
        source,
    })?;
    let (w, h) = frame.colour.dimensions();
    let mut pages = Vec::with_capacity(file.pages.len());
    for entry in file.pages {
        if entry.file.contains(['/', '\\']) || entry.file.starts_with('.') {
            return Err(CameraError::Invalid(format!(
                "{}: page file {:?} is not a file name in the capture folder",
                list.display(),
                entry.file
            )));
        }
        let path = dir.join(&entry.file);
        let bytes = std::fs::read(&path).map_err(|source| CameraError::Io {
            path: path.clone(),
            source,
        })?;
        let image = image::load_from_memory_with_format(&bytes, ImageFormat::Png).map_err(|e| {
            CameraError::Image {
                path: path.clone(),
                what: e.to_string(),
            }
        })?;
        let sums: ImageBuffer<Rgb<u16>, Vec<u16>> = match image {
            DynamicImage::ImageRgb16(img) => img,
            other => {
                return Err(CameraError::Image {
                    path,
                    what: format!("expected a 16-bit RGB PNG, found {:?}", other.color()),
                });
            }
        };
        if sums.dimensions() != (w, h) {
            return Err(CameraError::Image {
                path,
                what: format!(
                    "{:?} px, but the capture's frame is {w}×{h}",
                    sums.dimensions()
                ),
            });
        }
        pages.push(PageFrames {
            role: entry.role,
            draw: entry.draw,
            frames: entry.frames,
            sum: sums.into_raw(),
        });
    }
    Pages::from_parts(frame.intrinsics, frame.depth_scale_mm, pages, &frame.depth)
        .map(Some)
        .map_err(|e| CameraError::Invalid(format!("{}: {e}", dir.display())))
}
