//! Dark blobs on a bright screen: local background, threshold from the measured
//! noise, connected components (imageproc), rejection by area and shape,
//! intensity-weighted sub-pixel centroids, and depth around a centre.
//!
//! Darkness is relative, d = (background − grey) / background, with the
//! background the bilinear interpolation of tile medians: a landmark covers a
//! tiny part of a tile, so the median ignores it, while vignetting and uneven
//! light (smooth over a tile) divide out. Pure: images in, blobs out.

use image::{GrayImage, Luma, RgbImage};
use imageproc::region_labelling::{Connectivity, connected_components};
use serde::{Deserialize, Serialize};

use super::{DetectorConfig, VisionError};
use crate::camera::Frame;

/// Why a dark component is not taken as a landmark.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Rejection {
    /// Fewer pixels than the minimum.
    TooSmall {
        /// Its area, px.
        area_px: u32,
        /// The minimum, px.
        min_px: u32,
    },
    /// More pixels than the maximum (the pen, a shadow, the bezel).
    TooLarge {
        /// Its area, px.
        area_px: u32,
        /// The maximum, px.
        max_px: u32,
    },
    /// Too elongated for a dot (merged blobs, an edge, a scratch).
    Elongated {
        /// Ratio of its long to its short axis.
        ratio: f64,
        /// The maximum ratio.
        max: f64,
    },
    /// Touches the image border, so its centre would be biased.
    AtBorder,
}

impl std::fmt::Display for Rejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Rejection::TooSmall { area_px, min_px } => {
                write!(f, "too small ({area_px} px, need {min_px})")
            }
            Rejection::TooLarge { area_px, max_px } => {
                write!(f, "too large ({area_px} px, at most {max_px})")
            }
            Rejection::Elongated { ratio, max } => write!(
                f,
                "elongated ({ratio:.1}:1, at most {max:.1}:1; two blobs merged?)"
            ),
            Rejection::AtBorder => write!(f, "touches the image border"),
        }
    }
}

/// One dark connected component.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Blob {
    /// Sub-pixel centre, px (intensity-weighted; the plain mean when rejected).
    pub u: f64,
    /// Sub-pixel centre, px.
    pub v: f64,
    /// Pixels above the threshold.
    pub area_px: u32,
    /// Peak darkness relative to the local background, 0..1.
    pub contrast: f64,
    /// Bounding box, inclusive: [x0, y0, x1, y1], px.
    pub bbox: [u32; 4],
    /// Ratio of the long to the short axis of its pixels (1 for a round dot).
    pub elongation: f64,
    /// Why it was rejected, if it was.
    pub rejected: Option<Rejection>,
}

/// The blobs of a frame and the figures the threshold came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Found {
    /// Every component, accepted or rejected.
    pub blobs: Vec<Blob>,
    /// Robust noise of the darkness image (relative units).
    pub noise_sigma: f64,
    /// The darkness threshold used (relative units).
    pub threshold: f64,
    /// Median background grey level, 0–255.
    pub screen_level: f64,
}

/// Components with fewer pixels than this are too small for a meaningful shape.
const MIN_AREA_FOR_SHAPE: u32 = 6;

/// Finds the dark blobs of a colour image.
///
/// # Errors
/// [`VisionError::NoScreen`] when the background is too dark to be a lit
/// screen, [`VisionError::TooManyBlobs`] when the image is full of components.
pub fn find(colour: &RgbImage, config: &DetectorConfig) -> Result<Found, VisionError> {
    let (w, h) = colour.dimensions();
    let grey: Vec<u8> = colour
        .as_raw()
        .chunks_exact(3)
        .map(|p| ((77 * u32::from(p[0]) + 150 * u32::from(p[1]) + 29 * u32::from(p[2])) >> 8) as u8)
        .collect();
    let tile = config.tile_px.max(4);
    let (dark, screen_level) = darkness(&grey, w, h, tile);
    if screen_level < config.min_screen_level {
        return Err(VisionError::NoScreen {
            level: screen_level,
            needed: config.min_screen_level,
        });
    }
    let noise_sigma = robust_sigma(&dark);
    let threshold = (config.threshold_sigmas * noise_sigma).max(config.min_contrast) as f32;

    let mut mask = GrayImage::new(w, h);
    let mut any = false;
    for (m, &d) in mask.iter_mut().zip(&dark) {
        if d > threshold {
            *m = 255;
            any = true;
        }
    }
    let mut blobs = Vec::new();
    if any {
        let stats = label(&mask, &dark);
        // A landmark page has a few dozen dots; a frame of noise has thousands of
        // components and is refused before the per-blob work.
        if stats.len() > config.max_blobs.saturating_mul(20).max(5000) {
            return Err(VisionError::TooManyBlobs {
                found: stats.len(),
                limit: config.max_blobs,
            });
        }
        let floor = (config.centroid_floor_sigmas * noise_sigma) as f32;
        for s in &stats {
            blobs.push(s.blob(&dark, (w, h), floor, config));
        }
    }
    Ok(Found {
        blobs,
        noise_sigma,
        threshold: f64::from(threshold),
        screen_level,
    })
}

