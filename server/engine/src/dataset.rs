//! The versioned dataset file (`"format": "tabletcal-dataset"`): what a
//! calibration session recorded, as JSON, and its validation. Version 1
//! ([`Dataset`], this file) is one capture with every landmark touched, what
//! the paper's planar models fit; version 2 ([`v2`]) has several captures and
//! touches anywhere. The daemon writes it, `tabletcal calibrate` reads either
//! ([`AnyDataset`]); `docs/dataset.md` documents every field with its unit.
//! Pure: parsing and checks on strings and values (the server reads the file).
//!
//! Every error names the JSON path of the offending field (for example
//! `landmarks[3].depth_mm`), so an operator can fix the file.

use std::collections::BTreeMap;

use protocol::layout::Screen;
use serde::{Deserialize, Serialize};

use crate::calibration::bounds;
use crate::calibration::fit::{MIN_LANDMARKS, rotation_block};
use crate::calibration::model::{Capture, ModelKind, Observation, Problem};
use crate::calibration::stage2::STAGE2_PARAMS;
use crate::geometry::{DensoPose, Intrinsics};

pub mod edge;

pub mod v2;

pub use v2::{AnyDataset, CaptureRecord, DatasetV2, SeenLandmark, TouchRecord};

/// The `format` value of a dataset file.
pub const FORMAT: &str = "tabletcal-dataset";
/// The version of [`Dataset`] (version 2 is [`DatasetV2`]).
pub const VERSION: u32 = 1;

/// The dataset versions this build reads.
pub const SUPPORTED_VERSIONS: &[u32] = &[VERSION, v2::VERSION_2];

/// A recorded calibration session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dataset {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// The tablet screen (PPI and devicePixelRatio).
    pub screen: Screen,
    /// The camera intrinsics (px).
    pub intrinsics: Intrinsics,
    /// The hand pose at which the calibration image was taken.
    pub capture_pose: DensoPose,
    /// The landmarks, any number (at least 4 to fit).
    pub landmarks: Vec<LandmarkRecord>,
    /// Optional search bounds per model, overriding the data-derived defaults
    /// parameter by parameter.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds: Option<BoundsSection>,
    /// Free-form provenance (session id, timestamps, operator, source).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub meta: Option<serde_json::Value>,
}

/// Optional bounds: `{"htm": {"xc": [-20, 20], …}, "dh": {…}, "stage2": {…}}`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoundsSection {
    /// Six-DoF bounds by parameter name.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub htm: BTreeMap<String, [f64; 2]>,
    /// DH bounds by parameter name.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub dh: BTreeMap<String, [f64; 2]>,
    /// Stage-2 bounds by parameter name (X1, Y1, th1, Sx1, Sy1, X2, …).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub stage2: BTreeMap<String, [f64; 2]>,
}

/// One landmark's record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LandmarkRecord {
    /// The landmark id (unique in the file).
    pub id: u32,
    /// Where the page drew it, CSS px.
    pub page: PagePoint,
    /// The blob centre in the calibration image, px.
    pub image: ImagePoint,
    /// Depth at the blob centre along the optical axis, mm (> 0).
    pub depth_mm: f64,
    /// Blob quality from the vision module, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blob: Option<BlobQuality>,
    /// The touch.
    pub touch: LandmarkTouch,
}

/// A page point, CSS px.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PagePoint {
    /// x, CSS px from the left.
    pub x: f64,
    /// y, CSS px from the top.
    pub y: f64,
}

/// An image point, px.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImagePoint {
    /// Column, px.
    pub u: f64,
    /// Row, px.
    pub v: f64,
}

/// Blob quality figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlobQuality {
    /// Blob area, px².
    pub area_px: f64,
    /// Contrast against the background, 0–1.
    pub contrast: f64,
    /// Spread of the depth values over the blob, mm.
    pub depth_spread_mm: f64,
}

/// A touch of a landmark: the hand pose read from the robot and the
/// tablet's offset of the contact from the landmark.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LandmarkTouch {
    /// The hand (flange) pose when the pen touched, as read from the controller.
    pub hand: DensoPose,
    /// Touch point minus landmark, CSS px, as the tablet reported it.
    pub delta: TouchDelta,
}

