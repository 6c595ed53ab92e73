//! Landmark detection, pure: what the camera saw and the [`Layout`] the page
//! drew, one (u, v, depth) per landmark id out, or an error that names the
//! landmark and what was wrong with it.
//!
//! Two ways in:
//! - **A coded capture** ([`analyse_pages`], [`difference`]): the tablet showed
//!   the blank page, every landmark and coded groups of them ([`coded`]), a
//!   few frames each, summed ([`pages`]). Detection works on blank − page, in
//!   which the screen's sub-pixel moiré, vignetting, glare, dust and
//!   reflections cancel; each spot's id is read from the coded pages, and
//!   anything that shows no valid code is a stray, ignored.
//! - **A single frame** ([`analyse`]): captures without a blank page, and old
//!   capture folders. The equal-weight grey (the panel's stripes cancel),
//!   darkness against the tile-median background, and ids from the grid's
//!   geometry ([`assign`]: a similarity hypothesised from neighbouring pairs
//!   under an orientation prior, grown and refined into a homography, verified
//!   by its reprojection residual).
//!
//! Both find spots the same way ([`blobs`]): a matched filter at the camera's
//! blur less a wider one ([`plane`]), a threshold from the measured noise tile
//! by tile, connected components, rejection by area and shape, the sub-pixel
//! centre from a fitted spot model ([`spot`]); the median depth of the valid
//! depth pixels around each centre. [`overlay`] draws the result for a person
//! to check (on the difference image for a coded capture).
//!
//! No I/O, no logging, no clocks: inputs in, values out.

use protocol::layout::Layout;
use serde::{Deserialize, Serialize};

pub mod assign;
pub mod blobs;
pub mod coded;
pub mod difference;
pub mod frame;
pub mod overlay;
pub mod pages;
pub mod plane;
pub mod spot;

pub use assign::Orientation;
pub use blobs::{Blob, Rejection};
pub use coded::{PageRole, Plan};
pub use difference::{analyse_pages, detect_pages};
pub use frame::{DepthImage, Frame, InvalidFrame};
pub use pages::Pages;

mod detection;
pub use detection::*;

/// Tuning of the detector. The defaults suit the paper's set-up (single CSS-px
/// landmarks on an LCD at ~17 cm, an SR300 or D4xx at 640×480, blur σ 0.6–1.5
/// px) and larger landmarks as well.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorConfig {
    /// Side of the square tiles whose median grey is the local background, px.
    pub tile_px: u32,
    /// The width (Gaussian sigma) of a landmark's image, px: the camera's blur
    /// and a little. The matched filter uses it; the fit finds each spot's own.
    pub spot_sigma_px: f64,
    /// A spot is significant when the detection image exceeds this many noise
    /// sigmas there.
    pub threshold_sigmas: f64,
    /// The same for a coded capture's difference image: its noise is the
    /// sensor's alone (Gaussian, measured), its landmarks stand 15–30 noise
    /// sigmas high, and a 5-sigma noise peak somewhere in 300 000 pixels is
    /// likely enough to show as a stray now and then.
    pub coded_threshold_sigmas: f64,
    /// Spots darker than this fraction of the screen only are too faint for a
    /// landmark (0..1).
    pub min_contrast: f64,
    /// Components smaller than this many px are rejected.
    pub min_area_px: u32,
    /// Components larger than this many px are rejected (a pen, a shadow).
    pub max_area_px: u32,
    /// Components of at least 6 px longer than this ratio of their axes are
    /// rejected (two merged blobs, an edge, a scratch).
    pub max_elongation: f64,
    /// Below this background grey level (0–255) there is no lit screen in view.
    pub min_screen_level: f64,
    /// More accepted blobs than this is not a landmark page (texture, noise).
    pub max_blobs: usize,
    /// How the page's axes appear in the image (the camera's mounting).
    pub orientation: Orientation,
    /// Largest rotation away from `orientation` that the assignment tries, degrees.
    pub max_rotation_deg: f64,
    /// Match radius as a fraction of the smallest landmark spacing in the image.
    pub match_tolerance: f64,
    /// Largest accepted distance between a blob and where the fitted grid puts
    /// its landmark, px.
    pub max_residual_px: f64,
    /// Another dark blob this close to a landmark's place makes it ambiguous, px.
    pub ambiguity_radius_px: f64,
    /// Half-side of the window of depth pixels around a centre, px.
    pub depth_radius_px: u32,
    /// Fewest valid depth pixels in that window for a depth.
    pub min_depth_pixels: usize,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            tile_px: 32,
            spot_sigma_px: 1.0,
            threshold_sigmas: 5.0,
            coded_threshold_sigmas: 6.0,
            min_contrast: 0.01,
            min_area_px: 1,
            max_area_px: 400,
            max_elongation: 3.0,
            min_screen_level: 30.0,
            max_blobs: 1000,
            orientation: Orientation::Deg0,
            max_rotation_deg: 45.0,
            match_tolerance: 0.3,
            max_residual_px: 1.5,
            ambiguity_radius_px: 6.0,
            depth_radius_px: 3,
            min_depth_pixels: 5,
        }
    }
}