/// Side of the blocks that group dark pixels before labelling.
const BLOCK: u32 = 16;

/// Connected components of `mask` (8-connected, imageproc) with their
/// statistics. Labelling the whole frame costs more than everything else
/// together, and the mask is sparse: so the occupied 16×16 blocks are grouped
/// first (imageproc again, on the block grid; blocks that do not touch hold no
/// touching pixels) and each group's box is labelled on its own, with pixels of
/// other groups masked out.
fn label(mask: &GrayImage, dark: &[f32]) -> Vec<Stats> {
    let (w, h) = mask.dimensions();
    let mut occupied = GrayImage::new(w.div_ceil(BLOCK), h.div_ceil(BLOCK));
    for (i, _) in mask.as_raw().iter().enumerate().filter(|(_, m)| **m != 0) {
        let (x, y) = (i as u32 % w, i as u32 / w);
        occupied.put_pixel(x / BLOCK, y / BLOCK, Luma([255]));
    }
    let groups = connected_components(&occupied, Connectivity::Eight, Luma([0u8]));
    let mut boxes: Vec<[u32; 4]> = Vec::new();
    for (bx, by, g) in groups.enumerate_pixels() {
        let g = g.0[0] as usize;
        if g == 0 {
            continue;
        }
        if boxes.len() < g {
            boxes.resize(g, [u32::MAX, u32::MAX, 0, 0]);
        }
        let b = &mut boxes[g - 1];
        *b = [b[0].min(bx), b[1].min(by), b[2].max(bx), b[3].max(by)];
    }
    let mut stats: Vec<Stats> = Vec::new();
    for (gi, b) in boxes.iter().enumerate() {
        let (x0, y0) = (b[0] * BLOCK, b[1] * BLOCK);
        let (x1, y1) = (((b[2] + 1) * BLOCK).min(w), ((b[3] + 1) * BLOCK).min(h));
        let crop = GrayImage::from_fn(x1 - x0, y1 - y0, |cx, cy| {
            let (x, y) = (x0 + cx, y0 + cy);
            if groups.get_pixel(x / BLOCK, y / BLOCK).0[0] as usize == gi + 1 {
                *mask.get_pixel(x, y)
            } else {
                Luma([0])
            }
        });
        let labels = connected_components(&crop, Connectivity::Eight, Luma([0u8]));
        let base = stats.len();
        for (cx, cy, l) in labels.enumerate_pixels() {
            let l = l.0[0] as usize;
            if l == 0 {
                continue;
            }
            if stats.len() < base + l {
                stats.resize(base + l, Stats::default());
            }
            let (x, y) = (x0 + cx, y0 + cy);
            stats[base + l - 1].add(x, y, dark[(y * w + x) as usize]);
        }
    }
    stats
}

