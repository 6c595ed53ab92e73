//! Dark spots in one image: the detection image (a matched filter at the
//! camera's blur, less a wider one, so smooth light and glare cancel), a
//! threshold from its measured noise, tile by tile, connected components
//! (imageproc), rejection by area and shape, and the sub-pixel centre of each
//! from a fitted spot model ([`super::spot`]); depth around a centre.
//!
//! The same machinery serves a single colour frame (its equal-weight grey,
//! darkness against the tile-median background) and a coded capture's
//! difference image (blank − landmarks, in which the screen's structure, the
//! moiré, the light and anything static have cancelled). Pure: images in,
//! blobs out.

use image::{GrayImage, Luma, RgbImage};
use imageproc::region_labelling::{Connectivity, connected_components};
use serde::{Deserialize, Serialize};

use super::frame::DepthImage;
use super::plane::{NoiseMap, Plane};
use super::spot::{self, FitLimits};
use super::{DetectorConfig, VisionError};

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
    /// No spot of a landmark's size fits it (a smudge, a texture).
    NotASpot,
    /// Fainter than a landmark can be.
    Faint {
        /// Its peak darkness relative to the screen.
        contrast: f64,
        /// The minimum.
        min: f64,
    },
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
            Rejection::NotASpot => write!(f, "no landmark-sized spot fits it"),
            Rejection::Faint { contrast, min } => write!(
                f,
                "too faint ({:.1} % of the screen, need {:.1} %)",
                100.0 * contrast,
                100.0 * min
            ),
        }
    }
}

/// One dark connected component.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Blob {
    /// Sub-pixel centre, px (the fitted spot's; the plain mean when rejected).
    pub u: f64,
    /// Sub-pixel centre, px.
    pub v: f64,
    /// Pixels above the threshold.
    pub area_px: u32,
    /// Peak darkness relative to the screen's level there, 0..1.
    pub contrast: f64,
    /// Bounding box, inclusive: [x0, y0, x1, y1], px.
    pub bbox: [u32; 4],
    /// Ratio of the long to the short axis of its pixels (1 for a round dot).
    pub elongation: f64,
    /// The fitted spot's Gaussian sigma, px (0 when rejected before the fit).
    pub width_px: f64,
    /// The fitted spot's volume, grey levels × px² (0 when not fitted).
    pub volume: f64,
    /// Why it was rejected, if it was.
    pub rejected: Option<Rejection>,
}

/// The blobs of an image and the figures the threshold came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Found {
    /// Every component, accepted or rejected.
    pub blobs: Vec<Blob>,
    /// Typical noise of the detection image, grey levels.
    pub noise_sigma: f64,
    /// Median background grey level, 0–255.
    pub screen_level: f64,
}

/// Components with fewer pixels than this are too small for a meaningful shape.
const MIN_AREA_FOR_SHAPE: u32 = 6;
/// The detection image's wide filter, in multiples of the matched one.
const BACKGROUND_SCALE: f64 = 4.0;
/// No tile's noise counts below this fraction of the typical tile's.
const NOISE_FLOOR: f64 = 0.5;

/// Finds the dark spots of a single colour frame.
///
/// # Errors
/// [`VisionError::NoScreen`] when the background is too dark to be a lit
/// screen, [`VisionError::TooManyBlobs`] when the image is full of components.
pub fn find(colour: &RgbImage, config: &DetectorConfig) -> Result<Found, VisionError> {
    let grey = Plane::grey(colour);
    let tile = (config.tile_px.max(4)) as usize;
    let (background, screen_level) = background(&grey, tile);
    if screen_level < config.min_screen_level {
        return Err(VisionError::NoScreen {
            level: screen_level,
            needed: config.min_screen_level,
        });
    }
    let darkness = background.minus(&grey);
    find_in(&darkness, &background, screen_level, config, true)
}

