//! The dataset file at the edge, before and after serde: exactly
//! one JSON document, a version this build reads (said before any field of
//! another version's shape is complained about), `bounds` an object, at most
//! [`MAX_LANDMARKS`] landmarks, and every number within a plausible range for
//! its field, so that no finite-but-absurd value (1e308, 1e-320) reaches the
//! optimiser. Each error names the field's JSON path. Pure: the file's kind
//! and size are checked where it is read (the server's `dataset::read_text`).

use super::{
    BlobQuality, BoundsSection, DatasetError, JsonError, LandmarkRecord, PagePoint,
    SUPPORTED_VERSIONS,
};
use crate::geometry::DensoPose;
use crate::geometry::Intrinsics;
use protocol::layout::Screen;

/// Most landmarks a dataset may hold. The fit's cost is linear in the count
/// and the quality report's k-fold refits are too; at this size `calibrate`
/// takes well under a second per seed and `quality` well under a minute.
pub const MAX_LANDMARKS: usize = 1000;

/// The checks on the JSON text before it is read as a dataset: one document,
/// a supported version, `bounds` an object.
///
/// A syntax error other than text after the document passes here: the typed
/// read names the field it was in.
///
/// # Errors
/// A [`JsonError`] naming the path (`$` for the document itself).
pub fn check_document(text: &str) -> Result<(), JsonError> {
    let doc: serde_json::Value = match serde_json::from_str(text) {
        Ok(doc) => doc,
        Err(e) if e.to_string().starts_with("trailing characters") => {
            return Err(JsonError::Parse {
                path: "$".into(),
                message: format!(
                    "text after the JSON document (line {}, column {}): a dataset file holds exactly one document",
                    e.line(),
                    e.column()
                ),
            });
        }
        // Any other syntax error: the typed read that follows reports it
        // with the path of the field it was reading (`landmarks[0].…`).
        Err(_) => return Ok(()),
    };
    if let Some(v) = doc.get("version") {
        match v.as_u64().and_then(|v| u32::try_from(v).ok()) {
            Some(v) if SUPPORTED_VERSIONS.contains(&v) => {}
            Some(v) => {
                return Err(JsonError::invalid(
                    "version",
                    format!(
                        "version {v} is not supported by this build (it reads version {})",
                        supported()
                    ),
                ));
            }
            None => {
                return Err(JsonError::invalid(
                    "version",
                    format!("must be a version number ({}), got {v}", supported()),
                ));
            }
        }
    }
    if let Some(b) = doc.get("bounds") {
        let object = |v: &serde_json::Value, at: &str| {
            if v.is_object() {
                Ok(())
            } else {
                Err(JsonError::invalid(
                    at,
                    format!("must be an object of parameter ranges, got {v}"),
                ))
            }
        };
        object(b, "bounds")?;
        for section in ["htm", "dh", "stage2"] {
            if let Some(s) = b.get(section) {
                object(s, &format!("bounds.{section}"))?;
            }
        }
    }
    Ok(())
}