/// Relative darkness (background − grey) / background per pixel, the
/// background bilinear between tile medians; and the median of the tile
/// medians (the screen's level).
fn darkness(grey: &[u8], w: u32, h: u32, tile: u32) -> (Vec<f32>, f64) {
    let nx = w.div_ceil(tile) as usize;
    let ny = h.div_ceil(tile) as usize;
    let mut medians = vec![0f32; nx * ny];
    let mut hist = [0u32; 256];
    for ty in 0..ny {
        for tx in 0..nx {
            hist.fill(0);
            let (x0, y0) = (tx as u32 * tile, ty as u32 * tile);
            let (x1, y1) = ((x0 + tile).min(w), (y0 + tile).min(h));
            for y in y0..y1 {
                let row = &grey[(y * w + x0) as usize..(y * w + x1) as usize];
                for &g in row {
                    hist[g as usize] += 1;
                }
            }
            let n = (x1 - x0) * (y1 - y0);
            medians[ty * nx + tx] = median_of_histogram(&hist, n);
        }
    }
    let mut sorted = medians.clone();
    sorted.sort_by(f32::total_cmp);
    let level = f64::from(sorted[sorted.len() / 2]);

    // Interpolation weights along each axis: tile centres at (i + ½)·tile.
    // Beyond the outermost centres the last pair is extrapolated linearly, so
    // that vignetting, steepest in the corners, is followed to the edge.
    let axis = |n: u32, tiles: usize| -> Vec<(usize, usize, f32)> {
        (0..n)
            .map(|p| {
                if tiles < 2 {
                    return (0, 0, 0.0);
                }
                let f = (p as f32 + 0.5) / tile as f32 - 0.5;
                let i0 = (f.floor().max(0.0) as usize).min(tiles - 2);
                (i0, i0 + 1, f - i0 as f32)
            })
            .collect()
    };
    let xs = axis(w, nx);
    let ys = axis(h, ny);
    let mut out = Vec::with_capacity((w * h) as usize);
    let mut g = grey.iter();
    for &(j0, j1, ty) in &ys {
        for &(i0, i1, tx) in &xs {
            let top = medians[j0 * nx + i0] * (1.0 - tx) + medians[j0 * nx + i1] * tx;
            let bottom = medians[j1 * nx + i0] * (1.0 - tx) + medians[j1 * nx + i1] * tx;
            let b = (top * (1.0 - ty) + bottom * ty).max(1.0);
            let v = f32::from(*g.next().expect("one grey value per pixel"));
            out.push((b - v) / b);
        }
    }
    (out, level)
}

fn median_of_histogram(hist: &[u32; 256], n: u32) -> f32 {
    let half = n.div_ceil(2);
    let mut seen = 0;
    for (value, &count) in hist.iter().enumerate() {
        seen += count;
        if seen >= half {
            return value as f32;
        }
    }
    255.0
}

/// 1.4826 × the median absolute deviation of a sample of `values` (every 31st:
/// ~10 000 pixels of a 640×480 frame, plenty for a robust spread).
fn robust_sigma(values: &[f32]) -> f64 {
    let mut sample: Vec<f32> = values.iter().step_by(31).copied().collect();
    if sample.is_empty() {
        return 0.0;
    }
    let mid = sample.len() / 2;
    let median = *sample.select_nth_unstable_by(mid, f32::total_cmp).1;
    for s in &mut sample {
        *s = (*s - median).abs();
    }
    let mad = *sample.select_nth_unstable_by(mid, f32::total_cmp).1;
    1.4826 * f64::from(mad)
}

#[derive(Debug, Clone, Copy)]
struct Stats {
    n: u32,
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
    sx: f64,
    sy: f64,
    sxx: f64,
    syy: f64,
    sxy: f64,
    peak: f32,
}

impl Default for Stats {
    fn default() -> Self {
        Self {
            n: 0,
            x0: u32::MAX,
            y0: u32::MAX,
            x1: 0,
            y1: 0,
            sx: 0.0,
            sy: 0.0,
            sxx: 0.0,
            syy: 0.0,
            sxy: 0.0,
            peak: 0.0,
        }
    }
}

impl Stats {
    fn add(&mut self, x: u32, y: u32, d: f32) {
        self.n += 1;
        self.x0 = self.x0.min(x);
        self.y0 = self.y0.min(y);
        self.x1 = self.x1.max(x);
        self.y1 = self.y1.max(y);
        let (fx, fy) = (f64::from(x), f64::from(y));
        self.sx += fx;
        self.sy += fy;
        self.sxx += fx * fx;
        self.syy += fy * fy;
        self.sxy += fx * fy;
        self.peak = self.peak.max(d);
    }

