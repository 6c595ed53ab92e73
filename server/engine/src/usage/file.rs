//! The files a calibration is used from, parsed from their text: the
//! engine's [`Calibration`] (as the console saves it, or wrapped under
//! `"calibration"`), the output of `tabletcal calibrate --json` (`"runs"`: one
//! per seed; the best is used), or a named-transform export
//! ([`TransformsFile`]); and the recorded touches of a pen re-calibration or
//! drift check ([`Observations`]). Errors name the JSON path of what is
//! wrong. Reading the files is the server's.

use super::export::{FORMAT, TransformsFile};
use super::map::{MapError, TargetMap};
use crate::calibration::Calibration;
use crate::calibration::rigid::{CALIBRATION_3D_FORMAT, Calibration3d};
use crate::dataset::JsonError;

/// Why a calibration file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Not JSON, or not a calibration.
    #[error("{0}")]
    Format(String),
    /// A transforms export that does not import.
    #[error(transparent)]
    Import(#[from] JsonError),
    /// A calibration whose numbers are unusable.
    #[error(transparent)]
    Map(#[from] MapError),
}

fn calibration(v: serde_json::Value, prefix: &str) -> Result<Calibration, LoadError> {
    serde_path_to_error::deserialize(v).map_err(|e| {
        let path = e.path().to_string();
        LoadError::Format(format!(
            "at {prefix}{}: {}",
            if path == "." { "" } else { &path },
            e.into_inner()
        ))
    })
}

/// A calibration file of either kind.
#[derive(Debug, Clone)]
pub enum Loaded {
    /// A planar (paper's model) calibration or a transforms export.
    Planar(Box<TargetMap>),
    /// A 3-D calibration (`calibrate --model htm3d`).
    Rigid(Box<Calibration3d>),
}

/// The 3-D calibration in `v`, if it is one: `calibrate --model htm3d
/// --json`'s output (`"calibration3d"`) or the bare calibration.
fn rigid(v: &serde_json::Value) -> Option<Result<Calibration3d, LoadError>> {
    let (inner, prefix) = match v.get("calibration3d") {
        Some(inner) => (inner, "calibration3d"),
        None => (v, "$"),
    };
    if inner.get("format").and_then(|f| f.as_str()) != Some(CALIBRATION_3D_FORMAT) {
        return None;
    }
    Some(
        serde_path_to_error::deserialize(inner.clone()).map_err(|e| {
            let path = e.path().to_string();
            let at = match (prefix, path.as_str()) {
                (p, ".") => p.to_string(),
                ("$", q) => q.to_string(),
                (p, q) => format!("{p}.{q}"),
            };
            LoadError::Format(format!("at {at}: {}", e.into_inner()))
        }),
    )
}

/// A calibration file's text, of either kind.
pub fn any_from_json(text: &str) -> Result<Loaded, LoadError> {
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| LoadError::Format(format!("not JSON: {e}")))?;
    match rigid(&v) {
        Some(r) => Ok(Loaded::Rigid(Box::new(r?))),
        None => Ok(Loaded::Planar(Box::new(map_from_json(text)?))),
    }
}

/// The run-time map of a calibration or transforms file's text.
pub fn map_from_json(text: &str) -> Result<TargetMap, LoadError> {
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| LoadError::Format(format!("not JSON: {e}")))?;
    if rigid(&v).is_some() {
        return Err(LoadError::Format(
            "a 3-D calibration (htm3d): `tabletcal target` aims with it; this command needs a \
             planar one (calibrate --model htm)"
                .into(),
        ));
    }
    if v.get("format").and_then(|f| f.as_str()) == Some(FORMAT) {
        return Ok(TransformsFile::from_json(text)?.to_map()?);
    }
    if v.get("stage1").is_some() {
        return Ok(TargetMap::from_calibration(&calibration(v, "$")?)?);
    }
    if let Some(runs) = v.get("runs").and_then(|r| r.as_array()) {
        // `tabletcal calibrate --json`: one calibration per seed; use the best.
        let mut best: Option<Calibration> = None;
        for (i, r) in runs.iter().enumerate() {
            let c = calibration(r.clone(), &format!("runs[{i}]"))?;
            if best
                .as_ref()
                .is_none_or(|b| c.final_score().total < b.final_score().total)
            {
                best = Some(c);
            }
        }
        let best = best.ok_or_else(|| LoadError::Format("\"runs\" is empty".into()))?;
        return Ok(TargetMap::from_calibration(&best)?);
    }
    if let Some(inner) = v.get("calibration").filter(|c| c.get("stage1").is_some()) {
        return Ok(TargetMap::from_calibration(&calibration(
            inner.clone(),
            "calibration",
        )?)?);
    }
    Err(LoadError::Format(format!(
        "neither a calibration (no \"stage1\") nor a transforms export (\"format\": \"{FORMAT}\")"
    )))
}

/// Touches (and, for the drift check, a fresh image) as recorded on the cell:
/// `{"touches": [{"target": {"landmark": 4}, "hand": {"x": …, "y": …, "z": …,
/// "rx": …, "ry": …, "rz": …}, "delta_css": [dx, dy]}, …], "image": [{"id": 4,
/// "u": …, "v": …, "depth": …}, …]}`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Observations {
    /// The touches.
    pub touches: Vec<super::pen::PenTouch>,
    /// Landmarks in a fresh image from the capture pose (drift check only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub image: Vec<super::drift::Sighting>,
}

/// Parses an [`Observations`] document; errors name the JSON path.
pub fn observations_from_json(text: &str) -> Result<Observations, LoadError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        LoadError::Format(format!("at {path}: {}", e.into_inner()))
    })
}

#[cfg(test)]
mod tests {
    use std::ops::ControlFlow;

    use super::*;
    use crate::calibration::{FitSettings, Model, calibrate};
    use crate::dataset::Dataset;
    use crate::usage::TargetRequest;

    #[test]
    fn every_calibration_shape_loads_and_gives_the_same_targets() {
        let ds = Dataset::from_json(include_str!("../../../../fixtures/sato2023.json")).unwrap();
        let fit = |seed| {
            let mut s = FitSettings::fast(Model::HTM, seed);
            s.bounds = ds.stage1_bounds(crate::calibration::ModelKind::Htm, false);
            calibrate(&ds.problem(), &ds.intrinsics, &s, &mut |_| {
                ControlFlow::Continue(())
            })
            .unwrap()
        };
        let (a, b) = (fit(1), fit(2));
        let best = if a.final_score().total <= b.final_score().total {
            &a
        } else {
            &b
        };
        let want = TargetMap::from_calibration(best).unwrap();
        let req = TargetRequest::pixel(338.0, 244.0, 169.2, 10.0);
        let t0 = want.target(&req).unwrap();
        let texts = [
            serde_json::to_string(best).unwrap(),
            serde_json::json!({ "calibration": best }).to_string(),
            serde_json::json!({ "dataset": "x", "model": "htm", "runs": [&a, &b] }).to_string(),
            TransformsFile::from_map(&want, None, None).to_json(),
        ];
        for text in texts {
            let t = map_from_json(&text).unwrap().target(&req).unwrap();
            assert!((t.x - t0.x).abs() < 1e-9 && (t.y - t0.y).abs() < 1e-9);
        }
        let e = map_from_json("{\"runs\": [{\"stage1\": 2}]}")
            .unwrap_err()
            .to_string();
        assert!(e.contains("runs[0]"), "{e}");
        let e = map_from_json("[1, 2]").unwrap_err().to_string();
        assert!(e.contains("neither a calibration"), "{e}");
    }
}