/// Finds the dark spots of a darkness image (the spot positive, grey levels):
/// a single frame's (`slope`: the background may slope under a spot;
/// thresholded at `threshold_sigmas`) or a difference image's (at
/// `coded_threshold_sigmas`). `level` is the screen's grey level at each pixel (for
/// the contrast); `screen_level` the typical one.
///
/// # Errors
/// [`VisionError::TooManyBlobs`] when the image is full of components.
pub fn find_in(
    darkness: &Plane,
    level: &Plane,
    screen_level: f64,
    config: &DetectorConfig,
    slope: bool,
) -> Result<Found, VisionError> {
    let (w, h) = (darkness.width, darkness.height);
    let response = detection_image(darkness, config.spot_sigma_px);
    let noise = NoiseMap::measure(&response, NOISE_FLOOR);
    let k = if slope {
        config.threshold_sigmas
    } else {
        config.coded_threshold_sigmas
    } as f32;
    let mut mask = GrayImage::new(w as u32, h as u32);
    let mut any = false;
    for y in 0..h {
        for x in 0..w {
            if response.at(x, y) > k * noise.at(x, y) {
                mask.put_pixel(x as u32, y as u32, Luma([255]));
                any = true;
            }
        }
    }
    let mut blobs = Vec::new();
    if any {
        let stats = label(&mask, &response.data, &darkness.data);
        // A landmark page has a few dozen dots; a frame of noise has thousands of
        // components and is refused before the per-blob work.
        if stats.len() > config.max_blobs.saturating_mul(20).max(5000) {
            return Err(VisionError::TooManyBlobs {
                found: stats.len(),
                limit: config.max_blobs,
            });
        }
        let limits = fit_limits(config, slope);
        for s in &stats {
            blobs.push(s.blob(darkness, level, &limits, config));
        }
    }
    Ok(Found {
        blobs,
        noise_sigma: noise.typical,
        screen_level,
    })
}

/// How a landmark's spot may be fitted.
pub(super) fn fit_limits(config: &DetectorConfig, slope: bool) -> FitLimits {
    FitLimits {
        radius: (2.5 * config.spot_sigma_px).ceil().clamp(3.0, 7.0) as usize,
        slope,
        width: (0.3, 2.5 * config.spot_sigma_px.max(1.0)),
    }
}

/// The matched filter for a spot of width `sigma` less a four times wider one:
/// a landmark's response stays, the smooth light, vignetting and glare go.
pub(super) fn detection_image(darkness: &Plane, sigma: f64) -> Plane {
    let narrow = darkness.smoothed(sigma);
    let wide = darkness.smoothed(BACKGROUND_SCALE * sigma);
    narrow.minus(&wide)
}

