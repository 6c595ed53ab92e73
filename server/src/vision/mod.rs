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

use crate::camera::Frame;

pub mod assign;
pub mod blobs;
pub mod coded;
pub mod difference;
pub mod overlay;
pub mod pages;
pub mod plane;
pub mod spot;

pub use assign::Orientation;
pub use blobs::{Blob, Rejection};
pub use coded::{PageRole, Plan};
pub use difference::{analyse_pages, detect_pages};
pub use pages::Pages;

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

/// Per-blob quality figures that go into the dataset with each landmark.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlobQuality {
    /// Pixels above the threshold.
    pub area_px: u32,
    /// Peak darkness relative to the local background, 0..1.
    pub contrast: f64,
    /// Robust spread (1.4826 × median absolute deviation) of the valid depth
    /// pixels the depth was taken from, mm.
    pub depth_spread_mm: f64,
}

/// One landmark as the camera saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LandmarkObservation {
    /// The landmark's id in the layout.
    pub id: u32,
    /// Sub-pixel centre, px (pixel centres at integers).
    pub u: f64,
    /// Sub-pixel centre, px.
    pub v: f64,
    /// Depth at the centre along the optical axis, mm.
    pub depth_mm: f64,
    /// How good the blob was.
    pub quality: BlobQuality,
}

/// How the landmarks were seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// From one frame; ids from the grid's geometry.
    SingleFrame,
    /// From a coded capture's difference images; ids read from the codes.
    Coded,
}

/// Why a spot of a coded capture's difference image is not taken as a
/// landmark.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StrayReason {
    /// On this coded page it was neither clearly there nor clearly gone.
    Unreadable {
        /// The page.
        page: PageRole,
        /// Its strength there relative to the page with every landmark.
        ratio: f64,
    },
    /// Its pages spell no landmark's code (a reflection, a shadow, a speck
    /// that came or went during the capture).
    NoCode,
    /// It differs between the first and the last blank page: something moved.
    Changed,
}

impl std::fmt::Display for StrayReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StrayReason::Unreadable { page, ratio } => write!(
                f,
                "unreadable on the {page} page ({:.0} % of its strength)",
                100.0 * ratio
            ),
            StrayReason::NoCode => write!(f, "shows no landmark's code"),
            StrayReason::Changed => write!(f, "changed between the blank pages"),
        }
    }
}

/// A spot that is not a landmark, and why.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stray {
    /// Index into [`Analysis::blobs`].
    pub blob: usize,
    /// Why.
    pub reason: StrayReason,
}

/// The outcome of a successful detection: every landmark of the layout, in
/// layout order.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// How the landmarks were seen.
    pub method: Method,
    /// One observation per landmark, in the layout's order.
    pub landmarks: Vec<LandmarkObservation>,
    /// Accepted dark blobs far from every landmark (harmless, shown in the overlay).
    pub unassigned: Vec<Blob>,
    /// RMS distance between the blobs and the fitted grid, px.
    pub fit_residual_px: f64,
}

impl Detection {
    /// The observation of landmark `id`.
    pub fn get(&self, id: u32) -> Option<&LandmarkObservation> {
        self.landmarks.iter().find(|l| l.id == id)
    }
}

/// What is wrong with one landmark.
#[derive(Debug, Clone, PartialEq)]
pub enum Problem {
    /// No dark blob where the grid puts the landmark.
    Missing {
        /// Where the fitted grid puts it, px.
        predicted: (f64, f64),
    },
    /// The grid puts the landmark outside the image.
    OutOfView {
        /// Where the fitted grid puts it, px.
        predicted: (f64, f64),
    },
    /// A large dark region lies over the landmark (the pen, a hand, a shadow).
    Covered {
        /// Where the fitted grid puts it, px.
        predicted: (f64, f64),
        /// Size of the dark region, px.
        area_px: u32,
    },
    /// The blob there was rejected.
    Rejected {
        /// Where the fitted grid puts it, px.
        predicted: (f64, f64),
        /// Why.
        reason: Rejection,
    },
    /// More than one dark blob near the landmark (a reflection, a speck).
    Ambiguous {
        /// The chosen blob, px.
        chosen: (f64, f64),
        /// The other blobs close to it, px.
        others: Vec<(f64, f64)>,
    },
    /// The blob is farther from the fitted grid than allowed.
    Misplaced {
        /// The blob, px.
        at: (f64, f64),
        /// Its distance from the grid, px.
        residual_px: f64,
    },
    /// Too few valid depth pixels around the centre.
    DepthHole {
        /// The centre, px.
        at: (f64, f64),
        /// Valid depth pixels found in the window.
        valid: usize,
        /// Valid depth pixels needed.
        needed: usize,
    },
}