/// A touch offset, CSS px.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TouchDelta {
    /// x, CSS px.
    pub dx: f64,
    /// y, CSS px.
    pub dy: f64,
}

/// A JSON document that is not of its type, or is but holds a wrong value:
/// either way the error names the JSON path (`$` for the root). Datasets
/// ([`DatasetError`]) and transforms exports ([`crate::usage::export`]) share it.
#[derive(Debug, thiserror::Error)]
pub enum JsonError {
    /// Not JSON of the right shape (missing or mistyped field, NaN literal, …).
    #[error("at {path}: {message}")]
    Parse {
        /// JSON path of the field.
        path: String,
        /// serde's message.
        message: String,
    },
    /// Well-formed but invalid.
    #[error("at {path}: {message}")]
    Invalid {
        /// JSON path of the field.
        path: String,
        /// What is wrong.
        message: String,
    },
}

impl JsonError {
    /// A well-formed document with a wrong value at `path`.
    pub fn invalid(path: impl Into<String>, message: impl Into<String>) -> JsonError {
        JsonError::Invalid {
            path: path.into(),
            message: message.into(),
        }
    }

    /// The JSON path of the offending field.
    pub fn path(&self) -> &str {
        match self {
            JsonError::Parse { path, .. } | JsonError::Invalid { path, .. } => path,
        }
    }

    /// `text` deserialised as `T`; a failure names the path of the first
    /// problem.
    pub fn parse<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, JsonError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            JsonError::Parse {
                path: if path.is_empty() || path == "." {
                    "$".to_string()
                } else {
                    path
                },
                message: e.into_inner().to_string(),
            }
        })
    }
}

/// What is wrong with a dataset.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Not a valid dataset document; names the JSON path.
    #[error(transparent)]
    Json(#[from] JsonError),
}

impl DatasetError {
    /// The JSON path of the offending field (empty for I/O errors).
    pub fn path(&self) -> &str {
        match self {
            DatasetError::Io { .. } => "",
            DatasetError::Json(e) => e.path(),
        }
    }
}

fn invalid(path: impl Into<String>, message: impl Into<String>) -> DatasetError {
    JsonError::invalid(path, message).into()
}

fn finite(path: &str, v: f64) -> Result<(), DatasetError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(path, format!("must be a finite number, got {v}")))
    }
}

fn positive(path: &str, v: f64) -> Result<(), DatasetError> {
    finite(path, v)?;
    if v > 0.0 {
        Ok(())
    } else {
        Err(invalid(path, format!("must be positive, got {v}")))
    }
}

fn pose(path: &str, p: &DensoPose) -> Result<(), DatasetError> {
    for (name, v) in ["x", "y", "z", "rx", "ry", "rz"].iter().zip(p.to_array()) {
        finite(&format!("{path}.{name}"), v)?;
    }
    Ok(())
}

/// The screen's scale and the camera's intrinsics are usable numbers (both
/// dataset versions).
fn screen_and_intrinsics(screen: &Screen, k: &Intrinsics) -> Result<(), DatasetError> {
    positive("screen.ppi", screen.ppi)?;
    positive("screen.device_pixel_ratio", screen.device_pixel_ratio)?;
    positive("intrinsics.fx", k.fx)?;
    positive("intrinsics.fy", k.fy)?;
    finite("intrinsics.cx", k.cx)?;
    finite("intrinsics.cy", k.cy)?;
    if k.width == 0 || k.height == 0 {
        return Err(invalid("intrinsics", "width and height must be positive"));
    }
    Ok(())
}