/// Detects the layout's landmarks in a frame.
///
/// # Errors
/// See [`VisionError`]: every per-landmark failure names the landmark id.
pub fn detect(
    frame: &Frame,
    layout: &Layout,
    config: &DetectorConfig,
) -> Result<Detection, VisionError> {
    analyse(frame, layout, config).detection()
}

/// Runs the whole pipeline and keeps everything it found, for the overlay and
/// for [`Analysis::detection`]. Never panics on any frame.
pub fn analyse(frame: &Frame, layout: &Layout, config: &DetectorConfig) -> Analysis {
    let single = Method::SingleFrame;
    if let Err(e) = frame.validate() {
        return Analysis::failed(single, Vec::new(), VisionError::InvalidFrame(e.to_string()));
    }
    if let Err(e) = check_layout(layout) {
        return Analysis::failed(single, Vec::new(), e);
    }
    let ids: Vec<u32> = layout.landmarks.iter().map(|l| l.id).collect();
    let found = match blobs::find(&frame.colour, config) {
        Ok(found) => found,
        Err(e) => return Analysis::failed(single, Vec::new(), e),
    };
    let noise_grey = found.noise_sigma;
    let all = found.blobs;
    let accepted: Vec<usize> = (0..all.len())
        .filter(|&i| all[i].rejected.is_none())
        .collect();
    if accepted.is_empty() {
        return Analysis::failed(single, all, VisionError::NoBlobs { ids });
    }
    if accepted.len() > config.max_blobs {
        let found = accepted.len();
        return Analysis::failed(
            single,
            all,
            VisionError::TooManyBlobs {
                found,
                limit: config.max_blobs,
            },
        );
    }
    let page: Vec<(f64, f64)> = layout.landmarks.iter().map(|l| (l.x, l.y)).collect();
    let centres: Vec<(f64, f64)> = accepted.iter().map(|&i| (all[i].u, all[i].v)).collect();
    let Some(fit) = assign::assign(&page, &centres, config) else {
        return Analysis::failed(
            single,
            all,
            VisionError::NoMatch {
                blobs: accepted.len(),
                landmarks: layout.len(),
                ids,
            },
        );
    };

    let model = robust_model(
        &fit.model,
        &fit.matches,
        &page,
        &centres,
        config.max_residual_px,
    );
    let (w, h) = frame.colour.dimensions();
    let mut claimed = vec![false; accepted.len()];
    for m in fit.matches.iter().flatten() {
        claimed[*m] = true;
    }
    let mut reports = Vec::with_capacity(layout.len());
    for (k, landmark) in layout.landmarks.iter().enumerate() {
        let predicted = assign::apply(&model, page[k]);
        let mut report = LandmarkReport {
            id: landmark.id,
            predicted,
            observation: None,
            problem: None,
        };
        let Some(pred) = predicted else {
            report.problem = Some(Problem::OutOfView {
                predicted: (f64::NAN, f64::NAN),
            });
            reports.push(report);
            continue;
        };
        match fit.matches[k] {
            Some(m) => {
                let blob = &all[accepted[m]];
                let at = (blob.u, blob.v);
                let residual = (at.0 - pred.0).hypot(at.1 - pred.1);
                let others: Vec<(f64, f64)> = centres
                    .iter()
                    .enumerate()
                    .filter(|&(j, c)| {
                        j != m && (c.0 - pred.0).hypot(c.1 - pred.1) <= config.ambiguity_radius_px
                    })
                    .map(|(_, &c)| c)
                    .collect();
                let depth = blobs::depth_at(
                    &frame.depth,
                    frame.depth_scale_mm,
                    at,
                    config.depth_radius_px,
                );
                if !others.is_empty() {
                    report.problem = Some(Problem::Ambiguous { chosen: at, others });
                } else if residual > config.max_residual_px {
                    report.problem = Some(Problem::Misplaced {
                        at,
                        residual_px: residual,
                    });
                } else if depth.valid < config.min_depth_pixels {
                    report.problem = Some(Problem::DepthHole {
                        at,
                        valid: depth.valid,
                        needed: config.min_depth_pixels,
                    });
                } else {
                    report.observation = Some(LandmarkObservation {
                        id: landmark.id,
                        u: at.0,
                        v: at.1,
                        depth_mm: depth.median_mm,
                        quality: BlobQuality {
                            area_px: blob.area_px,
                            contrast: blob.contrast,
                            depth_spread_mm: depth.spread_mm,
                        },
                    });
                }
            }
            None => {
                report.problem = Some(explain_missing(&all, pred, (w, h), config));
            }
        }
        reports.push(report);
    }
    let unassigned = accepted
        .iter()
        .enumerate()
        .filter(|&(j, _)| !claimed[j])
        .map(|(_, &i)| i)
        .collect();
    Analysis {
        method: single,
        blobs: all,
        landmarks: reports,
        unassigned,
        strays: Vec::new(),
        fit_residual_px: Some(fit.residual_rms),
        noise_grey: Some(noise_grey),
        difference: None,
        fatal: None,
    }
}