/// A problem with a named landmark.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("landmark {id}: {problem}")]
pub struct LandmarkProblem {
    /// The landmark's id.
    pub id: u32,
    /// What is wrong.
    pub problem: Problem,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = |(u, v): (f64, f64)| format!("({u:.1}, {v:.1})");
        match self {
            Problem::Missing { predicted }
                if !(predicted.0.is_finite() && predicted.1.is_finite()) =>
            {
                write!(
                    f,
                    "missing: not seen, and too few others to say where it should be"
                )
            }
            Problem::Missing { predicted } => write!(
                f,
                "missing: no dark blob near {} where the other landmarks put it",
                p(*predicted)
            ),
            Problem::OutOfView { predicted } => write!(
                f,
                "out of view: the other landmarks put it at {}, off the image",
                p(*predicted)
            ),
            Problem::Covered { predicted, area_px } => write!(
                f,
                "covered: a dark region of {area_px} px lies over {} (the pen? move it out of view)",
                p(*predicted)
            ),
            Problem::Rejected { predicted, reason } => {
                write!(f, "the blob at {} was rejected: {reason}", p(*predicted))
            }
            Problem::Ambiguous { chosen, others } => {
                let others: Vec<String> = others.iter().map(|&o| p(o)).collect();
                write!(
                    f,
                    "ambiguous: besides the blob at {} there is another dark blob at {} (a reflection or a speck?)",
                    p(*chosen),
                    others.join(", ")
                )
            }
            Problem::Misplaced { at, residual_px } => write!(
                f,
                "misplaced: the blob at {} is {residual_px:.2} px from where the other landmarks put it",
                p(*at)
            ),
            Problem::DepthHole { at, valid, needed } => write!(
                f,
                "depth hole: {valid} valid depth pixels around {} (need {needed})",
                p(*at)
            ),
        }
    }
}

/// Why a frame gave no detection.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VisionError {
    /// The frame's parts disagree.
    #[error("invalid frame: {0}")]
    InvalidFrame(String),
    /// The layout has no landmarks.
    #[error("the layout has no landmarks")]
    EmptyLayout,
    /// The layout uses an id twice.
    #[error("the layout uses landmark id {0} twice")]
    DuplicateId(u32),
    /// The image is too dark to contain a lit screen.
    #[error(
        "no lit screen in view: the image's background grey level is {level:.0} (need {needed:.0}); is the tablet on and in view, the lens uncovered?"
    )]
    NoScreen {
        /// Median background grey level, 0–255.
        level: f64,
        /// The configured minimum.
        needed: f64,
    },
    /// Not a single dark blob passed.
    #[error(
        "landmarks {} missing: no dark blob in the image (is the page showing the landmarks?)",
        ids_text(.ids)
    )]
    NoBlobs {
        /// Every landmark id of the layout.
        ids: Vec<u32>,
    },
    /// Far more blobs than a landmark page has.
    #[error("{found} dark blobs in the image (at most {limit}): this is not a landmark page")]
    TooManyBlobs {
        /// Accepted blobs found.
        found: usize,
        /// The configured limit.
        limit: usize,
    },
    /// No arrangement of the blobs matches the layout.
    #[error(
        "the {blobs} dark blobs do not match the layout of {landmarks} landmarks (landmarks {} not found); check the camera orientation setting",
        ids_text(.ids)
    )]
    NoMatch {
        /// Accepted blobs found.
        blobs: usize,
        /// Landmarks in the layout.
        landmarks: usize,
        /// Every landmark id of the layout.
        ids: Vec<u32>,
    },
    /// A coded capture's spots carry no landmark's code.
    #[error(
        "landmarks {} missing: {spots} dark spots in the difference image, none with a landmark's code (did the tablet show this daemon's capture pages?)",
        ids_text(.ids)
    )]
    NoCode {
        /// Spots found.
        spots: usize,
        /// Every landmark id of the layout.
        ids: Vec<u32>,
    },
    /// The blank pages of a coded capture differ by more than the noise.
    #[error(
        "the picture changed during the capture ({ratio:.1} × the noise between the first and the last blank page): the arm, the camera or the tablet moved, or the light changed; capture again with everything still"
    )]
    SceneMoved {
        /// Their difference's spread over what the noise gives.
        ratio: f64,
    },
    /// A coded capture's pages do not fit the layout's plan.
    #[error("invalid capture: {0}")]
    InvalidPages(String),
    /// Some landmarks have problems: each is named.
    #[error("{}", problems_text(.0))]
    Landmarks(Vec<LandmarkProblem>),
}