/// The screen's local level (bilinear between tile medians: a landmark covers
/// a tiny part of a tile, so the median ignores it) and the median of the tile
/// medians.
fn background(grey: &Plane, tile: usize) -> (Plane, f64) {
    let (w, h) = (grey.width, grey.height);
    let nx = w.div_ceil(tile);
    let ny = h.div_ceil(tile);
    let mut medians = vec![0f32; nx * ny];
    let mut hist = [0u32; 256];
    for ty in 0..ny {
        for tx in 0..nx {
            hist.fill(0);
            let (x0, y0) = (tx * tile, ty * tile);
            let (x1, y1) = ((x0 + tile).min(w), (y0 + tile).min(h));
            for y in y0..y1 {
                for &g in &grey.data[y * w + x0..y * w + x1] {
                    hist[(g.round().clamp(0.0, 255.0)) as usize] += 1;
                }
            }
            let n = ((x1 - x0) * (y1 - y0)) as u32;
            medians[ty * nx + tx] = median_of_histogram(&hist, n);
        }
    }
    let mut sorted = medians.clone();
    sorted.sort_by(f32::total_cmp);
    let level = f64::from(sorted[sorted.len() / 2]);

    // Interpolation weights along each axis: tile centres at (i + ½)·tile.
    // Beyond the outermost centres the last pair is extrapolated linearly, so
    // that vignetting, steepest in the corners, is followed to the edge.
    let axis = |n: usize, tiles: usize| -> Vec<(usize, usize, f32)> {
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
    let mut out = Vec::with_capacity(w * h);
    for &(j0, j1, ty) in &ys {
        for &(i0, i1, tx) in &xs {
            let top = medians[j0 * nx + i0] * (1.0 - tx) + medians[j0 * nx + i1] * tx;
            let bottom = medians[j1 * nx + i0] * (1.0 - tx) + medians[j1 * nx + i1] * tx;
            out.push((top * (1.0 - ty) + bottom * ty).max(1.0));
        }
    }
    (
        Plane {
            width: w,
            height: h,
            data: out,
        },
        level,
    )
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

/// Side of the blocks that group dark pixels before labelling.
const BLOCK: u32 = 16;

/// Connected components of `mask` (8-connected, imageproc) with their
/// statistics. Labelling the whole frame costs more than everything else
/// together, and the mask is sparse: so the occupied 16×16 blocks are grouped
/// first (imageproc again, on the block grid; blocks that do not touch hold no
/// touching pixels) and each group's box is labelled on its own, with pixels of
/// other groups masked out. A component whose darkness has several distinct
/// peaks is split ([`split_at_peaks`]).
fn label(mask: &GrayImage, response: &[f32], darkness: &[f32]) -> Vec<Stats> {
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
        let mut members: Vec<Vec<(u32, u32)>> = Vec::new();
        for (cx, cy, l) in labels.enumerate_pixels() {
            let l = l.0[0] as usize;
            if l == 0 {
                continue;
            }
            if members.len() < l {
                members.resize(l, Vec::new());
            }
            members[l - 1].push((x0 + cx, y0 + cy));
        }
        for pixels in members {
            split_at_peaks(&pixels, response, darkness, w, &mut stats);
        }
    }
    stats
}

/// A second peak inside a component counts when its darkness reaches this
/// fraction of the component's darkest …
const SECOND_PEAK: f32 = 0.25;
/// … lies at least this far from every darker peak, px …
const PEAK_SEPARATION: f64 = 2.5;
/// … and the darkness between them falls below this fraction of its own: two
/// spots, not the noise on one plateau (a bar, a large speck).
const PEAK_DIP: f32 = 0.5;

/// One component's statistics — or, when the darkness in it has several
/// distinct peaks (a landmark and a speck beside it, merged in the smoothed
/// response), one per peak, each pixel going to the nearest: two things must
/// stay two blobs for the ambiguity check to see them.
fn split_at_peaks(
    pixels: &[(u32, u32)],
    response: &[f32],
    darkness: &[f32],
    w: u32,
    out: &mut Vec<Stats>,
) {
    let idx = |x: u32, y: u32| (y * w + x) as usize;
    let inside: std::collections::HashSet<(u32, u32)> = pixels.iter().copied().collect();
    let darkest = pixels
        .iter()
        .map(|&(x, y)| darkness[idx(x, y)])
        .fold(f32::NEG_INFINITY, f32::max);
    // Local maxima of the darkness (8 neighbours inside the component),
    // darkest first.
    let mut maxima: Vec<(f32, u32, u32)> = pixels
        .iter()
        .filter(|&&(x, y)| {
            let d = darkness[idx(x, y)];
            d >= SECOND_PEAK * darkest
                && (-1i64..=1).all(|dy| {
                    (-1i64..=1).all(|dx| {
                        let (nx, ny) = (i64::from(x) + dx, i64::from(y) + dy);
                        (dx == 0 && dy == 0)
                            || nx < 0
                            || ny < 0
                            || !inside.contains(&(nx as u32, ny as u32))
                            || darkness[idx(nx as u32, ny as u32)] < d
                    })
                })
        })
        .map(|&(x, y)| (darkness[idx(x, y)], x, y))
        .collect();
    maxima.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut peaks: Vec<(u32, u32)> = Vec::new();
    for &(d, x, y) in &maxima {
        let distinct = peaks.iter().all(|&(px, py)| {
            let (dx, dy) = (f64::from(px) - f64::from(x), f64::from(py) - f64::from(y));
            let length = dx.hypot(dy);
            if length < PEAK_SEPARATION {
                return false;
            }
            // The least darkness on the way to the darker peak.
            let steps = (2.0 * length).ceil() as usize;
            let low = (1..steps)
                .map(|s| {
                    let t = s as f64 / steps as f64;
                    let (sx, sy) = (
                        (f64::from(x) + t * dx).round() as u32,
                        (f64::from(y) + t * dy).round() as u32,
                    );
                    darkness[idx(sx, sy)]
                })
                .fold(f32::INFINITY, f32::min);
            low < PEAK_DIP * d
        });
        if distinct {
            peaks.push((x, y));
        }
    }
    let base = out.len();
    out.resize(base + peaks.len().max(1), Stats::default());
    for &(x, y) in pixels {
        let nearest = (0..peaks.len())
            .min_by(|&a, &b| {
                let d = |k: usize| {
                    let (px, py) = peaks[k];
                    (f64::from(x) - f64::from(px)).powi(2) + (f64::from(y) - f64::from(py)).powi(2)
                };
                d(a).total_cmp(&d(b))
            })
            .unwrap_or(0);
        out[base + nearest].add(x, y, response[idx(x, y)]);
    }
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
    peak_at: (u32, u32),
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
            peak: f32::NEG_INFINITY,
            peak_at: (0, 0),
        }
    }
}