/// "1" or "1, 2".
fn supported() -> String {
    SUPPORTED_VERSIONS
        .iter()
        .map(u32::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

/// A closed range of plausible values for a field, with its unit.
#[derive(Debug, Clone, Copy)]
pub(super) struct Range {
    lo: f64,
    hi: f64,
    unit: &'static str,
}

impl Range {
    const fn new(lo: f64, hi: f64, unit: &'static str) -> Self {
        Self { lo, hi, unit }
    }

    pub(super) fn check(self, path: &str, v: f64) -> Result<(), DatasetError> {
        if v.is_finite() && v >= self.lo && v <= self.hi {
            return Ok(());
        }
        Err(JsonError::invalid(
            path,
            format!(
                "{v:?} is not plausible here: expected {} to {} {}",
                self.lo, self.hi, self.unit
            ),
        )
        .into())
    }
}

/// Panel densities from a phone to a poster, pixels per inch.
const PPI: Range = Range::new(20.0, 2000.0, "pixels per inch");
const DPR: Range = Range::new(0.25, 8.0, "(devicePixelRatio)");
const FOCAL: Range = Range::new(1.0, 100_000.0, "px");
/// Positions in the robot base frame: a cell is a few metres across.
const POSITION: Range = Range::new(-10_000.0, 10_000.0, "mm");
const ANGLE: Range = Range::new(-720.0, 720.0, "degrees");
pub(super) const PAGE: Range = Range::new(-100_000.0, 100_000.0, "CSS px");
const DEPTH: Range = Range::new(1e-3, 10_000.0, "mm");
const DELTA: Range = Range::new(-10_000.0, 10_000.0, "CSS px");
const BLOB: Range = Range::new(-1e9, 1e9, "");
/// A bound of a parameter (mm, degrees, scale factors).
const BOUND: Range = Range::new(-1e6, 1e6, "");

pub(super) fn pose(path: &str, p: &DensoPose) -> Result<(), DatasetError> {
    for (name, v) in ["x", "y", "z"].iter().zip([p.x, p.y, p.z]) {
        POSITION.check(&format!("{path}.{name}"), v)?;
    }
    for (name, v) in ["rx", "ry", "rz"].iter().zip([p.rx, p.ry, p.rz]) {
        ANGLE.check(&format!("{path}.{name}"), v)?;
    }
    Ok(())
}

/// Plausible ranges of every number of a parsed dataset (after the finite
/// and sign checks of [`super::Dataset::validate`]).
///
/// # Errors
/// The first implausible field, by JSON path.
pub fn check_ranges(ds: &super::Dataset) -> Result<(), DatasetError> {
    screen_and_intrinsics(&ds.screen, &ds.intrinsics)?;
    pose("capture_pose", &ds.capture_pose)?;
    at_most("landmarks", "landmarks", ds.landmarks.len(), MAX_LANDMARKS)?;
    for (i, l) in ds.landmarks.iter().enumerate() {
        landmark(&format!("landmarks[{i}]"), l)?;
    }
    bounds(ds.bounds.as_ref())
}

/// The screen's and the camera's numbers, shared by both versions.
pub(super) fn screen_and_intrinsics(screen: &Screen, k: &Intrinsics) -> Result<(), DatasetError> {
    PPI.check("screen.ppi", screen.ppi)?;
    DPR.check("screen.device_pixel_ratio", screen.device_pixel_ratio)?;
    FOCAL.check("intrinsics.fx", k.fx)?;
    FOCAL.check("intrinsics.fy", k.fy)?;
    let (w, h) = (f64::from(k.width), f64::from(k.height));
    if k.width > 100_000 || k.height > 100_000 {
        return Err(
            JsonError::invalid("intrinsics", "width and height must be at most 100000 px").into(),
        );
    }
    Range::new(-w, 2.0 * w, "px").check("intrinsics.cx", k.cx)?;
    Range::new(-h, 2.0 * h, "px").check("intrinsics.cy", k.cy)
}

/// At most `max` items at `at`.
pub(super) fn at_most(at: &str, what: &str, n: usize, max: usize) -> Result<(), DatasetError> {
    if n > max {
        return Err(JsonError::invalid(
            at,
            format!("{n} {what} are more than a dataset may hold ({max})"),
        )
        .into());
    }
    Ok(())
}

/// Every bound of a `bounds` section, shared by both versions.
pub(super) fn bounds(b: Option<&BoundsSection>) -> Result<(), DatasetError> {
    let Some(b) = b else { return Ok(()) };
    for (section, map) in [("htm", &b.htm), ("dh", &b.dh), ("stage2", &b.stage2)] {
        for (name, [lo, hi]) in map {
            let at = format!("bounds.{section}.{name}");
            BOUND.check(&format!("{at}[0]"), *lo)?;
            BOUND.check(&format!("{at}[1]"), *hi)?;
        }
    }
    Ok(())
}

fn landmark(at: &str, l: &LandmarkRecord) -> Result<(), DatasetError> {
    seen(at, &l.page, l.depth_mm, l.blob.as_ref())?;
    pose(&format!("{at}.touch.hand"), &l.touch.hand)?;
    DELTA.check(&format!("{at}.touch.delta.dx"), l.touch.delta.dx)?;
    DELTA.check(&format!("{at}.touch.delta.dy"), l.touch.delta.dy)?;
    Ok(())
}

/// A landmark as the camera saw it (page point, depth, blob), either version.
pub(super) fn seen(
    at: &str,
    page: &PagePoint,
    depth_mm: f64,
    blob: Option<&BlobQuality>,
) -> Result<(), DatasetError> {
    PAGE.check(&format!("{at}.page.x"), page.x)?;
    PAGE.check(&format!("{at}.page.y"), page.y)?;
    DEPTH.check(&format!("{at}.depth_mm"), depth_mm)?;
    if let Some(b) = blob {
        BLOB.check(&format!("{at}.blob.area_px"), b.area_px)?;
        BLOB.check(&format!("{at}.blob.contrast"), b.contrast)?;
        BLOB.check(&format!("{at}.blob.depth_spread_mm"), b.depth_spread_mm)?;
    }
    Ok(())
}