fn ids_text(ids: &[u32]) -> String {
    let ids: Vec<String> = ids.iter().map(u32::to_string).collect();
    ids.join(", ")
}

fn problems_text(problems: &[LandmarkProblem]) -> String {
    let lines: Vec<String> = problems.iter().map(ToString::to_string).collect();
    lines.join("; ")
}

/// What became of one landmark of the layout.
#[derive(Debug, Clone, PartialEq)]
pub struct LandmarkReport {
    /// The landmark's id.
    pub id: u32,
    /// Where the fitted grid puts it, px (`None` without a fit).
    pub predicted: Option<(f64, f64)>,
    /// The observation, when the landmark was found with a depth.
    pub observation: Option<LandmarkObservation>,
    /// What is wrong with it, if anything.
    pub problem: Option<Problem>,
}

/// Everything the detector found in a frame, good and bad: what the overlay
/// draws and what [`Analysis::detection`] turns into a result.
#[derive(Debug, Clone, PartialEq)]
pub struct Analysis {
    /// How the landmarks were looked for.
    pub method: Method,
    /// Every dark component, accepted or rejected.
    pub blobs: Vec<Blob>,
    /// One report per landmark, in layout order (empty after a fatal error).
    pub landmarks: Vec<LandmarkReport>,
    /// Indices into `blobs` of accepted blobs no landmark claimed.
    pub unassigned: Vec<usize>,
    /// For a coded capture, why each unclaimed spot is no landmark.
    pub strays: Vec<Stray>,
    /// RMS distance between the matched blobs and the fitted grid, px.
    pub fit_residual_px: Option<f64>,
    /// Typical noise of the detection image, grey levels.
    pub noise_grey: Option<f64>,
    /// A coded capture's difference image (blank − every landmark, grey
    /// levels): what the overlay shows.
    pub difference: Option<plane::Plane>,
    /// A failure that stopped the analysis before per-landmark results.
    pub fatal: Option<VisionError>,
}

impl Analysis {
    fn failed(method: Method, blobs: Vec<Blob>, error: VisionError) -> Self {
        Self {
            method,
            blobs,
            landmarks: Vec::new(),
            unassigned: Vec::new(),
            strays: Vec::new(),
            fit_residual_px: None,
            noise_grey: None,
            difference: None,
            fatal: Some(error),
        }
    }

    /// The detection, or the error naming every landmark that failed.
    ///
    /// # Errors
    /// The fatal error, or [`VisionError::Landmarks`] with each problem.
    pub fn detection(&self) -> Result<Detection, VisionError> {
        if let Some(e) = &self.fatal {
            return Err(e.clone());
        }
        let problems: Vec<LandmarkProblem> = self
            .landmarks
            .iter()
            .filter_map(|l| {
                l.problem
                    .clone()
                    .map(|problem| LandmarkProblem { id: l.id, problem })
            })
            .collect();
        if !problems.is_empty() {
            return Err(VisionError::Landmarks(problems));
        }
        let landmarks = self
            .landmarks
            .iter()
            .map(|l| {
                l.observation
                    .expect("a landmark without a problem has an observation")
            })
            .collect();
        Ok(Detection {
            method: self.method,
            landmarks,
            unassigned: self.unassigned.iter().map(|&i| self.blobs[i]).collect(),
            fit_residual_px: self.fit_residual_px.unwrap_or(0.0),
        })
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