    /// Long-to-short axis ratio of the pixel set; each pixel adds its own
    /// variance (1/12) so that tiny components stay finite.
    fn elongation(&self) -> f64 {
        let n = f64::from(self.n);
        let (mx, my) = (self.sx / n, self.sy / n);
        let cxx = self.sxx / n - mx * mx + 1.0 / 12.0;
        let cyy = self.syy / n - my * my + 1.0 / 12.0;
        let cxy = self.sxy / n - mx * my;
        let tr = cxx + cyy;
        let det = cxx * cyy - cxy * cxy;
        let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
        let (l1, l2) = (tr / 2.0 + disc, (tr / 2.0 - disc).max(1e-12));
        (l1 / l2).sqrt()
    }

    fn blob(&self, dark: &[f32], (w, h): (u32, u32), floor: f32, config: &DetectorConfig) -> Blob {
        let n = f64::from(self.n);
        let elongation = self.elongation();
        let rejected = if self.n < config.min_area_px {
            Some(Rejection::TooSmall {
                area_px: self.n,
                min_px: config.min_area_px,
            })
        } else if self.n > config.max_area_px {
            Some(Rejection::TooLarge {
                area_px: self.n,
                max_px: config.max_area_px,
            })
        } else if self.n >= MIN_AREA_FOR_SHAPE && elongation > config.max_elongation {
            Some(Rejection::Elongated {
                ratio: elongation,
                max: config.max_elongation,
            })
        } else if self.x0 == 0 || self.y0 == 0 || self.x1 + 1 >= w || self.y1 + 1 >= h {
            Some(Rejection::AtBorder)
        } else {
            None
        };
        let (mut u, mut v) = (self.sx / n, self.sy / n);
        if rejected.is_none() {
            let m = config.centroid_margin_px;
            let (x0, y0) = (self.x0.saturating_sub(m), self.y0.saturating_sub(m));
            let (x1, y1) = ((self.x1 + m).min(w - 1), (self.y1 + m).min(h - 1));
            let (mut sw, mut swx, mut swy) = (0f64, 0f64, 0f64);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let d = dark[(y * w + x) as usize] - floor;
                    if d > 0.0 {
                        let d = f64::from(d);
                        sw += d;
                        swx += d * f64::from(x);
                        swy += d * f64::from(y);
                    }
                }
            }
            if sw > 0.0 {
                (u, v) = (swx / sw, swy / sw);
            }
        }
        Blob {
            u,
            v,
            area_px: self.n,
            contrast: f64::from(self.peak),
            bbox: [self.x0, self.y0, self.x1, self.y1],
            elongation,
            rejected,
        }
    }
}

/// Depth around a centre: the median and robust spread of the valid pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthSample {
    /// Valid (non-zero) depth pixels in the window.
    pub valid: usize,
    /// Their median, mm (NaN when there are none).
    pub median_mm: f64,
    /// 1.4826 × their median absolute deviation, mm (NaN when there are none).
    pub spread_mm: f64,
}

/// The valid depth pixels in the (2r+1)² window around (u, v).
pub fn depth_at(frame: &Frame, (u, v): (f64, f64), radius: u32) -> DepthSample {
    let (w, h) = frame.depth.dimensions();
    let (cx, cy) = (u.round(), v.round());
    let r = f64::from(radius);
    let mut values: Vec<f64> = Vec::new();
    if cx + r >= 0.0 && cy + r >= 0.0 && cx - r < f64::from(w) && cy - r < f64::from(h) {
        let x0 = (cx - r).max(0.0) as u32;
        let y0 = (cy - r).max(0.0) as u32;
        let x1 = ((cx + r) as u32).min(w.saturating_sub(1));
        let y1 = ((cy + r) as u32).min(h.saturating_sub(1));
        for y in y0..=y1 {
            for x in x0..=x1 {
                let raw = frame.depth.get_pixel(x, y).0[0];
                if raw != 0 {
                    values.push(f64::from(raw) * frame.depth_scale_mm);
                }
            }
        }
    }
    if values.is_empty() {
        return DepthSample {
            valid: 0,
            median_mm: f64::NAN,
            spread_mm: f64::NAN,
        };
    }
    let median = median(&mut values);
    let mut dev: Vec<f64> = values.iter().map(|x| (x - median).abs()).collect();
    let mad = self::median(&mut dev);
    DepthSample {
        valid: values.len(),
        median_mm: median,
        spread_mm: 1.4826 * mad,
    }
}

/// The median of `values` (sorts them).
fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    }
}
