//! What detection returns: each landmark's observation and blob quality, the
//! strays ignored, the landmarks that could not be used and why
//! ([`Problem`]), the errors that stop a detection ([`VisionError`]) and the
//! whole [`Analysis`] the overlay and the console show.

use super::*;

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

pub(super) fn ids_text(ids: &[u32]) -> String {
    let ids: Vec<String> = ids.iter().map(u32::to_string).collect();
    ids.join(", ")
}

pub(super) fn problems_text(problems: &[LandmarkProblem]) -> String {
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
    pub(super) fn failed(method: Method, blobs: Vec<Blob>, error: VisionError) -> Self {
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