/// Every bound names a parameter of its section and has min < max (both
/// dataset versions).
fn bounds_section(b: &BoundsSection) -> Result<(), DatasetError> {
    let htm: Vec<&str> = crate::calibration::model::HTM_PARAMS
        .iter()
        .map(|p| p.name)
        .collect();
    let dh: Vec<&str> = crate::calibration::model::DH_PARAMS
        .iter()
        .map(|p| p.name)
        .collect();
    let s2: Vec<&str> = STAGE2_PARAMS.iter().map(|p| p.0).collect();
    for (section, map, names) in [
        ("htm", &b.htm, htm),
        ("dh", &b.dh, dh),
        ("stage2", &b.stage2, s2),
    ] {
        for (name, [lo, hi]) in map {
            let at = format!("bounds.{section}.{name}");
            if !names.contains(&name.as_str()) {
                return Err(invalid(
                    at,
                    format!("unknown parameter (expected one of {})", names.join(", ")),
                ));
            }
            finite(&format!("{at}[0]"), *lo)?;
            finite(&format!("{at}[1]"), *hi)?;
            if lo >= hi {
                return Err(invalid(at, format!("min {lo} must be below max {hi}")));
            }
        }
    }
    Ok(())
}

/// The `format` and `version` fields of either version: the format must be
/// [`FORMAT`], the version `expected` (else refused in `wrong_version`'s
/// words).
fn header(
    format: &str,
    version: u32,
    expected: u32,
    wrong_version: impl FnOnce() -> String,
) -> Result<(), DatasetError> {
    if format != FORMAT {
        return Err(invalid(
            "format",
            format!("expected \"{FORMAT}\", got \"{format}\""),
        ));
    }
    if version != expected {
        return Err(invalid("version", wrong_version()));
    }
    Ok(())
}

impl Dataset {
    /// Parses and validates a dataset from JSON text.
    pub fn from_json(text: &str) -> Result<Dataset, DatasetError> {
        edge::check_document(text)?;
        let ds: Dataset = JsonError::parse(text)?;
        ds.validate()?;
        Ok(ds)
    }