impl Stats {
    fn add(&mut self, x: u32, y: u32, r: f32) {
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
        if r > self.peak {
            self.peak = r;
            self.peak_at = (x, y);
        }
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

    fn blob(
        &self,
        darkness: &Plane,
        level: &Plane,
        limits: &FitLimits,
        config: &DetectorConfig,
    ) -> Blob {
        let n = f64::from(self.n);
        let (w, h) = (darkness.width as u32, darkness.height as u32);
        let elongation = self.elongation();
        let mut rejected = if self.n < config.min_area_px {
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
        let (mut contrast, mut width_px, mut volume) = (0.0, 0.0, 0.0);
        if rejected.is_none() {
            let start = (f64::from(self.peak_at.0), f64::from(self.peak_at.1));
            match spot::fit(darkness, start, config.spot_sigma_px, limits) {
                Ok(s) => {
                    (u, v) = (s.u, s.v);
                    let (x, y) = (u.round() as usize, v.round() as usize);
                    contrast = s.peak() / f64::from(level.at(x, y)).max(1.0);
                    width_px = s.width;
                    volume = s.volume;
                    if contrast < config.min_contrast {
                        rejected = Some(Rejection::Faint {
                            contrast,
                            min: config.min_contrast,
                        });
                    }
                }
                Err(spot::FitFailure::AtBorder) => rejected = Some(Rejection::AtBorder),
                Err(spot::FitFailure::NoSpot) => rejected = Some(Rejection::NotASpot),
            }
        }
        Blob {
            u,
            v,
            area_px: self.n,
            contrast,
            bbox: [self.x0, self.y0, self.x1, self.y1],
            elongation,
            width_px,
            volume,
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

/// The valid depth pixels in the (2r+1)² window around (u, v) of a depth
/// image with `depth_scale_mm` mm per unit.
pub fn depth_at(
    depth: &DepthImage,
    depth_scale_mm: f64,
    (u, v): (f64, f64),
    radius: u32,
) -> DepthSample {
    let (w, h) = depth.dimensions();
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
                let raw = depth.get_pixel(x, y).0[0];
                if raw != 0 {
                    values.push(f64::from(raw) * depth_scale_mm);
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
