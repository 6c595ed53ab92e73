//! Using a calibration: the mapping, the exports and their import, pen
//! re-calibration and the drift check are the engine's ([`engine::usage`],
//! re-exported here); reading their files is here, at the edge.

use std::path::Path;

pub use engine::usage::*;

fn read(path: &Path) -> Result<String, LoadError> {
    std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Reads [`map_from_json`] from a file.
///
/// # Errors
/// [`LoadError::Io`] when the file cannot be read, else as [`map_from_json`].
pub fn load_map(path: &Path) -> Result<TargetMap, LoadError> {
    map_from_json(&read(path)?)
}

/// Reads an [`Observations`] file; errors name the JSON path.
///
/// # Errors
/// [`LoadError::Io`] when the file cannot be read, else as
/// [`observations_from_json`].
pub fn load_observations(path: &Path) -> Result<Observations, LoadError> {
    observations_from_json(&read(path)?)
}

/// Reads a calibration file of either kind ([`any_from_json`]).
///
/// # Errors
/// [`LoadError::Io`] when the file cannot be read, else as [`any_from_json`].
pub fn load_any(path: &Path) -> Result<Loaded, LoadError> {
    any_from_json(&read(path)?)
}