/// A layout the detector can work with: landmarks, each id once.
fn check_layout(layout: &Layout) -> Result<(), VisionError> {
    if layout.is_empty() {
        return Err(VisionError::EmptyLayout);
    }
    if let Some(id) = layout.duplicate_id() {
        return Err(VisionError::DuplicateId(id));
    }
    Ok(())
}

/// The page → image model that judges each blob: `start` (fitted to the
/// matches: landmark k ↔ centre `matches[k]`), refit without the worst blob
/// while one is off by more than `limit` (and at least 5 others remain), so
/// that one misplaced blob is named alone instead of dragging its neighbours'
/// residuals over the limit.
fn robust_model(
    start: &nalgebra::Matrix3<f64>,
    matches: &[Option<usize>],
    page: &[(f64, f64)],
    centres: &[(f64, f64)],
    limit: f64,
) -> nalgebra::Matrix3<f64> {
    let mut model = *start;
    let mut excluded: Vec<usize> = Vec::new();
    loop {
        let worst = matches
            .iter()
            .enumerate()
            .filter(|(k, _)| !excluded.contains(k))
            .filter_map(|(k, m)| {
                let c = centres[(*m)?];
                let p = assign::apply(&model, page[k])?;
                Some((k, (c.0 - p.0).hypot(c.1 - p.1)))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let Some((k, residual)) = worst else {
            return model;
        };
        let kept = matches.iter().flatten().count() - excluded.len() - 1;
        if residual <= limit || kept < 5 {
            return model;
        }
        excluded.push(k);
        let (src, dst): (Vec<_>, Vec<_>) = matches
            .iter()
            .enumerate()
            .filter(|(k, _)| !excluded.contains(k))
            .filter_map(|(k, m)| m.map(|m| (page[k], centres[m])))
            .unzip();
        match assign::fit(&src, &dst) {
            Some(refit) => model = refit,
            None => return model,
        }
    }
}

/// Why no accepted blob sits where the grid puts a landmark.
fn explain_missing(
    all: &[Blob],
    pred: (f64, f64),
    (w, h): (u32, u32),
    config: &DetectorConfig,
) -> Problem {
    if !(pred.0 >= -0.5 && pred.1 >= -0.5 && pred.0 < w as f64 - 0.5 && pred.1 < h as f64 - 0.5) {
        return Problem::OutOfView { predicted: pred };
    }
    let near = config.ambiguity_radius_px;
    let hit = all.iter().filter(|b| b.rejected.is_some()).find(|b| {
        let [x0, y0, x1, y1] = b.bbox;
        pred.0 >= x0 as f64 - near
            && pred.0 <= x1 as f64 + near
            && pred.1 >= y0 as f64 - near
            && pred.1 <= y1 as f64 + near
    });
    match hit {
        Some(b) => match b.rejected {
            Some(Rejection::TooLarge { area_px, .. }) => Problem::Covered {
                predicted: pred,
                area_px,
            },
            Some(reason) => Problem::Rejected {
                predicted: pred,
                reason,
            },
            None => Problem::Missing { predicted: pred },
        },
        None => Problem::Missing { predicted: pred },
    }
}