    /// The dataset as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a dataset always serialises")
    }

    /// Checks everything serde cannot: format and version, finite numbers,
    /// positive depths and scales, unique ids, enough landmarks, sane bounds.
    pub fn validate(&self) -> Result<(), DatasetError> {
        header(&self.format, self.version, VERSION, || {
            format!(
                "a version-{VERSION} dataset was expected here, the file is version {}",
                self.version
            )
        })?;
        screen_and_intrinsics(&self.screen, &self.intrinsics)?;
        let k = &self.intrinsics;
        pose("capture_pose", &self.capture_pose)?;
        if self.landmarks.len() < MIN_LANDMARKS {
            return Err(invalid(
                "landmarks",
                format!(
                    "{} landmarks are too few to fit a model (need at least {MIN_LANDMARKS})",
                    self.landmarks.len()
                ),
            ));
        }
        let mut seen = BTreeMap::new();
        for (i, l) in self.landmarks.iter().enumerate() {
            let at = format!("landmarks[{i}]");
            if let Some(first) = seen.insert(l.id, i) {
                return Err(invalid(
                    format!("{at}.id"),
                    format!("duplicate landmark id {} (also landmarks[{first}])", l.id),
                ));
            }
            finite(&format!("{at}.page.x"), l.page.x)?;
            finite(&format!("{at}.page.y"), l.page.y)?;
            finite(&format!("{at}.image.u"), l.image.u)?;
            finite(&format!("{at}.image.v"), l.image.v)?;
            if !k.contains(l.image.u, l.image.v) {
                return Err(invalid(
                    format!("{at}.image"),
                    format!(
                        "({}, {}) lies outside the {}×{} image",
                        l.image.u, l.image.v, k.width, k.height
                    ),
                ));
            }
            positive(&format!("{at}.depth_mm"), l.depth_mm)?;
            if let Some(b) = &l.blob {
                finite(&format!("{at}.blob.area_px"), b.area_px)?;
                finite(&format!("{at}.blob.contrast"), b.contrast)?;
                finite(&format!("{at}.blob.depth_spread_mm"), b.depth_spread_mm)?;
            }
            pose(&format!("{at}.touch.hand"), &l.touch.hand)?;
            finite(&format!("{at}.touch.delta.dx"), l.touch.delta.dx)?;
            finite(&format!("{at}.touch.delta.dy"), l.touch.delta.dy)?;
        }
        if let Some(b) = &self.bounds {
            bounds_section(b)?;
        }
        edge::check_ranges(self)
    }

    /// The observations prepared for the models.
    pub fn problem(&self) -> Problem {
        let k = self.screen.mm_per_css_px();
        let r = self.capture_pose.rotation();
        let m = r.matrix();
        let capture = Capture {
            rotation: [
                [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
                [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
                [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
            ],
            xy: [self.capture_pose.x, self.capture_pose.y],
        };
        let observations: Vec<Observation> = self
            .landmarks
            .iter()
            .map(|l| {
                let t = self.intrinsics.deproject(l.image.u, l.image.v, l.depth_mm);
                Observation {
                    id: l.id,
                    camera_point: [t.x, t.y, t.z],
                    page_mm: [k * l.page.x, k * l.page.y],
                    delta_mm: [k * l.touch.delta.dx, k * l.touch.delta.dy],
                    hand_xy: [l.touch.hand.x, l.touch.hand.y],
                    hand_rotation: rotation_block(&l.touch.hand),
                }
            })
            .collect();
        // Stage 2's centre: the landmark nearest the layout's centroid.
        let n = self.landmarks.len().max(1) as f64;
        let cx = self.landmarks.iter().map(|l| l.page.x).sum::<f64>() / n;
        let cy = self.landmarks.iter().map(|l| l.page.y).sum::<f64>() / n;
        let centre = (0..self.landmarks.len())
            .min_by(|&a, &b| {
                let d = |i: usize| {
                    let l = &self.landmarks[i];
                    (l.page.x - cx).powi(2) + (l.page.y - cy).powi(2)
                };
                d(a).total_cmp(&d(b))
            })
            .unwrap_or(0);
        Problem {
            capture,
            observations,
            mm_per_css_px: k,
            centre,
        }
    }

    /// Stage-1 bounds for `kind`: the dataset's own entries where given, the
    /// data-derived defaults elsewhere (or the paper's ranges when
    /// `paper_fallback`). `None` when bounds are needed and cannot be derived.
    pub fn stage1_bounds(&self, kind: ModelKind, paper_fallback: bool) -> Option<Vec<[f64; 2]>> {
        let problem = self.problem();
        let mut b = if paper_fallback {
            bounds::paper(kind)
        } else {
            bounds::from_data(&problem, kind)?
        };
        let (names, section) = match kind {
            ModelKind::Htm => (
                &crate::calibration::model::HTM_PARAMS[..],
                self.bounds.as_ref().map(|s| &s.htm),
            ),
            ModelKind::Dh => (
                &crate::calibration::model::DH_PARAMS[..],
                self.bounds.as_ref().map(|s| &s.dh),
            ),
            // The extended six-DoF model takes the six-DoF section's entries.
            ModelKind::HtmDepth => (
                &crate::calibration::model::HTM_DEPTH_PARAMS[..],
                self.bounds.as_ref().map(|s| &s.htm),
            ),
        };
        if let Some(map) = section {
            for (i, p) in names.iter().enumerate() {
                if let Some(v) = map.get(p.name) {
                    b[i] = *v;
                }
            }
        }
        Some(b)
    }

    /// Stage-2 bounds: the dataset's entries where given, the defaults elsewhere.
    pub fn stage2_bounds(&self) -> Vec<[f64; 2]> {
        let mut b = bounds::STAGE2.to_vec();
        if let Some(s) = &self.bounds {
            for (i, (name, _)) in STAGE2_PARAMS.iter().enumerate() {
                if let Some(v) = s.stage2.get(*name) {
                    b[i] = *v;
                }
            }
        }
        b
    }

    /// True when the dataset carries bounds for `kind`.
    pub fn has_bounds(&self, kind: ModelKind) -> bool {
        self.bounds.as_ref().is_some_and(|b| match kind {
            ModelKind::Htm | ModelKind::HtmDepth => !b.htm.is_empty(),
            ModelKind::Dh => !b.dh.is_empty(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: &str = include_str!("../../../fixtures/sato2023.json");

    fn edited(f: impl FnOnce(&mut serde_json::Value)) -> Result<Dataset, DatasetError> {
        let mut v: serde_json::Value = serde_json::from_str(PAPER).unwrap();
        f(&mut v);
        Dataset::from_json(&v.to_string())
    }

    fn path_of(r: Result<Dataset, DatasetError>) -> String {
        let e = r.expect_err("the edit makes the dataset invalid");
        let msg = e.to_string();
        assert!(msg.contains(e.path()), "{msg}");
        e.path().to_string()
    }

    #[test]
    fn the_paper_fixture_is_valid_and_round_trips() {
        let ds = Dataset::from_json(PAPER).unwrap();
        assert_eq!(ds.landmarks.len(), 9);
        let again = Dataset::from_json(&ds.to_json()).unwrap();
        assert_eq!(again, ds);
        let p = ds.problem();
        assert_eq!(p.centre, 4);
        assert!((p.mm_per_css_px - 0.190_262_17).abs() < 1e-8);
    }

    #[test]
    fn errors_name_the_json_path() {
        type Edit = Box<dyn FnOnce(&mut serde_json::Value)>;
        let cases: Vec<(&str, Edit)> = vec![
            (
                "landmarks[2]",
                Box::new(|v| {
                    v["landmarks"][2]
                        .as_object_mut()
                        .unwrap()
                        .remove("depth_mm");
                }),
            ),
            (
                "landmarks[2].depth_mm",
                Box::new(|v| v["landmarks"][2]["depth_mm"] = "deep".into()),
            ),
            (
                "landmarks[3].depth_mm",
                Box::new(|v| v["landmarks"][3]["depth_mm"] = (-1.0).into()),
            ),
            (
                "landmarks[5].id",
                Box::new(|v| v["landmarks"][5]["id"] = 1.into()),
            ),
            (
                "landmarks",
                Box::new(|v| {
                    v["landmarks"].as_array_mut().unwrap().truncate(3);
                }),
            ),
            (
                "bounds.htm.xc",
                Box::new(|v| v["bounds"]["htm"]["xc"] = serde_json::json!([5, 5])),
            ),
            (
                "bounds.htm.zz",
                Box::new(|v| v["bounds"]["htm"]["zz"] = serde_json::json!([0, 1])),
            ),
            ("format", Box::new(|v| v["format"] = "something".into())),
            ("version", Box::new(|v| v["version"] = 7.into())),
            ("screen.ppi", Box::new(|v| v["screen"]["ppi"] = 0.into())),
            (
                "landmarks[0].touch.hand.rz",
                Box::new(|v| v["landmarks"][0]["touch"]["hand"]["rz"] = "x".into()),
            ),
            (
                "landmarks[1].image",
                Box::new(|v| v["landmarks"][1]["image"]["u"] = 9000.into()),
            ),
            (
                "landmarks[4].colour",
                Box::new(|v| v["landmarks"][4]["colour"] = "red".into()),
            ),
        ];
        for (want, edit) in cases {
            assert_eq!(path_of(edited(edit)), want);
        }
    }

    #[test]
    fn a_nan_literal_is_a_parse_error_not_a_panic() {
        let text = PAPER.replacen("168.2", "NaN", 1);
        let e = Dataset::from_json(&text).unwrap_err();
        assert!(
            matches!(e, DatasetError::Json(JsonError::Parse { .. })),
            "{e}"
        );
        assert!(e.path().starts_with("landmarks[0]"), "{e}");
        assert!(Dataset::from_json("{").is_err());
        assert!(Dataset::from_json("").is_err());
    }

    #[test]
    fn dataset_bounds_override_the_derived_ones() {
        let ds = Dataset::from_json(PAPER).unwrap();
        let b = ds.stage1_bounds(ModelKind::Htm, false).unwrap();
        assert_eq!(b, bounds::PAPER_HTM.to_vec());
        let b = ds.stage1_bounds(ModelKind::Dh, false).unwrap();
        assert_eq!(b, bounds::PAPER_DH.to_vec());
        assert_eq!(ds.stage2_bounds(), bounds::STAGE2.to_vec());
    }
}
