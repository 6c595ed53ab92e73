//! Reading a calibration for use: either the engine's [`Calibration`] as
//! `tabletcal calibrate` saves it (also when wrapped in an object under
//! `"calibration"`), or a named-transform export ([`TransformsFile`]). Errors
//! name the JSON path of what is wrong.

use std::path::Path;

use super::export::{FORMAT, ImportError, TransformsFile};
use super::map::{MapError, TargetMap};
use crate::calibration::Calibration;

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
    Import(#[from] ImportError),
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

/// The run-time map of a calibration or transforms file's text.
pub fn map_from_json(text: &str) -> Result<TargetMap, LoadError> {
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| LoadError::Format(format!("not JSON: {e}")))?;
    if v.get("format").and_then(|f| f.as_str()) == Some(FORMAT) {
        return Ok(TransformsFile::from_json(text)?.to_map()?);
    }
    if v.get("stage1").is_some() {
        return Ok(TargetMap::from_calibration(&calibration(v, "$")?)?);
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

/// Reads [`map_from_json`] from a file.
pub fn load_map(path: &Path) -> Result<TargetMap, LoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.display().to_string(),
        source,
    })?;
    map_from_json(&text)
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

/// Reads an [`Observations`] file; errors name the JSON path.
pub fn load_observations(path: &Path) -> Result<Observations, LoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let de = &mut serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        LoadError::Format(format!("at {path}: {}", e.into_inner()))
    })
}
